"""Decode sensor_msgs Image / CompressedImage into BGR colour or metric depth.

We decode 16-bit PNG and compressedDepth ourselves with OpenCV: rosbags-image gets both
wrong. Depth comes out as float32 metres with invalid readings as NaN.
"""

from __future__ import annotations

import re
import struct

import numpy as np

from objtrack_cli.errors import DecodeError

COLOR_ENCODINGS = {
    "rgb8",
    "bgr8",
    "rgba8",
    "bgra8",
    "rgb16",
    "bgr16",
    "rgba16",
    "bgra16",
    "yuv422",
    "uyvy",
    "yuyv",
    "yuv422_yuy2",
}
BAYER = {  # OpenCV's names for them (its Bayer codes name the pattern one pixel on)
    "bayer_rggb8": "COLOR_BayerBG2BGR",
    "bayer_bggr8": "COLOR_BayerRG2BGR",
    "bayer_gbrg8": "COLOR_BayerGR2BGR",
    "bayer_grbg8": "COLOR_BayerGB2BGR",
}
DEPTH_ENCODINGS = {"16uc1", "mono16", "32fc1"}
UNSUPPORTED_COMPRESSION = ("qoi", "rvl", "h264", "h265", "hevc", "av1", "theora")


def _cv2():
    """OpenCV, imported by the first image decoded: `info` classifies topics and reads image
    sizes without it (importing cv2 costs about as much as rosbags)."""
    import cv2

    return cv2


def _imdecode(data: bytes) -> np.ndarray | None:
    """OpenCV's decoder, with None for empty or corrupt bytes instead of an exception."""
    if not data:
        return None
    cv2 = _cv2()
    try:
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        return None


def _grey16_png(data) -> bool:
    """A PNG whose header (IHDR) says 16-bit greyscale: depth in millimetres, whatever a
    hand-written publisher put in the format string."""
    head = bytes(memoryview(data)[:26])
    return (
        head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" and head[24:26] == b"\x10\x00"
    )


def image_kind(msgtype: str, msg) -> str:
    """What one message of an image topic holds: color | depth | mono | unsupported:<why>."""
    if msgtype.endswith("/CompressedImage"):
        fmt = msg.format.lower()
        for codec in UNSUPPORTED_COMPRESSION:
            if codec in fmt:
                return f"unsupported:{msg.format}"
        if "compresseddepth" in fmt or "16uc1" in fmt or "32fc1" in fmt or "mono16" in fmt:
            return "depth"
        if fmt.startswith("mono8") or fmt.startswith("8uc1"):
            return "mono"
        if _grey16_png(msg.data):  # the format names no encoding ("png", ""): the bytes say
            return "depth"
        return "color"
    enc = msg.encoding.lower()
    if enc in COLOR_ENCODINGS or enc in BAYER:
        return "color"
    if enc in DEPTH_ENCODINGS:
        return "depth"
    if enc in ("mono8", "8uc1"):
        return "mono"
    return f"unsupported:{msg.encoding}"


MAX_SIDE = 1 << 16  # pixels; a width or height beyond this is a damaged message, not a camera


def _raw_array(msg, dtype, channels: int) -> np.ndarray:
    """The pixels of a raw Image, after checking that width, height and step fit the
    payload (a zero-length or 2-byte payload, a 0x0 image, a step shorter than a row)."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = np.dtype(dtype).itemsize
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    row = w * channels * itemsize
    if not (0 < h <= MAX_SIDE and 0 < w <= MAX_SIDE):
        raise DecodeError(f"image of {w}x{h} pixels {msg.encoding} holds no picture")
    if step and step < row:
        raise DecodeError(f"{msg.encoding} row step {step} is shorter than a {w}-pixel row ({row})")
    need = h * step if step else h * row
    if data.size < need:
        raise DecodeError(
            f"image data size {data.size} does not fit {w}x{h} {msg.encoding} (step {step}, "
            f"needs {need} bytes)"
        )
    rows = data[:need].reshape(h, step or row)[:, :row]
    arr = np.ascontiguousarray(rows).view(dtype)
    if itemsize > 1 and getattr(msg, "is_bigendian", 0):
        arr = arr.byteswap()
    return arr.reshape(h, w, channels) if channels > 1 else arr.reshape(h, w)


def to_8bit(img: np.ndarray) -> np.ndarray:
    """A 16-bit colour or grey image as 8 bits, its full range kept (the top byte), instead of
    saturating every value above 255 to white."""
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.uint16:
        return (img >> 8).astype(np.uint8)
    raise DecodeError(f"colour image of {img.dtype} values; objtrack reads 8 or 16 bits")


def compressed_size(data: bytes | memoryview) -> tuple[int, int] | None:
    """(width, height) from a PNG or JPEG header without decoding the image (None when the
    bytes are neither or the header is cut). Per frame, for images that are not decoded."""
    if (
        bytes(data[:8]) == b"\x89PNG\r\n\x1a\n"
        and len(data) >= 24
        and bytes(data[12:16]) == b"IHDR"
    ):
        w, h = struct.unpack(">II", data[16:24])
        return w, h
    if bytes(data[:2]) != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        # SOF0-SOF15 carry the size; C4 (DHT), C8 (JPG) and CC (DAC) share the range.
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if i + 9 > len(data):
                return None
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return w, h
        if length < 2:
            return None
        i += 2 + length
    return None


def refuse_size(w: int, h: int, max_pixels: int | None, what: str) -> None:
    """DecodeError when an image declares more than `max_pixels` pixels (None: no bound)."""
    if max_pixels is not None and w * h > max_pixels:
        raise DecodeError(
            f"{what} declares {w}x{h} pixels, far beyond this stream's images (limit "
            f"{max_pixels} pixels): not decoded"
        )


def check_declared_size(data: bytes | memoryview, max_pixels: int | None, what: str) -> None:
    """Refuse a PNG or JPEG whose header declares more than `max_pixels` pixels, before it is
    decoded: a few hundred kilobytes of PNG can declare 20000x20000 16-bit pixels (a
    decompression bomb of 800 MB per frame). The header is read here rather than relying on
    OpenCV's own limit (OPENCV_IO_MAX_IMAGE_PIXELS, 2^30 pixels by default): that is one
    number for the whole process, read at the first decode, while the bound has to follow
    each stream's image size."""
    if max_pixels is None:
        return
    got = compressed_size(data)
    if got is not None:
        refuse_size(*got, max_pixels, what)


def _convert(img: np.ndarray, code: str) -> np.ndarray:
    """cv2.cvtColor, its refusals (an odd width for YUV 4:2:2) as DecodeError: the message's
    sizes, not objtrack, are wrong."""
    cv2 = _cv2()
    try:
        return cv2.cvtColor(img, getattr(cv2, code))
    except cv2.error as err:
        h, w = img.shape[:2]
        why = re.search(r"\(-\d+:[^)]*\) (.*?) in function", str(err))
        raise DecodeError(
            f"a {w}x{h} image cannot be converted (OpenCV: {why.group(1) if why else err})"
        ) from err


def decode_color(msgtype: str, msg, max_pixels: int | None = None) -> np.ndarray:
    """HxWx3 uint8 BGR. A compressed image declaring more than `max_pixels` is refused
    undecoded (see check_declared_size)."""
    if msgtype.endswith("/CompressedImage"):
        kind = image_kind(msgtype, msg)
        if kind.startswith("unsupported"):
            raise DecodeError(
                f"unsupported image compression {msg.format!r}; objtrack reads jpeg and png"
            )
        data = bytes(msg.data)
        check_declared_size(data, max_pixels, f"{msg.format or 'compressed'} colour image")
        img = _imdecode(data)
        if img is None:
            raise DecodeError(f"corrupt {msg.format or 'compressed'} image bytes")
        img = to_8bit(img)  # a 16-bit PNG, colour or grey
        if img.ndim == 2:
            img = _convert(img, "COLOR_GRAY2BGR")
        elif img.shape[2] == 4:
            img = _convert(img, "COLOR_BGRA2BGR")
        elif img.shape[2] != 3:
            raise DecodeError(f"{msg.format!r} image with {img.shape[2]} channels")
        return img
    enc = msg.encoding.lower()
    if enc in ("rgb8", "bgr8"):
        img = _raw_array(msg, np.uint8, 3)
        return img[..., ::-1].copy() if enc == "rgb8" else img
    if enc in ("rgba8", "bgra8"):
        img = _raw_array(msg, np.uint8, 4)
        return _convert(img, "COLOR_RGBA2BGR" if enc == "rgba8" else "COLOR_BGRA2BGR")
    if enc in ("rgb16", "bgr16"):
        img = to_8bit(_raw_array(msg, np.uint16, 3))
        return img[..., ::-1].copy() if enc == "rgb16" else img
    if enc in ("rgba16", "bgra16"):
        img = to_8bit(_raw_array(msg, np.uint16, 4))
        return _convert(img, "COLOR_RGBA2BGR" if enc == "rgba16" else "COLOR_BGRA2BGR")
    if enc in ("mono8", "8uc1"):
        return _convert(_raw_array(msg, np.uint8, 1), "COLOR_GRAY2BGR")
    if enc in BAYER:
        return _convert(_raw_array(msg, np.uint8, 1), BAYER[enc])
    if enc in ("yuv422", "uyvy"):
        return _convert(_raw_array(msg, np.uint8, 2), "COLOR_YUV2BGR_UYVY")
    if enc in ("yuyv", "yuv422_yuy2"):
        return _convert(_raw_array(msg, np.uint8, 2), "COLOR_YUV2BGR_YUYV")
    raise DecodeError(f"unsupported colour encoding {msg.encoding!r}")


def _mm_to_m(mm: np.ndarray) -> np.ndarray:
    """Millimetres to metres, 0 (no reading) to NaN: x / (mm != 0) is x, or 0 / 0; two
    passes, 2.5x faster than assigning NaN through a boolean mask, the same values."""
    out = np.multiply(mm, np.float32(0.001), dtype=np.float32)
    with np.errstate(invalid="ignore"):
        np.divide(out, mm != 0, out=out)
    return out


def _clean_metres(arr: np.ndarray) -> np.ndarray:
    out = arr.astype(np.float32, copy=True)
    out[~np.isfinite(out) | (out <= 0)] = np.nan
    return out


def _channels(img: np.ndarray) -> int:
    return img.shape[2] if img.ndim == 3 else 1


def decode_depth(msgtype: str, msg, max_pixels: int | None = None) -> np.ndarray:
    """HxW float32 metres, NaN where the sensor gave no reading. A compressed image declaring
    more than `max_pixels` is refused undecoded (see check_declared_size)."""
    if msgtype.endswith("/CompressedImage"):
        fmt = msg.format.lower()
        data = bytes(msg.data)
        kind = image_kind(msgtype, msg)
        if kind.startswith("unsupported"):
            raise DecodeError(
                f"unsupported depth compression {msg.format!r}; objtrack reads png and compressedDepth png"
            )
        if "compresseddepth" in fmt:
            if len(data) < 12:
                raise DecodeError("compressedDepth message shorter than its 12-byte header")
            _fmt, quant_a, quant_b = struct.unpack_from("<iff", data, 0)
            check_declared_size(memoryview(data)[12:], max_pixels, "compressedDepth PNG")
            img = _imdecode(data[12:])
            if img is None:
                raise DecodeError("corrupt compressedDepth PNG bytes")
            if img.ndim != 2:
                raise DecodeError(f"compressedDepth image with {_channels(img)} channels")
            if fmt.startswith("32fc1"):
                q = img.astype(np.float32)
                with np.errstate(divide="ignore"):
                    out = np.float32(quant_a) / (q - np.float32(quant_b))
                out[img == 0] = np.nan
                return _clean_metres(out)
            return _mm_to_m(img)
        check_declared_size(data, max_pixels, f"depth image {msg.format!r}")
        img = _imdecode(data)
        if img is None:
            raise DecodeError(f"corrupt {msg.format!r} depth bytes")
        if img.dtype != np.uint16 or img.ndim != 2:
            n = _channels(img)
            raise DecodeError(
                f"depth image {msg.format!r} decoded to {img.dtype} with {n} channel"
                f"{'s' if n > 1 else ''}, expected 16-bit single channel"
            )
        return _mm_to_m(img)
    enc = msg.encoding.lower()
    if enc in ("16uc1", "mono16"):
        return _mm_to_m(_raw_array(msg, np.uint16, 1))
    if enc == "32fc1":
        return _clean_metres(_raw_array(msg, np.float32, 1))
    raise DecodeError(
        f"unsupported depth encoding {msg.encoding!r}; expected 16UC1, mono16 or 32FC1"
    )
