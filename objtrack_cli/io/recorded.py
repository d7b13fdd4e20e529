"""Detections that were computed elsewhere: a Detection2DArray topic, or a JSON Lines file.

JSON Lines schema (one object per line, one line per frame):
    {"stamp_ns": 1341841278842700000,
     "detections": [{"box": [x1, y1, x2, y2], "class_id": 56, "class": "chair",
                     "score": 0.83, "probs": [...optional, one per class...]}]}
"""

from __future__ import annotations

import contextlib
import json
import threading
from array import array
from collections import Counter
from pathlib import Path

import numpy as np

from objtrack_cli.core.types import Detection
from objtrack_cli.errors import DecodeError, DetectorError
from objtrack_cli.io.bags import BUNDLED_NOTE, Bag
from objtrack_cli.io.inputs import check_input
from objtrack_cli.io.labels import COCO80, name_of
from objtrack_cli.io.streams import msg_stamp, zero_is_sim_time
from objtrack_cli.numbers import INT64_MAX, INT64_MIN, finite_array, number, numbers
from objtrack_cli.numbers import stamp as numbers_stamp

DETECTION_TYPE = "vision_msgs/msg/Detection2DArray"
LABELINFO_TYPE = "vision_msgs/msg/LabelInfo"


class RecordedDetections:
    """Detections by stamp; `for_stamp` gives a frame's: those of the stamp `pair_frames`
    paired with its colour stamp (before pairing: the nearest within a tolerance).

    Held as an index, not as objects: the sorted stamps and, for each, where its detections
    are (a line of the JSON Lines file, read again when asked; or a message's bytes, kept in
    one buffer). A 200 MB detections file costs 24 bytes a line instead of its parsed objects
    (several GB). Problems are counted once, when the index is built."""

    def __init__(
        self,
        stamps,
        starts,
        lengths,
        read,
        source: str,
        problems: Counter | None = None,
        close=None,
        sizes: Counter | None = None,
    ) -> None:
        self.sizes = sizes or Counter()  # (width, height) the lines say their boxes are for
        order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")  # keeps file order
        self._stamps = np.asarray(stamps, dtype=np.int64)[order]
        self._starts = np.asarray(starts, dtype=np.int64)[order]
        self._lengths = np.asarray(lengths, dtype=np.int64)[order]
        self._read = read  # (start, length) -> list[Detection]
        self.source = source
        self.problems = problems or Counter()
        self._cache: dict[int, list[Detection]] = {}
        self._paired: dict[int, int] | None = None  # frame stamp -> its detections' stamp
        self.close = close or (lambda: None)  # the file the lines are read from, for one

    def __len__(self) -> int:
        """How many distinct stamps have detections."""
        return len(np.unique(self._stamps))

    def _at(self, stamp: int) -> list[Detection]:
        """Every detection recorded at exactly `stamp` (several lines or messages joined)."""
        got = self._cache.get(stamp)
        if got is None:
            lo = int(np.searchsorted(self._stamps, stamp, side="left"))
            hi = int(np.searchsorted(self._stamps, stamp, side="right"))
            got = []
            for k in range(lo, hi):
                got.extend(self._read(int(self._starts[k]), int(self._lengths[k])))
            if len(self._cache) >= 8:  # a frame asks once; keep only the last few
                self._cache.pop(next(iter(self._cache)))
            self._cache[stamp] = got
        return got

    def matched(self, stamps: np.ndarray, tolerance_ns: int) -> int:
        """How many of the frame `stamps` (sorted) have detections within `tolerance_ns`."""
        if not len(self._stamps) or not len(stamps):
            return 0
        return int(np.count_nonzero(_nearest_gap(self._stamps, stamps) <= tolerance_ns))

    def span(self) -> tuple[int, int] | None:
        """The first and last stamp with detections, ns."""
        return (int(self._stamps[0]), int(self._stamps[-1])) if len(self._stamps) else None

    def pair_frames(self, frame_stamps: np.ndarray, tolerance_ns: int) -> None:
        """Pair the bag's colour stamps (every one, also of frames dropped later) with the
        detection stamps one to one, closest first (core.sync, as colour with depth):
        `for_stamp` then gives each frame only its own detections. Without it, a frame the
        detector skipped took its neighbour's within the tolerance, which at 60 Hz or with a
        half-rate detector counted each detection twice. Detection stamps a frame had nearer
        ones for (a detector faster than the camera) are counted, not used."""
        from objtrack_cli.core.sync import pair_nearest

        mine = np.unique(self._stamps)
        frames = np.asarray(frame_stamps, dtype=np.int64)
        got = pair_nearest(frames, mine, tolerance_ns)
        self._paired = dict(
            zip(frames[got.rgb_index].tolist(), mine[got.depth_index].tolist(), strict=True)
        )
        lag = _steady_lag(mine[got.depth_index], np.sort(frames))
        if lag is not None:
            late, period = lag
            paired = (
                "each is paired with the next image"
                if late >= period / 2
                else f"each is paired with the image {late:.1f} ms before it, its own only if "
                "that is its lag"
            )
            self.problems[
                f"detections stamped a steady {late:.1f} ms after the latest image before them "
                f"(or that plus whole frame periods of {period:.1f} ms), never as an image: the "
                f"detector's own clock? {paired}; stamp detections with their image's "
                "header.stamp"
            ] += len(got.rgb_index)
        left = np.setdiff1d(mine, mine[got.depth_index])
        if len(left) and len(frames):
            gap = _nearest_gap(np.sort(frames), left)
            lost = int(np.count_nonzero(gap <= tolerance_ns))
            if lost:
                self.problems["detection stamps left over (their frame took a nearer one)"] += lost

    def for_stamp(self, stamp_ns: int, tolerance_ns: int = 25_000_000) -> list[Detection] | None:
        """A frame's detections: after `pair_frames`, those of the stamp paired with it (the
        tolerance given then counts); before, the nearest stamp within `tolerance_ns`."""
        if not len(self._stamps):
            return None
        if self._paired is not None:
            own = self._paired.get(int(stamp_ns))
            return None if own is None else self._at(own)
        i = int(np.searchsorted(self._stamps, stamp_ns))
        if i < len(self._stamps) and int(self._stamps[i]) == stamp_ns:
            return self._at(stamp_ns)
        best = None
        for j in (i - 1, i):
            if 0 <= j < len(self._stamps):
                dt = abs(int(self._stamps[j]) - stamp_ns)
                if dt <= tolerance_ns and (best is None or dt < best[0]):
                    best = (dt, int(self._stamps[j]))
        return self._at(best[1]) if best else None


def _steady_lag(stamps: np.ndarray, frames: np.ndarray) -> tuple[float, float] | None:
    """(lag, period) in ms of detections that are never stamped as any image is, but all about
    the same time after the latest image before them: a detector node stamping its messages
    with now(), not with the image's header.stamp. A detection cannot come before its image,
    so the lag is taken from the image before; it is known only up to whole periods (80 ms at
    30 Hz reads as 13.3). None otherwise."""
    from objtrack_cli.core.sync import median_step

    if len(stamps) < 10 or len(frames) < 3:
        return None
    k = np.searchsorted(frames, stamps, side="right") - 1
    ok = k >= 0
    lag = (stamps[ok] - frames[k[ok]]) / 1e6
    period = median_step(frames) / 1e6
    if len(lag) < 10 or period <= 0 or np.count_nonzero(lag < 0.5) > 0.1 * len(lag):
        return None
    median = float(np.median(lag))
    steady = float(np.percentile(lag, 95) - np.percentile(lag, 5)) <= period / 4
    return (median, period) if steady and median >= 1.0 else None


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


def from_topic(
    bag: Bag,
    topic: str,
    labels: list[str] | None = None,
    camera_frame: str = "",
    other_cameras: set[str] | frozenset[str] = frozenset(),
) -> RecordedDetections:
    """Read a vision_msgs/Detection2DArray topic; class ids map through LabelInfo, --labels or
    COCO-80. Messages in the frame of another camera of the bag (`other_cameras`: a robot's
    rear camera, whose stamps match the front one's) are left out and counted; all of them:
    refused. A frame no image topic has (a detector's own name) is not judged."""
    topic = bag.resolve(topic, DetectorError)
    if bag.topics[topic].msgtype != DETECTION_TYPE:
        raise DetectorError(
            f"--detections-topic {topic}: {bag.topics[topic].msgtype} is not {DETECTION_TYPE}"
        )
    names_by_id = _label_map(bag)
    names = labels or list(COCO80)
    problems: Counter = Counter()
    packed = _Packed()  # the detections as flat arrays, made into objects when a frame asks
    stamps, starts, lengths = array("q"), array("q"), array("q")
    unset: list[tuple[int, int]] = []  # messages stamped 0: (index, receive time)
    other: Counter = Counter()  # messages of another camera, by frame
    recent: dict[bytes, None] = {}  # the last messages' bytes, oldest first
    named: Counter = Counter()  # messages in a frame no image topic has, by frame
    seen, holding, failed = 0, 0, None
    for raw in bag.messages([topic]):
        seen += 1
        # The same bytes again among the last messages, stamp included: a second publisher
        # (a node launched twice, a relay recorded beside its source) would double every
        # detection. Unstamped messages repeat whenever the scene does: not compared.
        if (bag.header_stamp(topic, raw.data) or 0) > 0:
            data = bytes(raw.data)
            if data in recent:
                problems["detection messages repeated exactly (two publishers?): used once"] += 1
                continue
            recent[data] = None
            if len(recent) > 64:  # a window, not the whole topic in memory
                del recent[next(iter(recent))]
        try:
            msg = bag.decode(topic, raw.data)
        except DecodeError as err:
            problems["undecodable detections message"] += 1
            failed = failed or err
            continue
        frame = _frame_of(msg)
        if frame in other_cameras:
            other[frame] += 1
            continue
        if frame and camera_frame and frame != camera_frame:
            named[frame] += 1
        stamp = _stamp_of(msg)
        if stamp is None:
            unset.append((len(stamps), raw.log_ns))
        stamps.append(stamp or 0)
        starts.append(len(packed))
        lengths.append(packed.add(_message_detections(msg, names_by_id, names, problems)))
        holding += bool(msg.detections)
    undecodable = problems["undecodable detections message"]
    # Messages with no detection decode under any layout (Foxy's vision_msgs as Humble's): a
    # topic where every message that holds one fails is as undecodable as one where all do.
    if seen and undecodable and (undecodable == seen or not holding):
        raise DetectorError(_undecodable(bag, topic, seen, undecodable, failed))
    if other:
        frames = ", ".join(f"{f!r} ({n})" for f, n in other.most_common())
        if not len(stamps):
            raise DetectorError(
                f"{topic}: its detections are for another camera than the "
                f"colour images' ({camera_frame!r}): frame {frames}; pass the --rgb-topic they "
                "were made on"
            )
        for f, n in other.items():
            problems[f"detection messages of frame {f!r} (another camera) left out"] += n
    boxes = np.frombuffer(packed.boxes, dtype=np.float64)
    if len(boxes) >= 40 and np.all(np.abs(boxes) <= 1.5):
        problems[
            "detections whose boxes all lie within [0, 1.5] (normalised coordinates? objtrack "
            "reads boxes in pixels)"
        ] += len(boxes) // 4
    if unset and not zero_is_sim_time(np.frombuffer(stamps, dtype=np.int64), unset[0][1]):
        # unset headers: the receive time, which is the image's plus the detector's latency
        for k, log_ns in unset:
            stamps[k] = log_ns
        problems["messages without a stamp (their receive time used)"] += len(unset)
    source = f"topic {topic}"
    if named:  # a detector naming its own frame: not wrong, but worth a word in run.json
        frames = ", ".join(repr(f) for f in sorted(named))
        source += f" (its frame {frames}, taken as the colour camera's)"
    return RecordedDetections(stamps, starts, lengths, packed.get, source, problems)


class _Packed:
    """Detections without probabilities or masks (a Detection2DArray's) as flat arrays:
    about 60 bytes each instead of a message's bytes (its covariance alone is 288) or an
    object (~450)."""

    def __init__(self) -> None:
        self.boxes, self.scores = array("d"), array("d")
        self.class_ids, self.name_index = array("q"), array("q")
        self.names: list[str] = []
        self._index: dict[str, int] = {}

    def __len__(self) -> int:
        return len(self.scores)

    def add(self, dets: list[Detection]) -> int:
        for d in dets:
            self.boxes.extend(d.box)
            self.scores.append(d.score)
            self.class_ids.append(d.class_id)
            if d.class_name not in self._index:
                self._index[d.class_name] = len(self.names)
                self.names.append(d.class_name)
            self.name_index.append(self._index[d.class_name])
        return len(dets)

    def get(self, start: int, n: int) -> list[Detection]:
        b = self.boxes
        return [
            Detection(
                (b[4 * i], b[4 * i + 1], b[4 * i + 2], b[4 * i + 3]),
                self.class_ids[i],
                self.names[self.name_index[i]],
                self.scores[i],
            )
            for i in range(start, start + n)
        ]


def _nearest_gap(sorted_stamps: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """For each of `stamps`, its distance to the nearest of `sorted_stamps` (not empty)."""
    k = np.searchsorted(sorted_stamps, stamps)
    last = len(sorted_stamps) - 1
    below = np.abs(stamps - sorted_stamps[np.clip(k - 1, 0, last)])
    above = np.abs(sorted_stamps[np.clip(k, 0, last)] - stamps)
    return np.minimum(below, above)


def _frame_of(msg) -> str:
    """The camera frame a detections message names: its header's, else its first
    detection's ('' when neither says)."""
    for h in (
        getattr(msg, "header", None),
        *(getattr(d, "header", None) for d in msg.detections[:1]),
    ):
        frame = str(getattr(h, "frame_id", "") or "").lstrip("/")
        if frame:
            return frame
    return ""


def _stamp_of(msg) -> int | None:
    """A detections message's stamp: its header's; where that is 0, its first detection's
    own header (Detection2D has one in ROS 1 and ROS 2, and some nodes stamp only those with
    the image's time); else None (0 everywhere: sim time's first instant, or unset)."""
    ns = msg_stamp(msg, 0)
    if ns > 0:
        return ns
    for d in msg.detections[:1]:
        if (ns := msg_stamp(d, 0)) > 0:
            return ns
    return None


def _message_detections(msg, names_by_id: dict, names: list[str], problems: Counter) -> list:
    dets = []
    for d in msg.detections:
        if not d.results:
            problems["detection without hypothesis"] += 1
            continue
        best = max(d.results, key=lambda r: _hypothesis(r)[1])
        cls, score = _hypothesis(best)
        cls = cls.strip()  # " 56 " is class 56
        if not cls:  # no class at all: not something a class map can hold (and eval refuses)
            problems["detection with an empty class"] += 1
            continue
        if cls.lstrip("-").isdigit():
            # 20 digits are beyond 64 bits already; int() of 5000 digits raises
            cid = int(cls) if len(cls.lstrip("-")) <= 19 else INT64_MAX + 1
            if not INT64_MIN <= cid <= INT64_MAX:
                problems["class id beyond 64 bits"] += 1
                continue
            name = names_by_id.get(cid) or name_of(names, cid)
        else:
            name = cls
            cid = names.index(cls) if cls in names else -1
        cx, cy = _centre(d.bbox)
        sx, sy = float(d.bbox.size_x), float(d.bbox.size_y)
        dets.append(
            Detection((cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2), cid, name, score)
        )
    return dets


def _undecodable(bag: Bag, topic: str, n: int, bad: int, err: DecodeError | None) -> str:
    """Why no message of a detections topic that holds a detection decodes, and what to do."""
    text = (
        f"{topic}: none of its {n} messages decodes as {DETECTION_TYPE} ({err})"
        if bad == n
        else f"{topic}: {bad} of its {n} messages do not decode as {DETECTION_TYPE} ({err}) "
        "and the others hold no detection"
    )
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
    """One detection from JSON; raises ValueError (BadNumber) with what is wrong."""
    if not isinstance(obj, dict):
        raise ValueError("detection is not an object")
    box = numbers(obj.get("box"), 4, "'box' [x1, y1, x2, y2]", text=True)
    score = float(number(obj.get("score"), "'score'", text=True, at_least=0.0, at_most=1.0))
    cid = int(number(obj.get("class_id", -1), "'class_id'", integer=True, text=True))
    name = obj.get("class")
    if not isinstance(name, str) or not name:
        name = name_of(names, cid)
    probs = obj.get("probs")
    if probs is not None:
        # probabilities: what lies outside [0, 1] is clipped as the label policies clip it
        # anyway (and 1e300 would overflow float32)
        probs = np.clip(finite_array(probs, "'probs'"), 0.0, 1.0).astype(np.float32)
    return Detection(box, cid, name, score, probs)


BOMS = {  # UTF-32's first: its little-endian mark starts as UTF-16's does
    b"\xff\xfe\x00\x00": "UTF-32",
    b"\x00\x00\xfe\xff": "UTF-32",
    b"\xef\xbb\xbf": "UTF-8",
    b"\xff\xfe": "UTF-16",
    b"\xfe\xff": "UTF-16",
}


def _jsonl_line(
    line: bytes, names: list[str], problems: Counter
) -> tuple[int, list, tuple[int, int] | None] | None:
    """(stamp, detections, (width, height) of the image the boxes are for, when the line
    says) of one line, or None for a broken line (counted)."""
    try:
        row = json.loads(line)
        if not isinstance(row, dict):
            raise ValueError("a line is not an object")
        stamp = numbers_stamp(row.get("stamp_ns"), text=True)
        dets_in = row.get("detections", [])
        if not isinstance(dets_in, list):
            raise ValueError("'detections' is not a list")
    except (ValueError, UnicodeDecodeError, RecursionError):  # BadNumber is a ValueError
        problems["broken line in detections file"] += 1
        return None
    dets = []
    for obj in dets_in:
        try:
            dets.append(parse_detection(obj, names))
        except ValueError:
            problems["broken detection in detections file"] += 1
    w, h = row.get("width"), row.get("height")
    size = (w, h) if all(isinstance(v, int) and not isinstance(v, bool) for v in (w, h)) else None
    return stamp, dets, size


def from_jsonl(path: str | Path, labels: list[str] | None = None) -> RecordedDetections:
    """Index a detections file in one pass (broken lines and detections counted, not fatal);
    a frame's line is read and parsed again when it asks (RecordedDetections)."""
    path = Path(path)
    names = labels or list(COCO80)
    problems: Counter = Counter()
    sizes: Counter = Counter()
    stamps, starts, lengths = array("q"), array("q"), array("q")
    lines = named = 0
    try:
        check_input(path, "--detections", DetectorError)  # read again per frame: no pipe
        # Kept open for the run and read again through this one descriptor: a file replaced
        # meanwhile (`objtrack detect -o FILE --force` elsewhere, an editor's save) is not
        # read at the old one's offsets (which dropped most detections, without a word).
        f = path.open("rb")
    except OSError as err:
        raise DetectorError(f"--detections {path}: cannot read ({err.strerror or err})") from err
    try:
        with contextlib.ExitStack() as on_error:
            on_error.callback(f.close)
            head = f.read(4)
            for bom, enc in BOMS.items():
                if head.startswith(bom) and enc != "UTF-8":
                    raise DetectorError(
                        f"--detections {path}: the file is {enc} text; objtrack reads JSON "
                        f"Lines in UTF-8: convert it (iconv -f {enc} -t UTF-8)"
                    )
            offset = 3 if head.startswith(b"\xef\xbb\xbf") else 0  # a UTF-8 byte order mark
            f.seek(offset)
            for line in f:
                start, offset = offset, offset + len(line)
                if not line.strip():
                    continue
                lines += 1
                got = _jsonl_line(line, names, problems)
                if labels and got is not None and got[1] and b'"class"' in line:
                    named += 1  # a detection's own class name wins over --labels
                if got is not None:
                    if got[2] is not None:
                        sizes[got[2]] += 1
                    stamps.append(got[0])
                    starts.append(start)
                    lengths.append(len(line))
            if lines and not len(stamps):
                raise DetectorError(
                    f"--detections {path}: no readable line (expected JSON Lines with stamp_ns "
                    "and detections)"
                )
            on_error.pop_all()
    except OSError as err:
        raise DetectorError(f"--detections {path}: cannot read ({err.strerror or err})") from err

    if named:
        problems[
            "lines whose detections name their class: --labels names only those without one"
        ] += named
    repeated = len(stamps) - len(np.unique(np.frombuffer(stamps, dtype=np.int64)))
    if repeated:  # two detectors, or a file appended to itself: said, not silently doubled
        problems["lines whose stamp_ns an earlier line has (their detections joined)"] += repeated

    lock = threading.Lock()  # one file position, and frames may be asked from two threads

    def read(start: int, length: int) -> list[Detection]:
        with lock:
            f.seek(start)
            line = f.read(length)
        got = _jsonl_line(line, names, Counter())
        return got[1] if got else []

    return RecordedDetections(
        stamps, starts, lengths, read, f"file {path}", problems, f.close, sizes
    )


def is_detections_file(f) -> bool:
    """Whether a file (binary, open) is a detections JSON Lines file as `objtrack detect` writes
    it: empty, or its first line an object with `stamp_ns` and `detections`. What --force may
    replace where a detections file is written."""
    first = f.readline(1 << 20)
    if not first.strip():
        return not f.read(1)
    row = json.loads(first.decode("utf-8-sig"))
    return isinstance(row, dict) and "stamp_ns" in row and "detections" in row
