"""Hostile sensor inputs (hunt findings 7, 9, 10, 12, 17, 20, 21, 24), each bag built here:
image headers declaring huge sizes, CameraInfo matrices that are no pinhole K, tf cycles and
bad tf samples, overflowing quaternions, stamps before 1970 and topics given as the wrong
kind. Every run goes through the real CLI: a documented exit code, a message that says what
is wrong, no traceback."""

from __future__ import annotations

import json
import struct
import subprocess
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import fails, objtrack_command
from conftest import run_checked as run
from typer.testing import CliRunner

from objtrack_cli.cli import app
from objtrack_cli.io.bagwriter import BagWriter

runner = CliRunner()
K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
STEP = 10**8  # 10 Hz
COMPRESSED = "sensor_msgs/msg/CompressedImage"


def sensor_bag(
    path: Path,
    n: int = 6,
    *,
    image=None,
    depth=None,
    info=None,
    tf=None,
    odom=None,
    image_type: str = "sensor_msgs/msg/Image",
    depth_type: str = "sensor_msgs/msg/Image",
) -> Path:
    """A small RGB-D bag: rgb8 64x48, 16UC1 depth at 1.5 m, CameraInfo K, one detection a
    frame, and odometry odom -> cam (or, with `tf`, /tf messages: `tf(w, i, t)` gives the
    transforms). `image`, `depth`, `info` and `odom` (w, i, t) give their own messages."""
    with BagWriter(path, "ros2-mcap") as w:
        topics = [
            ("/cam/image", image_type),
            ("/cam/depth", depth_type),
            ("/cam/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/tf", "tf2_msgs/msg/TFMessage") if tf else ("/odom", "nav_msgs/msg/Odometry"),
            ("/dets", "vision_msgs/msg/Detection2DArray"),
        ]
        for topic, msgtype in topics:
            w.add(topic, msgtype)
        for i in range(n):
            t = 10**9 + i * STEP
            grey = np.full((48, 64, 3), 90, np.uint8)
            w.write("/cam/image", t, image(w, i, t) if image else w.image(t, "cam", grey, "rgb8"))
            flat = np.full((48, 64), 1500, np.uint16)
            w.write("/cam/depth", t, depth(w, i, t) if depth else w.image(t, "cam", flat, "16UC1"))
            w.write(
                "/cam/camera_info", t, info(w, i, t) if info else w.camera_info(t, "cam", K, 64, 48)
            )
            if tf:
                w.write("/tf", t, w.tf(tf(w, i, t)))
            else:
                pose = (0.01 * i, 0, 0), (0, 0, 0, 1)
                w.write("/odom", t, odom(w, i, t) if odom else w.odometry(t, "odom", "cam", *pose))
            w.write("/dets", t, w.detections(t, "cam", [(20, 14, 44, 34, 56, 0.8)]))
    return path


def notes_of(r: dict) -> str:
    return " | ".join(r["sync"]["streams"]["notes"])


def positions(out: Path) -> list[list[float]]:
    return [o["position"] for o in json.loads((out / "objects.json").read_text())["objects"]]


# ====================================================================== 7: decompression bombs
def png_bomb(side: int) -> np.ndarray:
    """A valid 16-bit grey PNG of side x side zeros: a few kilobytes declaring side^2 pixels."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    z = zlib.compressobj(9)
    row = b"\0" * (1 + 2 * side)
    idat = b"".join(z.compress(row) for _ in range(side)) + z.flush()
    ihdr = struct.pack(">IIBBBBB", side, side, 16, 0, 0, 0, 0)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
    return np.frombuffer(png, np.uint8)


def jpeg_declaring(w: int, h: int) -> np.ndarray:
    """A real 64x48 JPEG whose SOF0 header is rewritten to declare w x h."""
    ok, buf = cv2.imencode(".jpg", np.full((48, 64, 3), 90, np.uint8))
    assert ok
    data = bytearray(buf.tobytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5 : sof + 9] = struct.pack(">HH", h, w)
    return np.frombuffer(bytes(data), np.uint8)


def test_a_depth_png_declaring_a_huge_size_is_dropped_undecoded(tmp_path):
    bomb = png_bomb(6000)  # 36 M pixels: past the 2^25 floor of the bound

    def depth(w, i, t):
        if i < 3:
            return w.T[COMPRESSED](
                header=w.header(t, "cam"), format="16UC1; png compressed", data=bomb
            )
        return w.compressed(t, "cam", np.full((48, 64), 1500, np.uint16), "16UC1; png compressed")

    bag = sensor_bag(tmp_path / "bomb", depth=depth, depth_type=COMPRESSED)
    r = run(bag, tmp_path / "o")
    assert r["summary"]["frames"] == 3
    (key,) = [k for k in r["sync"]["dropped"] if "declares" in k]
    assert "6000x6000" in key and key.startswith("depth decode") and r["sync"]["dropped"][key] == 3


@pytest.mark.parametrize("side", [(32, 24), (128, 96), (320, 240)])
def test_a_depth_camera_of_another_resolution_still_decodes(tmp_path, side):
    """Depth at half, twice and five times the colour's sides is read (a RealSense's depth
    at 1280x720 beside colour at 424x240 has 9x its pixels)."""

    def depth(w, i, t):
        d = np.full(side[::-1], 1500, np.uint16)
        return w.compressed(t, "cam", d, "16UC1; png compressed")

    r = run(sensor_bag(tmp_path / "d", depth=depth, depth_type=COMPRESSED), tmp_path / "o")
    assert r["summary"]["frames"] == 6 and not r["sync"]["dropped"]


def test_a_jpeg_declaring_a_huge_size_is_dropped_and_does_not_scale_k(tmp_path):
    """8000x6000 has the CameraInfo's aspect ratio: before, K was scaled 125 times and every
    frame decoded into 144 MB (the hunt: 20000x20000 PNGs, gigabytes)."""
    bomb = jpeg_declaring(8000, 6000)

    def image(w, i, t):
        return w.T[COMPRESSED](
            header=w.header(t, "cam"), format="rgb8; jpeg compressed bgr8", data=bomb
        )

    bag = sensor_bag(tmp_path / "jb", image=image, image_type=COMPRESSED)
    r = run(bag, tmp_path / "o")
    assert r["summary"]["frames"] == 0 and r["sync"]["intrinsics"]["fx"] == 50.0
    (key,) = r["sync"]["dropped"]
    assert key.startswith("colour decode") and "declares 8000x6000 pixels" in key


def test_one_jpeg_bomb_among_good_frames_drops_only_itself(tmp_path):
    bomb = jpeg_declaring(8000, 6000)

    def image(w, i, t):
        if i == 0:
            return w.T[COMPRESSED](
                header=w.header(t, "cam"), format="rgb8; jpeg compressed bgr8", data=bomb
            )
        return w.compressed(
            t, "cam", np.full((48, 64, 3), 90, np.uint8), "rgb8; jpeg compressed bgr8"
        )

    r = run(sensor_bag(tmp_path / "jb1", image=image, image_type=COMPRESSED), tmp_path / "o")
    assert r["summary"]["frames"] == 5 and r["sync"]["image_size"] == [64, 48]
    assert sum(r["sync"]["dropped"].values()) == 1


# ====================================================================== 9: K not a pinhole matrix
BAD_K = {
    "transposed": K.T.copy(),
    "bottom row 0 0 0": np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 0]]),
    "bottom row 0 0 2": np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 2]]),
    "skew 1e6": np.array([[50.0, 1e6, 32], [0, 50.0, 24], [0, 0, 1]]),
}


@pytest.mark.parametrize("case", list(BAD_K))
def test_a_k_that_is_no_pinhole_matrix_is_refused(tmp_path, case):
    bag = sensor_bag(
        tmp_path / "k", info=lambda w, i, t: w.camera_info(t, "cam", BAD_K[case], 64, 48)
    )
    word = "skew" if case.startswith("skew") else "not a pinhole matrix"
    fails(
        ["run", bag, "-o", tmp_path / "o", "-q"],
        4,
        "usable K",
        word,
        "--intrinsics",
        out=tmp_path / "o",
    )


def test_a_transposed_first_k_is_skipped_with_a_note(tmp_path):
    def info(w, i, t):
        return w.camera_info(t, "cam", K.T.copy() if i == 0 else K, 64, 48)

    r = run(sensor_bag(tmp_path / "k1", info=info), tmp_path / "o")
    assert r["sync"]["intrinsics"]["cx"] == 32.0 and r["summary"]["frames"] == 6
    assert "1 CameraInfo messages before the first usable one skipped" in notes_of(r)
    assert "transposed?" in notes_of(r)


# ====================================================================== 10, 24: tf
def tf_chain(cycle: bool):
    def tf(w, i, t):
        out = [
            w.transform(t, "odom", "base", (0.01 * i, 0, 0), (0, 0, 0, 1)),
            w.transform(t, "base", "cam", (0, 0, 0), (0, 0, 0, 1)),
        ]
        if cycle:
            out.append(w.transform(t, "cam", "odom", (0.1, 0, 0), (0, 0, 0, 1)))
        return out

    return tf


def test_a_tf_cycle_is_noted_and_its_closing_edge_not_used(tmp_path):
    plain = sensor_bag(tmp_path / "tree", tf=tf_chain(False))
    loop = sensor_bag(tmp_path / "cycle", tf=tf_chain(True))
    run(plain, tmp_path / "o1")
    r = run(loop, tmp_path / "o2")
    assert "tf has a cycle" in notes_of(r) and "cam -> odom" in notes_of(r)
    assert positions(tmp_path / "o1") == positions(tmp_path / "o2")
    res = runner.invoke(app, ["info", str(loop), "--json"])
    assert res.exit_code == 0 and "Traceback" not in res.output
    streams = json.loads(res.stdout)["objtrack"]["streams"]
    assert streams["why"]["pose"] == "tf chain odom -> cam"
    assert any("tf has a cycle" in n for n in streams["notes"])


def test_a_tf_self_loop_is_noted(tmp_path):
    def tf(w, i, t):
        return [*tf_chain(False)(w, i, t), w.transform(t, "cam", "cam", (0.1, 0, 0), (0, 0, 0, 1))]

    r = run(sensor_bag(tmp_path / "self", tf=tf), tmp_path / "o")
    assert "tf has a cycle cam -> cam" in notes_of(r) and r["summary"]["frames"] == 6


def test_bad_tf_samples_are_noted_dropped_and_normalised(tmp_path):
    def tf(w, i, t):
        q = {1: (0, 0, 0, 2.0), 2: (0, 0, 0, 0.5), 3: (np.nan, 0, 0, 1)}.get(i, (0, 0, 0, 1))
        return [w.transform(t, "odom", "cam", (0.01 * i, 0, 0), q)]

    r = run(sensor_bag(tmp_path / "badtf", 8, tf=tf), tmp_path / "o")
    notes = notes_of(r)
    assert "tf odom -> cam: 1 pose samples dropped" in notes, notes
    assert "tf odom -> cam: 2 pose quaternions were not unit length: normalised" in notes, notes
    assert r["summary"]["frames"] == 8


def test_bad_tf_static_values_are_noted(tmp_path):
    def tf(w, i, t):
        return [w.transform(t, "odom", "base", (0.01 * i, 0, 0), (0, 0, 0, 1))]

    # Statics: base -> cam of norm 3 (normalised), base -> lens with a NaN (not used).
    bag2 = tmp_path / "st2"
    with BagWriter(bag2, "ros2-mcap") as w:
        w.add("/tf_static", "tf2_msgs/msg/TFMessage")
        w.add("/tf", "tf2_msgs/msg/TFMessage")
        for topic, msgtype in (
            ("/cam/image", "sensor_msgs/msg/Image"),
            ("/cam/depth", "sensor_msgs/msg/Image"),
            ("/cam/camera_info", "sensor_msgs/msg/CameraInfo"),
        ):
            w.add(topic, msgtype)
        t0 = 10**9
        statics = [
            w.transform(t0, "base", "cam", (0, 0, 0), (0, 0, 0, 3.0)),
            w.transform(t0, "base", "lens", (np.nan, 0, 0), (0, 0, 0, 1)),
        ]
        w.write("/tf_static", t0, w.tf(statics))
        for i in range(6):
            t = t0 + i * STEP
            w.write("/tf", t, w.tf(tf(w, i, t)))
            w.write("/cam/image", t, w.image(t, "cam", np.full((48, 64, 3), 90, np.uint8), "rgb8"))
            w.write("/cam/depth", t, w.image(t, "cam", np.full((48, 64), 1500, np.uint16), "16UC1"))
            w.write("/cam/camera_info", t, w.camera_info(t, "cam", K, 64, 48))
    res = runner.invoke(app, ["info", str(bag2), "--json"])
    assert res.exit_code == 0 and "Traceback" not in res.output, res.output
    notes = " | ".join(json.loads(res.stdout)["objtrack"]["streams"]["notes"])
    assert "tf_static base -> cam: quaternion of norm 3, not unit length: normalised" in notes
    assert "tf_static base -> lens has NaN" in notes


# ====================================================================== 12: overflowing quaternion
def test_an_overflowing_odometry_quaternion_is_dropped_without_a_numpy_warning(tmp_path):
    def odom(w, i, t):
        q = (0, 0, 0, 1e300) if i == 2 else (0, 0, 0, 1)
        return w.odometry(t, "odom", "cam", (0.01 * i, 0, 0), q)

    bag = sensor_bag(tmp_path / "big", 8, odom=odom)
    out = tmp_path / "o"
    res = subprocess.run(
        [*objtrack_command(), "run", str(bag), "-o", str(out), "--no-plot", "-q"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert "RuntimeWarning" not in res.stderr and "Traceback" not in res.stderr, res.stderr
    r = json.loads((out / "run.json").read_text())
    assert "1 pose samples dropped" in notes_of(r)


# ====================================================================== 21: stamps before 1970
def test_negative_colour_stamps_are_named(tmp_path):
    def image(w, i, t):
        return w.image(-5 * 10**9 + i * STEP, "cam", np.full((48, 64, 3), 90, np.uint8), "rgb8")

    bag = sensor_bag(tmp_path / "neg", 8, image=image)
    fails(
        ["run", bag, "-o", tmp_path / "o", "-q"],
        4,
        "no colour messages to pair",
        "8 colour header stamp before 1970 (negative)",
        out=tmp_path / "o",
    )


def test_some_negative_depth_stamps_are_counted(tmp_path):
    def depth(w, i, t):
        stamp = -t if i < 2 else t
        return w.image(stamp, "cam", np.full((48, 64), 1500, np.uint16), "16UC1")

    r = run(sensor_bag(tmp_path / "negd", 6, depth=depth), tmp_path / "o")
    assert r["sync"]["dropped"]["depth header stamp before 1970 (negative)"] == 2


# ====================================================================== 17: wrong topic kind
def test_the_depth_topic_given_as_colour_is_refused(tmp_path):
    bag = sensor_bag(tmp_path / "b")
    fails(
        ["run", bag, "-o", tmp_path / "o", "-q", "--rgb-topic", "/cam/depth"],
        4,
        "--rgb-topic /cam/depth: a depth image topic (16UC1), not colour",
        out=tmp_path / "o",
    )
    fails(
        ["run", bag, "-o", tmp_path / "o", "-q", "--depth-topic", "/cam/image"],
        4,
        "--depth-topic /cam/image: a colour image topic (rgb8), not depth",
        out=tmp_path / "o",
    )


def test_one_mono_topic_as_both_colour_and_depth_is_refused(tmp_path):
    def image(w, i, t):
        return w.image(t, "cam", np.full((48, 64), 90, np.uint8), "mono8")

    bag = sensor_bag(tmp_path / "m", image=image)
    fails(
        [
            "run",
            bag,
            "-o",
            tmp_path / "o",
            "-q",
            "--rgb-topic",
            "/cam/image",
            "--depth-topic",
            "/cam/image",
        ],
        4,
        "both the colour and the depth topic",
        out=tmp_path / "o",
    )


# ====================================================================== 20: channels
def test_an_8bit_depth_png_names_its_channels(tmp_path):
    def depth(w, i, t):
        grey = np.full((48, 64), 15, np.uint8)
        return w.compressed(t, "cam", grey, "16UC1; png compressed")

    r = run(sensor_bag(tmp_path / "d8", depth=depth, depth_type=COMPRESSED), tmp_path / "o")
    (key,) = r["sync"]["dropped"]
    assert "decoded to uint8 with 1 channel, expected 16-bit single channel" in key, key
