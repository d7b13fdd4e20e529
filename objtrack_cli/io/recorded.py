"""Detections that were computed elsewhere: a Detection2DArray topic, or a JSON Lines file.

JSON Lines schema (one object per line, one line per frame):
    {"stamp_ns": 1341841278842700000,
     "detections": [{"box": [x1, y1, x2, y2], "class_id": 56, "class": "chair",
                     "score": 0.83, "probs": [...optional, one per class...]}]}
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import numpy as np

from objtrack_cli.core.types import Detection
from objtrack_cli.errors import DecodeError, DetectorError
from objtrack_cli.io.bags import BUNDLED_NOTE, Bag
from objtrack_cli.io.labels import COCO80, name_of

DETECTION_TYPE = "vision_msgs/msg/Detection2DArray"
LABELINFO_TYPE = "vision_msgs/msg/LabelInfo"


class RecordedDetections:
    """Detections by stamp; `for_stamp` matches a frame's colour stamp (exact, else nearest)."""

    def __init__(
        self, by_stamp: dict[int, list[Detection]], source: str, problems: Counter | None = None
    ) -> None:
        self.by_stamp = by_stamp
        self.source = source
        self.problems = problems or Counter()
        self._stamps = np.array(sorted(by_stamp), dtype=np.int64)

    def __len__(self) -> int:
        return len(self.by_stamp)

    def for_stamp(self, stamp_ns: int, tolerance_ns: int = 25_000_000) -> list[Detection] | None:
        got = self.by_stamp.get(stamp_ns)
        if got is not None or not len(self._stamps):
            return got
        i = int(np.searchsorted(self._stamps, stamp_ns))
        best = None
        for j in (i - 1, i):
            if 0 <= j < len(self._stamps):
                dt = abs(int(self._stamps[j]) - stamp_ns)
                if dt <= tolerance_ns and (best is None or dt < best[0]):
                    best = (dt, int(self._stamps[j]))
        return self.by_stamp[best[1]] if best else None


def detection_topics(bag: Bag) -> list[str]:
    return bag.topics_of(DETECTION_TYPE)


def _label_map(bag: Bag) -> dict[int, str]:
    out: dict[int, str] = {}
    for topic in bag.topics_of(LABELINFO_TYPE):
        for raw in bag.messages([topic]):
            for vc in bag.decode(topic, raw.data).class_map:
                out[int(vc.class_id)] = vc.class_name
    return out


def _hypothesis(res) -> tuple[str, float]:
    hyp = getattr(res, "hypothesis", None)
    if hyp is not None:  # ROS2 Humble and later
        return str(hyp.class_id), float(hyp.score)
    return str(res.id), float(res.score)  # ROS1 (int64 id) and ROS2 Foxy (string id)


def _centre(bbox) -> tuple[float, float]:
    c = bbox.center
    pos = getattr(c, "position", None)
    if pos is not None:
        return float(pos.x), float(pos.y)
    return float(c.x), float(c.y)


def from_topic(bag: Bag, topic: str, labels: list[str] | None = None) -> RecordedDetections:
    """Read a vision_msgs/Detection2DArray topic; class ids map through LabelInfo, --labels or COCO-80."""
    topic = bag.resolve(topic)
    if bag.topics[topic].msgtype != DETECTION_TYPE:
        raise DetectorError(
            f"--detections-topic {topic}: {bag.topics[topic].msgtype} is not {DETECTION_TYPE}"
        )
    names_by_id = _label_map(bag)
    names = labels or list(COCO80)
    by_stamp: dict[int, list[Detection]] = {}
    problems: Counter = Counter()
    seen, failed = 0, None
    for raw in bag.messages([topic]):
        seen += 1
        try:
            msg = bag.decode(topic, raw.data)
        except DecodeError as err:
            problems["undecodable detections message"] += 1
            failed = failed or err
            continue
        stamp = (
            int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec) or raw.log_ns
        )
        dets = []
        for d in msg.detections:
            if not d.results:
                problems["detection without hypothesis"] += 1
                continue
            best = max(d.results, key=lambda r: _hypothesis(r)[1])
            cls, score = _hypothesis(best)
            if cls.lstrip("-").isdigit():
                cid = int(cls)
                name = names_by_id.get(cid) or name_of(names, cid)
            else:
                name = cls
                cid = names.index(cls) if cls in names else -1
            cx, cy = _centre(d.bbox)
            sx, sy = float(d.bbox.size_x), float(d.bbox.size_y)
            dets.append(
                Detection((cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2), cid, name, score)
            )
        by_stamp.setdefault(stamp, []).extend(dets)
    if seen and problems["undecodable detections message"] == seen:
        raise DetectorError(_undecodable(bag, topic, seen, failed))
    return RecordedDetections(by_stamp, f"topic {topic}", problems)


def _undecodable(bag: Bag, topic: str, n: int, err: DecodeError | None) -> str:
    """Why no message of a detections topic decodes, and what to do instead."""
    text = f"{topic}: none of its {n} messages decodes as {DETECTION_TYPE} ({err})"
    if bag.topics[topic].note == BUNDLED_NOTE:
        text += (
            "; the bag stores no definition of it and objtrack's (vision_msgs of ROS 2 Humble "
            "and later) does not fit: record with message definitions (ROS 2 Iron or later)"
        )
    return text + ", or pass --model MODEL.onnx or --detections FILE.jsonl"


def detection_to_json(det: Detection, probs: bool = True) -> dict:
    """A detection as the JSON Lines files (and, without probs, decisions.jsonl) write it."""
    out = {
        "box": [round(float(v), 3) for v in det.box],
        "class_id": det.class_id,
        "class": det.class_name,
        "score": round(float(det.score), 6),
    }
    if probs and det.probs is not None:
        out["probs"] = [round(float(v), 5) for v in det.probs]
    return out


def parse_detection(obj, names: list[str]) -> Detection:
    """One detection from JSON; raises ValueError with what is wrong."""
    if not isinstance(obj, dict):
        raise ValueError("detection is not an object")
    box = obj.get("box")
    if not isinstance(box, list) or len(box) != 4:
        raise ValueError("'box' must be [x1, y1, x2, y2]")
    box = tuple(float(v) for v in box)
    score = float(obj.get("score", float("nan")))
    if not all(map(math.isfinite, box)) or not math.isfinite(score):
        raise ValueError("box and score must be finite numbers")
    cid = int(obj.get("class_id", -1))
    name = obj.get("class")
    if not isinstance(name, str) or not name:
        name = name_of(names, cid)
    probs = obj.get("probs")
    return Detection(
        box, cid, name, score, np.asarray(probs, np.float32) if probs is not None else None
    )


def from_jsonl(path: str | Path, labels: list[str] | None = None) -> RecordedDetections:
    """Read a detections file; broken lines and detections are counted, not fatal."""
    path = Path(path)
    names = labels or list(COCO80)
    try:
        text = path.read_text()
    except OSError as err:
        raise DetectorError(f"--detections {path}: cannot read ({err.strerror or err})") from err
    except UnicodeDecodeError as err:
        raise DetectorError(f"--detections {path}: not a text (JSON Lines) file") from err
    by_stamp: dict[int, list[Detection]] = {}
    problems: Counter = Counter()
    lines = [line for line in text.splitlines() if line.strip()]
    for line in lines:
        try:
            row = json.loads(line)
            stamp = int(row["stamp_ns"])
            dets_in = row.get("detections", [])
            if not isinstance(dets_in, list):
                raise ValueError("'detections' is not a list")
        except (ValueError, KeyError, TypeError, AttributeError):
            problems["broken line in detections file"] += 1
            continue
        dets = []
        for obj in dets_in:
            try:
                dets.append(parse_detection(obj, names))
            except (ValueError, TypeError):
                problems["broken detection in detections file"] += 1
        by_stamp.setdefault(stamp, []).extend(dets)
    if lines and not by_stamp:
        raise DetectorError(
            f"--detections {path}: no readable line (expected JSON Lines with stamp_ns and detections)"
        )
    return RecordedDetections(by_stamp, f"file {path}", problems)
