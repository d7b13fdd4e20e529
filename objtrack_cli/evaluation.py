"""Load maps and ground truth from files for `objtrack eval` and `objtrack compare`.

Ground truth: the `simulate` sidecar (`<bag>.gt.json`, objects with `aabb`), or BenchBot style
(objects with `centroid` or `center`, and `extent`; `class`, `class_name`, `label`, or
`class_id` into a top-level `class_list`; optional `difficult`). Maps: objtrack's
`objects.json` (or its folder) and BenchBot results files (`class_list` + `label_probs`).
"""

from __future__ import annotations

import json
import unicodedata
from collections import Counter
from pathlib import Path

import numpy as np

from objtrack_cli.core.evaluate import GtEntry, MapEntry
from objtrack_cli.core.types import MapObject
from objtrack_cli.errors import ConfigError
from objtrack_cli.numbers import BadNumber, number, numbers


def _read_json(path: Path, what: str):
    """A JSON file's content; read once per command (eval asks for its frame name too)."""
    from objtrack_cli.io.labels import read_text

    try:
        st = Path(path).stat()
        key = (str(Path(path).resolve()), st.st_mtime_ns, st.st_size)
    except OSError:
        key = (str(path), 0, 0)  # read_text names what is wrong
    if key not in _READ:
        try:
            _READ[key] = json.loads(read_text(Path(path), what))
        except (ValueError, RecursionError) as err:  # ValueError: a 5000-digit number too
            raise ConfigError(f"{what} {path}: invalid JSON ({err})") from err
        while len(_READ) > 4:
            _READ.pop(next(iter(_READ)))
    return _READ[key]


_READ: dict[tuple, object] = {}


MAX_COORDINATE = 1e9  # metres: a million kilometres, beyond any map


def _vector(value, what: str, n: int = 3, positive: bool = False) -> np.ndarray:
    """`n` finite numbers (numbers.py: no booleans, no text, no NaN), `positive`: none below 0."""
    try:
        v = np.array(numbers(value, n, what), dtype=float)
    except BadNumber:
        raise ConfigError(f"{what} must be {n} finite numbers, got {value!r}"[:300]) from None
    if positive and (v < 0).any():
        raise ConfigError(f"{what} must not be negative, got {value!r}")
    if (np.abs(v) > MAX_COORDINATE).any():  # distances of 1e308 overflow the matching's trees
        raise ConfigError(f"{what} lies beyond {MAX_COORDINATE:g} m, got {value!r}"[:300])
    return v


def _box(o: dict, what: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(aabb (2, 3), centre or None) of an object dict in any of the accepted spellings."""
    if "aabb" in o:
        box = o["aabb"]
        if not isinstance(box, list) or len(box) != 2:
            raise ConfigError(f"{what} aabb must be two corners [min, max], got {box!r}"[:300])
        lo = _vector(box[0], f"{what} aabb min")
        hi = _vector(box[1], f"{what} aabb max")
        if (hi < lo).any():
            raise ConfigError(f"{what}: aabb max is below its min")
        return np.stack([lo, hi]), None
    if "bbox" in o and isinstance(o["bbox"], dict) and "min" in o["bbox"]:
        if "max" not in o["bbox"]:
            raise ConfigError(f"{what} bbox has 'min' but no 'max'")
        lo, hi = (
            _vector(o["bbox"]["min"], f"{what} bbox min"),
            _vector(o["bbox"]["max"], f"{what} bbox max"),
        )
        return np.stack([lo, hi]), None
    centre = o.get("centroid", o.get("center", o.get("position")))
    if centre is None or "extent" not in o:
        raise ConfigError(
            f"{what} has neither 'aabb' nor 'centroid'/'center' with 'extent' (keys: {', '.join(sorted(o))})"
        )
    c = _vector(centre, f"{what} centroid")
    e = _vector(o["extent"], f"{what} extent", positive=True)
    return np.stack([c - e / 2, c + e / 2]), c


def _class_of(o: dict, classes, what: str) -> str:
    """The object's class name; where it has none usable, an error saying what is wrong with
    the class it gives (its own name, or a class_id into the top-level class_list)."""
    for key in ("class", "class_name", "label"):
        if isinstance(o.get(key), str) and o[key]:
            # one Unicode form (NFC): 'cupé' written decomposed (NFD, as macOS tools and some
            # annotation exporters write it) is the same class, not a wrong one
            return unicodedata.normalize("NFC", o[key])
    cid = o.get("class_id")
    if isinstance(classes, list) and _whole(cid) and 0 <= cid < len(classes):
        return unicodedata.normalize("NFC", str(classes[cid]))
    problems = [
        f"'{key}' must be a non-empty string, got {o[key]!r}"
        for key in ("class", "class_name", "label")
        if key in o and o[key] is not None
    ]
    if "class_id" in o and cid is not None:
        if not _whole(cid):
            problems.append(f"'class_id' must be a whole number, got {cid!r}")
        elif classes is None:
            problems.append(f"'class_id' {cid} needs a top-level 'class_list'")
        elif not isinstance(classes, list):
            problems.append(f"'class_list' must be a list, got {type(classes).__name__}")
        else:
            problems.append(
                f"'class_id' {cid} is outside 'class_list' ({len(classes)} classes, ids 0 to "
                f"{len(classes) - 1})"
                if classes
                else f"'class_id' {cid} is outside 'class_list', which is empty"
            )
    if not problems:
        raise ConfigError(f"{what} has no class ('class', 'class_name', 'label' or 'class_id')")
    raise ConfigError(f"{what}: {'; '.join(problems)}"[:300])


def _whole(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


_YES = {"true", "yes", "1"}
_NO = {"false", "no", "0"}


def _flag(o: dict, key: str, what: str) -> bool:
    """A yes/no field: JSON true/false, 0/1, or the words true/false, yes/no, 1/0 in any case;
    absent or null is no. Anything else is refused: `bool("no")` would read it as yes."""
    value = o.get(key)
    if value is None or isinstance(value, bool):
        return bool(value)
    if (_whole(value) or isinstance(value, float)) and value in (0, 1):  # 1.0: pandas, numpy
        return value == 1
    if isinstance(value, str) and value.strip().lower() in _YES | _NO:
        return value.strip().lower() in _YES
    raise ConfigError(
        f"{what}: '{key}' must be true or false (or yes/no, 1/0), got {value!r}"[:300]
    )


def _objects(data, path: Path, what: str) -> list:
    if isinstance(data, list):
        objs = data
    elif isinstance(data, dict):
        if "objects" not in data:  # run.json, compare.json...: no map at all, not an empty one
            keys = ", ".join(sorted(map(str, data))[:6])
            raise ConfigError(
                f"{what} {path}: no 'objects' list (its keys: {keys}); give objects.json (or "
                "the output folder), or BenchBot objects"
            )
        objs = data["objects"]
    else:
        raise ConfigError(
            f"{what} {path}: expected a JSON object with 'objects', got {type(data).__name__}"
        )
    if not isinstance(objs, list) or not all(isinstance(o, dict) for o in objs):
        raise ConfigError(f"{what} {path}: 'objects' must be a list of objects")
    return objs


def _entry(c, aabb, label: str, probs: dict[str, float], flips: int, oid) -> MapEntry:
    return MapEntry(np.asarray(c, float), label, np.asarray(aabb, float), probs, flips, oid)


def history_probs(history: dict[str, int], label: str, s_poc: float) -> dict[str, float]:
    """Class probabilities of an object written before objects.json carried `label_probs`:
    the share of each class in its history, the label at least its own detector score."""
    total = sum(history.values()) or 1
    probs = {k: n / total for k, n in history.items()}
    probs[label] = max(probs.get(label, 0.0), s_poc)
    return probs


def entry_from_object(o: MapObject) -> MapEntry:
    lo, hi = o.bounds()
    return _entry(o.position, np.stack([lo, hi]), o.class_name, o.label_probs(), o.flips, o.id)


def load_map(path: Path) -> list[MapEntry]:
    """objects.json (objtrack) or a BenchBot results file (objects with label_probs/centroid/extent)."""
    path = Path(path)
    if path.is_dir():
        path = path / "objects.json"
    data = _read_json(path, "map")
    # one id for ten objects: the tables named them all alike
    _refuse_repeated_ids(_objects(data, path, "map"), f"map {path}")
    out = []
    if isinstance(data, dict) and "class_list" in data:
        classes = data["class_list"]
        if not isinstance(classes, list) or not all(isinstance(c, str) for c in classes):
            raise ConfigError(f"map {path}: 'class_list' must be a list of class names")
        for i, o in enumerate(_objects(data, path, "map")):
            what = f"map {path} object {i}"
            aabb, c = _box(o, what)
            raw = o.get("label_probs")
            if not isinstance(raw, list) or len(raw) != len(classes):
                raise ConfigError(f"{what}: label_probs must have one value per class_list entry")
            probs = _probabilities(dict(zip(classes, raw, strict=True)), what)
            real = {k: v for k, v in probs.items() if k != "background"}
            label = o.get("label") or (max(real, key=real.get) if real else "background")
            centre = c if c is not None else aabb.mean(axis=0)
            out.append(_entry(centre, aabb, label, probs, 0, o.get("id", i)))
        return out
    for i, o in enumerate(_objects(data, path, "map")):
        what = f"map {path} object {o.get('id', i)}"
        label = _class_of(o, None, what)
        if "bbox" in o:
            aabb, _ = _box(o, what)
        else:  # objects.json before 3D boxes: a w x w x h box at the position
            c = _vector(o.get("position"), f"{what} position")
            w, h = _vector(o.get("size"), f"{what} size", n=2, positive=True)
            aabb = np.stack([c - np.array([w, w, h]) / 2, c + np.array([w, w, h]) / 2])
        centre = _vector(o["position"], f"{what} position") if "position" in o else aabb.mean(0)
        probs = o.get("label_probs")
        if isinstance(probs, dict):
            probs = _probabilities(probs, what)
        else:
            history = o.get("class_history") or {label: 1}
            if not isinstance(history, dict):
                raise ConfigError(f"{what}: class_history must map classes to counts")
            history = _class_numbers(history, what + " class_history {k}", at_least=0.0)
            s_poc = _number(o.get("s_poc", 0.0), f"{what} s_poc", at_least=0.0, at_most=1.0)
            probs = history_probs(history, label, float(s_poc))
        flips = _number(
            o.get("label_changes", 0), f"{what} label_changes", integer=True, at_least=0
        )
        out.append(_entry(centre, aabb, label, probs, int(flips), o.get("id", i)))
    return out


def _number(value, what: str, **bounds) -> float | int:
    """numbers.number, its refusal a ConfigError (exit 2, naming the file and object)."""
    try:
        return number(value, what, **bounds)
    except BadNumber as err:
        raise ConfigError(str(err)[:300]) from None


def _class_numbers(raw: dict, name: str, **bounds) -> dict[str, float]:
    """A class -> number table's values as floats within `bounds` (NaN, infinities, text and
    booleans refused, exit 2); `name` says where, with `{k}` for the class: label_probs are
    probabilities in [0, 1], a class_history's counts are at least 0."""
    return {str(k): float(_number(v, name.format(k=repr(k)), **bounds)) for k, v in raw.items()}


def _probabilities(raw: dict, what: str) -> dict[str, float]:
    return _class_numbers(raw, what + " label_probs[{k}]", at_least=0.0, at_most=1.0)


def world_frames(map_path: Path, gt_path: Path) -> tuple[str | None, str | None]:
    """The world frames the map and the ground truth name (None where a file names none)."""
    map_path = Path(map_path)
    if map_path.is_dir():
        map_path = map_path / "objects.json"
    names = []
    for path, what in ((map_path, "map"), (Path(gt_path), "--gt")):
        data = _read_json(path, what)
        frame = data.get("world_frame") if isinstance(data, dict) else None
        names.append(str(frame) if frame is not None else None)
    return names[0], names[1]


def foreign_class_note(metrics: dict) -> str | None:
    """A note when matched objects carry classes the ground truth never uses (COCO's 'dining
    table' against BenchBot's 'table', 'couch' against 'sofa'): their class counts as wrong,
    which more often means two label sets than a wrong detector."""
    rows = metrics.get("per_object", [])
    gt_classes = {row["gt_class"] for row in rows}
    foreign = Counter(
        row["map_class"] for row in rows if row.get("map_class") not in (None, *gt_classes)
    )
    if not foreign:
        return None
    listed = ", ".join(
        f"'{n}' ({c})" for n, c in sorted(foreign.items(), key=lambda x: (-x[1], x[0]))
    )
    return (
        f"matched objects of classes the ground truth never uses: {listed}; each counts as a "
        "wrong class (are map and ground truth named from different label sets?)"
    )


def load_gt(path: Path) -> list[GtEntry]:
    """The `simulate` sidecar (<bag>.gt.json) or BenchBot-style ground truth (see the module doc)."""
    data = _read_json(path, "--gt")
    classes = data.get("class_list") if isinstance(data, dict) else None
    out = []
    objects = _objects(data, path, "--gt")
    if objects and all(
        isinstance(o, dict) and {"s_obj", "observations"} <= o.keys() for o in objects
    ):
        raise ConfigError(
            f"--gt {path}: this is an objtrack map (objects.json), not ground truth: give the "
            "annotated objects (simulate's <bag>.gt.json, or BenchBot ground truth)"
        )
    for i, o in enumerate(objects):
        what = f"--gt {path} object {o.get('id', i)}"
        aabb, centre = _box(o, what)
        gid = o.get("id", i + 1)
        if not isinstance(gid, (int, str)) or isinstance(gid, bool):
            gid = str(gid)
        label = _class_of(o, classes, what)
        difficult, group = _flag(o, "difficult", what), _flag(o, "isgroup", what)
        out.append(GtEntry(gid, label, aabb, difficult, centre, group))
    if not out:
        raise ConfigError(f"--gt {path}: no objects in ground truth")
    # a file listed twice (concatenated): every miss counted twice, recall halved
    _refuse_repeated_ids(objects, f"--gt {path}")
    return out


def _id_text(value) -> str:
    """An object id as the tables show it: 1, 1.0 and "1" are one id."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return str(value)


def _refuse_repeated_ids(objects: list, what: str) -> None:
    """Ids the file gives more than once (an object without one is numbered, not listed)."""
    seen: dict[str, int] = {}
    for o in objects:
        if isinstance(o, dict) and "id" in o and not isinstance(o["id"], bool):
            key = _id_text(o["id"])
            seen[key] = seen.get(key, 0) + 1
    twice = [k for k, n in seen.items() if n > 1]
    if twice:
        raise ConfigError(
            f"{what}: {len(twice)} object id(s) appear more than once "
            f"({', '.join(twice[:5])}{' ...' if len(twice) > 5 else ''}); each object once"
        )


def flat_box_note(objects: list[MapEntry], truth: list[GtEntry]) -> str | None:
    """Boxes without volume (points annotated as boxes, a map of sizes 0) score 0 in OMQ's
    3D IoU whatever their place: said, so that an OMQ of 0 is not read as a bad map."""
    flat = [
        name
        for name, boxes in (
            ("ground-truth", [g.aabb for g in truth]),
            ("map", [o.aabb for o in objects]),
        )
        if boxes
        and sum(float(np.prod(np.asarray(b)[1] - np.asarray(b)[0])) <= 0 for b in boxes)
        > len(boxes) / 2
    ]
    if not flat:
        return None
    return (
        f"most {' and '.join(flat)} boxes have no volume: OMQ (3D IoU) counts them 0, "
        "whatever their place; F1 and class scores do not need volume"
    )


def find_gt(bag: Path) -> Path | None:
    """`BAG.gt.json` beside a bag (`simulate` writes it), or None."""
    bag = Path(bag)
    if bag.name in ("", ".", ".."):  # `.`: the folder it names
        bag = bag.resolve()
    cand = bag.with_name(bag.name + ".gt.json")
    return cand if cand.exists() else None
