"""ONNX detectors through onnxruntime, one small class per output layout.

det = load_detector("yolox_nano.onnx")        # layout recognised from the graph
detections = det(bgr_image)                   # list[Detection], boxes in image pixels
detections = det.detect(det.prepare(bgr))     # the same in two steps: a reader thread
                                              # can prepare the next image meanwhile
"""

from __future__ import annotations

import ast
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from objtrack_cli.config import MODEL_FORMATS as FORMATS
from objtrack_cli.core.types import Detection
from objtrack_cli.errors import DetectorError
from objtrack_cli.io.inputs import check_input
from objtrack_cli.io.labels import COCO80, coco91, name_of, names_from, read_labels

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


def ort_errors() -> tuple[type[Exception], ...]:
    """onnxruntime's own errors (InvalidProtobuf, InvalidArgument, Fail, ...): a model it cannot
    load or run. Anything else raised around it is a bug."""
    from onnxruntime.capi import onnxruntime_pybind11_state as state

    return tuple(
        v for v in vars(state).values() if isinstance(v, type) and issubclass(v, Exception)
    )


@dataclass(frozen=True)
class Prepared:
    """One image made ready for the network: its input tensors, and what decoding needs."""

    feed: dict[str, np.ndarray]
    ctx: object  # scale (and padding) of the letterbox
    image_hw: tuple[int, int]


class Detector(Protocol):
    """Anything that turns a BGR image into detections."""

    class_names: list[str]
    name: str

    def __call__(self, bgr: np.ndarray) -> list[Detection]: ...


def letterbox(
    bgr: np.ndarray, size: tuple[int, int], centre: bool
) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resize keeping aspect into an (h, w) canvas of 114; top-left (YOLOX) or centred (YOLOv5/8)."""
    h, w = bgr.shape[:2]
    th, tw = size
    r = min(th / h, tw / w)
    nh, nw = round(h * r), round(w * r)
    canvas = np.full((th, tw, 3), 114, np.uint8)
    resized = cv2.resize(bgr, (nw, nh), interpolation=cv2.INTER_LINEAR)
    oy, ox = ((th - nh) // 2, (tw - nw) // 2) if centre else (0, 0)
    canvas[oy : oy + nh, ox : ox + nw] = resized
    return canvas, r, (ox, oy)


def nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, iou: float) -> np.ndarray:
    """Class-aware NMS (OpenCV's batched NMS); indices kept, best first."""
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    xywh = np.column_stack(
        [boxes[:, 0], boxes[:, 1], boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]]
    )
    keep = cv2.dnn.NMSBoxesBatched(
        xywh.tolist(), scores.tolist(), classes.astype(int).tolist(), 0.0, iou
    )
    keep = np.asarray(keep, dtype=np.int64).reshape(-1)
    return keep[np.argsort(-scores[keep], kind="stable")]


class OnnxDetector:
    """A real detector: preprocessing, session.run, decoding, NMS. Timings kept per stage."""

    layout = "?"

    def __init__(
        self, session, path: Path, class_names: list[str], score_threshold: float, nms_iou: float
    ) -> None:
        self.session = session
        self.path = path
        self.name = path.stem
        self.class_names = class_names
        self.score_threshold = score_threshold
        self.nms_iou = nms_iou
        inp = session.get_inputs()[0]
        self.input_name = inp.name
        self.input_shape = inp.shape
        self.output_names = [o.name for o in session.get_outputs()]
        self.timing = {"pre": 0.0, "model": 0.0, "post": 0.0, "frames": 0}

    def blob(self, img: np.ndarray, rgb: bool, gain=1.0, bias=0.0) -> np.ndarray:
        """HWC uint8 -> NCHW float32 (channel c = img[..., c] * gain[c] - bias[c]) in a buffer
        of its own, so that the next image can be prepared while the network runs on this one."""
        h, w = img.shape[:2]
        blob = np.empty((1, 3, h, w), np.float32)
        gain, bias = np.broadcast_to(gain, 3), np.broadcast_to(bias, 3)
        for c in range(3):
            np.multiply(
                img[..., 2 - c if rgb else c], np.float32(gain[c]), out=blob[0, c], casting="unsafe"
            )
            if bias[c]:
                blob[0, c] -= np.float32(bias[c])
        return blob

    def input_hw(self, default: tuple[int, int] = (640, 640)) -> tuple[int, int]:
        shape = self.input_shape
        h, w = shape[-2], shape[-1]
        return (h if isinstance(h, int) else default[0], w if isinstance(w, int) else default[1])

    def __call__(self, bgr: np.ndarray) -> list[Detection]:
        return self.detect(self.prepare(bgr))

    def prepare(self, bgr: np.ndarray) -> Prepared:
        """The network's input for one image. Independent of other calls, so a reader thread
        can prepare the next frames while `detect` runs on this one."""
        t0 = time.perf_counter()
        feed, ctx = self.preprocess(bgr)
        self.timing["pre"] += time.perf_counter() - t0
        return Prepared(feed, ctx, bgr.shape[:2])

    def detect(self, prepared: Prepared) -> list[Detection]:
        t0 = time.perf_counter()
        try:
            outputs = self.session.run(None, prepared.feed)
        except ort_errors() as err:
            h, w = prepared.image_hw
            raise DetectorError(
                f"{self.path.name}: inference failed on a {w}x{h} image "
                f"({str(err).splitlines()[0][:200]}); check --model-format"
            ) from err
        t1 = time.perf_counter()
        dets = self.postprocess(outputs, prepared.ctx, prepared.image_hw)
        self.timing["model"] += t1 - t0
        self.timing["post"] += time.perf_counter() - t1
        self.timing["frames"] += 1
        return dets

    def _finish(self, boxes, scores, classes, probs, image_hw, masks=None) -> list[Detection]:
        h, w = image_hw
        ok = scores >= self.score_threshold
        boxes, scores, classes = boxes[ok], scores[ok], classes[ok]
        probs = probs[ok] if probs is not None else None
        masks = masks[ok] if masks is not None else None
        boxes = (
            np.column_stack(
                [
                    np.clip(boxes[:, 0], 0, w),
                    np.clip(boxes[:, 1], 0, h),
                    np.clip(boxes[:, 2], 0, w),
                    np.clip(boxes[:, 3], 0, h),
                ]
            )
            if len(boxes)
            else boxes.reshape(0, 4)
        )
        keep = nms(boxes, scores, classes, self.nms_iou)
        out = []
        for i in keep:
            x1, y1, x2, y2 = (float(v) for v in boxes[i])
            if x2 - x1 < 1 or y2 - y1 < 1:
                continue
            cid = int(classes[i])
            out.append(
                Detection(
                    (x1, y1, x2, y2),
                    cid,
                    name_of(self.class_names, cid),
                    float(scores[i]),
                    probs[i].astype(np.float32) if probs is not None else None,
                    masks[i] if masks is not None else None,
                )
            )
        return out


def _top_class(cls: np.ndarray, objectness: np.ndarray | None, threshold: float):
    """Per candidate row: the best class, its score (times the objectness where the model
    has one), and which rows reach the score threshold."""
    cid = cls.argmax(1)
    scores = cls[np.arange(len(cls)), cid]
    if objectness is not None:
        scores = objectness * scores
    return cid, scores, scores >= threshold


def _grid(hw: tuple[int, int], strides, offset: float) -> tuple[np.ndarray, np.ndarray]:
    cells, st = [], []
    for s in strides:
        gh, gw = math.ceil(hw[0] / s), math.ceil(hw[1] / s)
        ys, xs = np.mgrid[0:gh, 0:gw]
        cells.append(np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float32) + offset)
        st.append(np.full(gh * gw, s, np.float32))
    return np.concatenate(cells), np.concatenate(st)


class Yolox(OnnxDetector):
    """[1, N, 5+C]: grid offsets, log sizes, objectness; BGR 0..255, top-left letterbox."""

    layout = "yolox"

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self.hw = self.input_hw((416, 416))
        self.grid, self.strides = _grid(self.hw, (8, 16, 32), 0.0)

    def preprocess(self, bgr):
        img, r, _ = letterbox(bgr, self.hw, centre=False)
        return {self.input_name: self.blob(img, rgb=False)}, r

    def postprocess(self, outputs, r, image_hw):
        out = outputs[0][0]
        if len(out) != len(self.grid):
            self.grid, self.strides = _grid(self.hw, (8, 16, 32), 0.0)
        cls = out[:, 5:]
        cid, scores, keep = _top_class(cls, out[:, 4], self.score_threshold)
        out, cid, scores, cls = out[keep], cid[keep], scores[keep], cls[keep]
        s = self.strides[keep][:, None]
        xy = (out[:, :2] + self.grid[keep]) * s
        wh = np.exp(np.clip(out[:, 2:4], -10, 10)) * s
        boxes = np.column_stack([xy - wh / 2, xy + wh / 2]) / r
        return self._finish(boxes, scores, cid, cls * out[:, 4:5], image_hw)


class Yolov5(OnnxDetector):
    """[1, N, 5+C]: decoded pixel boxes (cx, cy, w, h), objectness; RGB / 255, centred letterbox."""

    layout = "yolov5"

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self.hw = self.input_hw()

    def preprocess(self, bgr):
        img, r, pad = letterbox(bgr, self.hw, centre=True)
        return {self.input_name: self.blob(img, rgb=True, gain=1 / 255)}, (r, pad)

    def postprocess(self, outputs, ctx, image_hw):
        r, (ox, oy) = ctx
        out = outputs[0][0]
        cls = out[:, 5:]
        cid, scores, keep = _top_class(cls, out[:, 4], self.score_threshold)
        out, cid, scores, cls = out[keep], cid[keep], scores[keep], cls[keep]
        boxes = _cxcywh(out[:, :4], ox, oy, r)
        return self._finish(boxes, scores, cid, cls * out[:, 4:5], image_hw)


def _cxcywh(b: np.ndarray, ox: float, oy: float, r: float) -> np.ndarray:
    x1 = (b[:, 0] - b[:, 2] / 2 - ox) / r
    y1 = (b[:, 1] - b[:, 3] / 2 - oy) / r
    x2 = (b[:, 0] + b[:, 2] / 2 - ox) / r
    y2 = (b[:, 1] + b[:, 3] / 2 - oy) / r
    return np.column_stack([x1, y1, x2, y2])


class Ultralytics(Yolov5):
    """[1, 4+C, N]: YOLOv8/11, no objectness, names in the model metadata."""

    layout = "ultralytics"

    def postprocess(self, outputs, ctx, image_hw):
        r, (ox, oy) = ctx
        out = outputs[0][0].T
        cls = out[:, 4:]
        cid, scores, keep = _top_class(cls, None, self.score_threshold)
        out, cid, scores, cls = out[keep], cid[keep], scores[keep], cls[keep]
        return self._finish(_cxcywh(out[:, :4], ox, oy, r), scores, cid, cls, image_hw)


class RCNN(OnnxDetector):
    """torchvision Faster/Mask R-CNN export: boxes [N,4], labels [N], scores [N], masks [N,1,H,W]."""

    layout = "rcnn"

    def preprocess(self, bgr):
        shape = self.input_shape
        h, w = shape[-2], shape[-1]
        img = bgr
        scale = (1.0, 1.0)
        if isinstance(h, int) and isinstance(w, int) and (h, w) != bgr.shape[:2]:
            img = cv2.resize(bgr, (w, h))
            scale = (bgr.shape[1] / w, bgr.shape[0] / h)
        x = self.blob(img, rgb=True, gain=1 / 255)
        return {self.input_name: x if len(shape) == 4 else x[0]}, scale

    def postprocess(self, outputs, scale, image_hw):
        named = dict(zip(self.output_names, outputs, strict=True))
        boxes = _by_name(named, "box", outputs[0]).reshape(-1, 4).astype(np.float64)
        labels = _by_name(named, "label", outputs[1]).reshape(-1).astype(np.int64)
        scores = _by_name(named, "score", outputs[2]).reshape(-1).astype(np.float64)
        masks = None
        if len(outputs) >= 4:
            m = _by_name(named, "mask", outputs[3])
            m = m.reshape(m.shape[0], m.shape[-2], m.shape[-1])
            h, w = image_hw
            if m.shape[1:] != (h, w):
                m = (
                    np.stack([cv2.resize(mi.astype(np.float32), (w, h)) for mi in m])
                    if len(m)
                    else np.zeros((0, h, w))
                )
            masks = m > 0.5
        boxes = boxes * np.array([scale[0], scale[1], scale[0], scale[1]])
        return self._finish(boxes, scores, labels, None, image_hw, masks)


def _by_name(named: dict, key: str, fallback):
    for name, value in named.items():
        if key in name.lower():
            return value
    return fallback


class Picodet(OnnxDetector):
    """Per-level class scores [1,N,C] and DFL boxes [1,N,4*(R+1)]; RGB ImageNet-normalised, plain resize."""

    layout = "picodet"

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self.hw = self.input_hw((320, 320))

    # (rgb/255 - mean) / std as one multiply-add per channel
    _GAIN = 1 / (255 * IMAGENET_STD)
    _BIAS = IMAGENET_MEAN / IMAGENET_STD

    def preprocess(self, bgr):
        h, w = self.hw
        img = cv2.resize(bgr, (w, h), interpolation=cv2.INTER_CUBIC)
        x = self.blob(img, rgb=True, gain=self._GAIN, bias=self._BIAS)
        return {self.input_name: x}, (bgr.shape[1] / w, bgr.shape[0] / h)

    def postprocess(self, outputs, scale, image_hw):
        cls_out, box_out = _pair_levels(outputs, len(self.class_names))
        all_boxes, all_scores, all_cls, all_probs = [], [], [], []
        for cls, reg in zip(cls_out, box_out, strict=True):
            cls, reg = cls[0], reg[0]
            n = len(cls)
            stride = _stride_for(n, self.hw)
            cid, sc, ok = _top_class(cls, None, self.score_threshold)
            keep = np.flatnonzero(ok)
            if not len(keep):
                continue
            gw = math.ceil(self.hw[1] / stride)
            cx = (keep % gw + 0.5) * stride
            cy = (keep // gw + 0.5) * stride
            bins = reg[keep].reshape(len(keep), 4, -1)
            e = np.exp(bins - bins.max(-1, keepdims=True))
            p = e / e.sum(-1, keepdims=True)
            dist = (p * np.arange(p.shape[-1])).sum(-1) * stride
            all_boxes.append(
                np.column_stack(
                    [cx - dist[:, 0], cy - dist[:, 1], cx + dist[:, 2], cy + dist[:, 3]]
                )
            )
            all_scores.append(sc[keep])
            all_cls.append(cid[keep])
            all_probs.append(cls[keep])
        if not all_boxes:
            return []
        boxes = np.concatenate(all_boxes) * np.array([scale[0], scale[1], scale[0], scale[1]])
        return self._finish(
            boxes,
            np.concatenate(all_scores),
            np.concatenate(all_cls),
            np.concatenate(all_probs),
            image_hw,
        )


def _stride_for(n: int, hw: tuple[int, int]) -> int:
    for s in (8, 16, 32, 64, 128):
        if math.ceil(hw[0] / s) * math.ceil(hw[1] / s) == n:
            return s
    raise DetectorError(f"picodet level with {n} cells matches no stride for input {hw}")


def _class_count(model_format: str, probe) -> int | None:
    """How many classes a single-output detector's test run says it has (YOLOX and YOLOv5:
    [1, N, 5 + classes]; Ultralytics: [1, 4 + classes, N]); None where it does not say."""
    if not probe or len(probe) != 1:
        return None
    shape = np.asarray(probe[0]).shape
    if len(shape) != 3:
        return None
    if model_format in ("yolox", "yolov5") and shape[-1] > 5:
        return int(shape[-1] - 5)
    if model_format == "ultralytics" and 4 < shape[1] < shape[2]:
        return int(shape[1] - 4)
    return None


def _pair_levels(outputs, num_classes: int):
    """Pair class and box heads by shape, not by name (paddle2onnx names are arbitrary)."""
    cls = sorted((o for o in outputs if o.shape[-1] == num_classes), key=lambda o: -o.shape[1])
    box = sorted((o for o in outputs if o.shape[-1] != num_classes), key=lambda o: -o.shape[1])
    return cls, box


LAYOUTS = {
    "yolox": Yolox,
    "yolov5": Yolov5,
    "ultralytics": Ultralytics,
    "rcnn": RCNN,
    "picodet": Picodet,
}


def _metadata_names(session, path: Path) -> list[str] | None:
    """Class names from the model's metadata (Ultralytics writes `names` as a Python dict
    literal); None when it has none; DetectorError when they are there but unusable."""
    meta = session.get_modelmeta().custom_metadata_map
    raw = meta.get("names")
    if not raw:
        return None
    try:
        data = ast.literal_eval(raw)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return None
    try:
        return names_from(data) or None
    except ValueError as err:  # BadNumber: ids that are not small whole numbers, names not text
        raise DetectorError(
            f"--model {path}: its metadata 'names' is not a list or an {{id: name}} mapping "
            f"of class names ({err}); pass --labels FILE"
        ) from err


def _layouts_of(session, probe_outputs, fed: list[int] | None = None) -> list[str]:
    """The layouts whose output shapes the model's test run has, most specific first (`fed`:
    the input shape the test run used, which sets a dynamic input's size)."""
    outs = [np.asarray(o) for o in probe_outputs]
    names = " ".join(o.name.lower() for o in session.get_outputs())
    inp = session.get_inputs()[0]
    fit = []
    if len(outs) in (3, 4) and (("box" in names and "score" in names) or len(inp.shape) == 3):
        fit.append("rcnn")
    if len(outs) >= 4 and len(outs) % 2 == 0 and all(o.ndim == 3 for o in outs):
        fit.append("picodet")
    if len(outs) == 1 and outs[0].ndim == 3:
        _, a, b = outs[0].shape
        shape = fed or inp.shape
        h = shape[-2] if isinstance(shape[-2], int) else 640
        w = shape[-1] if isinstance(shape[-1], int) else 640
        cells = sum(math.ceil(h / s) * math.ceil(w / s) for s in (8, 16, 32))
        if a < b and a > 4:
            fit.append("ultralytics")
        if a == cells:
            fit.append("yolox")
        if a == 3 * cells or a == 3 * (cells + math.ceil(h / 64) * math.ceil(w / 64)):
            fit.append("yolov5")
    return fit


def _shapes(session, probe_outputs) -> str:
    return ", ".join(
        f"{o.name}{list(np.asarray(p).shape)}"
        for o, p in zip(session.get_outputs(), probe_outputs, strict=True)
    )


def _sniff_layout(session, probe_outputs, fed: list[int] | None = None) -> str:
    fit = _layouts_of(session, probe_outputs, fed)
    if fit:
        return fit[0]
    raise DetectorError(
        f"cannot recognise the model's output layout ({_shapes(session, probe_outputs)}); "
        f"supported: {', '.join(LAYOUTS)}; pick one with --model-format"
    )


def providers(ort) -> list[str]:
    """onnxruntime's execution providers: the CPU's, or CUDA's first in a Ray task that was
    given a GPU (`--ray-gpus-per-task`, executors.py sets OBJTRACK_GPU), which then needs an
    onnxruntime with CUDA (the onnxruntime-gpu package) on the worker."""
    if not os.environ.get("OBJTRACK_GPU"):
        return ["CPUExecutionProvider"]
    if "CUDAExecutionProvider" not in ort.get_available_providers():
        raise DetectorError(
            "this task was given a GPU (--ray-gpus-per-task) but onnxruntime here has no CUDA "
            "provider: install onnxruntime-gpu instead of onnxruntime on the GPU workers"
        )
    return ["CUDAExecutionProvider", "CPUExecutionProvider"]


def load_detector(
    path: str | Path,
    model_format: str = "auto",
    *,
    labels: str | Path | None = None,
    score_threshold: float = 0.3,
    nms_iou: float = 0.45,
    threads: int = 1,
) -> OnnxDetector:
    import onnxruntime as ort

    path = Path(path)
    if model_format not in FORMATS:
        raise DetectorError(
            f"unknown --model-format {model_format!r}; choose one of {', '.join(FORMATS)}"
        )
    check_input(path, "--model", DetectorError)
    if not path.is_file():
        raise DetectorError(f"--model {path}: no such file")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = max(1, threads)
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    if threads > 1:  # spin-waiting threads starve the rest of a 2-core robot
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        session = ort.InferenceSession(str(path), sess_options=opts, providers=providers(ort))
    except (*ort_errors(), OSError) as err:
        raise DetectorError(
            f"--model {path}: not a loadable ONNX model ({str(err).splitlines()[0][:200]})"
        ) from err
    inp = session.get_inputs()[0]
    channels = inp.shape[-3] if len(inp.shape) >= 3 else None
    if len(inp.shape) not in (3, 4) or (isinstance(channels, int) and channels != 3):
        raise DetectorError(
            f"--model {path}: input '{inp.name}' has shape {inp.shape}; objtrack feeds colour "
            "images as [1, 3, H, W] (or [3, H, W]): export the model with a 3-channel image input"
        )
    # A test run, whatever the format: a format given that the outputs do not have (yolox
    # named for a PicoDet) crashed in the decoding, or decoded nothing, without a word.
    shape = [
        d
        if isinstance(d, int)
        else (3 if i == len(inp.shape) - 3 else 1 if i == 0 and len(inp.shape) == 4 else 320)
        for i, d in enumerate(inp.shape)
    ]
    try:
        probe = session.run(None, {inp.name: np.zeros(shape, np.float32)})
    except ort_errors() as err:
        raise DetectorError(
            f"--model {path}: a test run failed ({str(err).splitlines()[0][:200]}); pick --model-format"
        ) from err
    at_word = False  # a format named for outputs of no layout objtrack knows
    if model_format == "auto":
        model_format = _sniff_layout(session, probe, shape)
    elif not (fit := _layouts_of(session, probe, shape)):
        at_word = True
    elif model_format not in fit:
        # outputs of a layout objtrack knows, and another one named: they would not decode
        # (an export of a layout it does not recognise is taken at the user's word)
        looks = f"; its outputs are {fit[0]}'s: pass --model-format {fit[0]} (or auto)"
        raise DetectorError(
            f"--model {path}: --model-format {model_format} does not fit the model's outputs "
            f"({_shapes(session, probe)}){looks}"
        )
    from_model = _metadata_names(session, path) if labels is None else None
    if labels is not None:
        names = read_labels(labels)
    else:
        names = from_model or (coco91() if model_format == "rcnn" else list(COCO80))
    classes = _class_count(model_format, probe)
    if classes is not None and classes != len(names):
        given = (
            f"--labels has {len(names)} names"
            if labels is not None
            else (
                f"objtrack would name them from {'the model' if from_model else 'COCO-80'} "
                f"({len(names)} names)"
            )
        )
        raise DetectorError(
            f"--model {path}: its outputs ({_shapes(session, probe)}) hold {classes} classes, but "
            f"{given}: every detection would get another class's name; pass --labels FILE with "
            f"its {classes} class names, one per line"
        )
    if model_format == "picodet" and probe is not None:
        widths = {np.asarray(o).shape[-1] for o in probe}
        if len(names) not in widths:
            raise DetectorError(
                f"--model {path}: picodet class heads have widths {sorted(widths)}, labels have {len(names)} names; pass --labels"
            )
    det = LAYOUTS[model_format](session, path, names, score_threshold, nms_iou)
    if at_word:  # one blank image through the whole detector: its decoding must fit too
        try:
            det(np.zeros((*det.input_hw((416, 416)), 3), np.uint8))
        except (IndexError, ValueError, KeyError, *ort_errors()) as err:
            raise DetectorError(
                f"--model {path}: its outputs ({_shapes(session, probe)}) do not decode as "
                f"--model-format {model_format} ({type(err).__name__}: {str(err)[:160]}); "
                "pick another format"
            ) from err
    return det
