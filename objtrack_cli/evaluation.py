"""Load maps and ground truth from files for `objtrack eval` and `objtrack compare`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from objtrack_cli.core.evaluate import GtEntry, MapEntry
from objtrack_cli.core.types import MapObject
from objtrack_cli.errors import ConfigError


def _read_json(path: Path, what: str):
    try:
        return json.loads(Path(path).read_text())
    except OSError as err:
        raise ConfigError(f"{what} {path}: cannot read ({err.strerror})") from err
    except json.JSONDecodeError as err:
        raise ConfigError(f"{what} {path}: invalid JSON ({err})") from err


def _entry(position, size, label: str, history: dict[str, int], s_poc: float, flips: int):
    """One objtrack object as evaluation sees it, from memory or from objects.json alike:
    a box of width x width x height, class probabilities from its class history."""
    c = np.asarray(position, float)
    w, h = size
    half = np.array([w, w, h]) / 2
    total = sum(history.values()) or 1
    probs = {k: n / total for k, n in history.items()}
    # The maintained label carries at least its own detector score.
    probs[label] = max(probs.get(label, 0.0), s_poc)
    return MapEntry(c, label, np.stack([c - half, c + half]), probs, flips)


def entry_from_object(o: MapObject) -> MapEntry:
    return _entry(o.position, o.size, o.class_name, o.class_counts, o.s_poc, o.flips)


def load_map(path: Path) -> list[MapEntry]:
    """objects.json (objtrack) or a BenchBot results file (objects with label_probs/centroid/extent)."""
    path = Path(path)
    if path.is_dir():
        path = path / "objects.json"
    data = _read_json(path, "map")
    out = []
    if "class_list" in data:
        classes = data["class_list"]
        for o in data.get("objects", []):
            c, e = np.asarray(o["centroid"], float), np.asarray(o["extent"], float)
            probs = dict(zip(classes, o["label_probs"], strict=False))
            label = o.get("label") or max(probs, key=probs.get)
            out.append(MapEntry(c, label, np.stack([c - e / 2, c + e / 2]), probs))
        return out
    for o in data.get("objects", []):
        history = o.get("class_history") or {o["class"]: 1}
        out.append(
            _entry(
                o["position"],
                o["size"],
                o["class"],
                history,
                o.get("s_poc", 0.0),
                int(o.get("label_changes", 0)),
            )
        )
    return out


def load_gt(path: Path) -> list[GtEntry]:
    """The `simulate` sidecar (<bag>.gt.json) or BenchBot ground truth (objects with centroid/extent/class)."""
    data = _read_json(path, "--gt")
    out = []
    for i, o in enumerate(data.get("objects", [])):
        if "aabb" in o:
            aabb = np.asarray(o["aabb"], float)
        else:
            c, e = np.asarray(o["centroid"], float), np.asarray(o["extent"], float)
            aabb = np.stack([c - e / 2, c + e / 2])
        out.append(
            GtEntry(
                int(o.get("id", i + 1)),
                o.get("class") or o.get("class_name") or o.get("label"),
                aabb,
            )
        )
    if not out:
        raise ConfigError(f"--gt {path}: no objects in ground truth")
    return out


def find_gt(bag: Path) -> Path | None:
    cand = Path(bag).with_name(Path(bag).name + ".gt.json")
    return cand if cand.exists() else None
