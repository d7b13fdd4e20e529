"""Label policies: which class a stored object keeps when a new observation of it arrives.

Each policy is a function registered by name in `LABEL_POLICIES`; `--label-policy NAME` and
its help come from this table. A policy answers whether the new observation's class (and,
for the replacing policies without position fusion, its whole record) replaces the stored one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the registry is read by --help, which should not import numpy (0.1 s)
    from objtrack_cli.core.types import Detection, MapObject

DEFAULT_NUM_CLASSES = 80
LOG_FLOOR = 1e-6


@dataclass(frozen=True)
class Vote:
    """What a policy sees of the new observation."""

    detection: Detection
    s_new: float  # its objectness score
    s_poc: float  # its class probability


def _objectness(o: MapObject, v: Vote, names: Sequence[str] | None) -> bool:
    return v.s_new > o.s_obj


def _maxprob(o: MapObject, v: Vote, names: Sequence[str] | None) -> bool:
    return v.s_poc > o.s_poc


def _latest(o: MapObject, v: Vote, names: Sequence[str] | None) -> bool:
    return True


def _vote(o: MapObject, v: Vote, names: Sequence[str] | None) -> bool:
    """Most observations, then best probability, then name."""
    name = v.detection.class_name
    counts, best = o.class_counts, o.best_prob
    keys = [(c, best.get(n, 0.0), n) for n, c in counts.items() if n != name]
    keys.append((counts.get(name, 0) + 1, max(best.get(name, 0.0), v.s_poc), name))
    winner = max(keys)[2]
    return winner == name and winner != o.class_name


def _bayes(o: MapObject, v: Vote, names: Sequence[str] | None) -> bool:
    logs = dict(o.log_probs)
    add_log_probs(logs, o.log_other, detection_log_probs(v.detection, names))
    winner = max(logs, key=lambda c: (logs[c], c))
    return winner == v.detection.class_name and winner != o.class_name


@dataclass(frozen=True)
class Policy:
    name: str
    help: str
    fn: Callable[[MapObject, Vote, Sequence[str] | None], bool]


LABEL_POLICIES: dict[str, Policy] = {
    p.name: p
    for p in (
        Policy("objectness", "the paper: replace when S_obj is higher", _objectness),
        Policy("maxprob", "replace when the class probability is higher", _maxprob),
        Policy("latest", "the newest observation's class", _latest),
        Policy("vote", "the most observed class (ties: best score)", _vote),
        Policy("bayes", "the highest accumulated log probability", _bayes),
    )
}


def add_log_probs(logs: dict[str, float], log_other: float, add: dict[str, float]) -> float:
    """Add one detection's log probabilities to `logs` in place; return the new 'other' total.

    A class first seen now starts from what every unseen class has accumulated so far.
    """
    rest = add["__other__"]
    for name in add:
        if name != "__other__":
            logs.setdefault(name, log_other)
    for name in logs:
        logs[name] += add.get(name, rest)
    return log_other + rest


def detection_log_probs(det: Detection, class_names: Sequence[str] | None) -> dict[str, float]:
    """A detection's class log probabilities: its full vector when it has one, else its score
    for its class and the rest spread evenly over the other classes."""
    if det.probs is not None and class_names and len(det.probs) == len(class_names):
        import numpy as np

        probs = np.clip(np.asarray(det.probs, dtype=float), LOG_FLOOR, 1.0)
        out = {
            name: float(np.log(pv))
            for name, pv in zip(class_names, probs, strict=True)
            if pv > 0.01
        }
        out["__other__"] = float(np.log(LOG_FLOOR + 0.01))
        out.setdefault(det.class_name, float(np.log(max(det.score, LOG_FLOOR))))
        return out
    n = len(class_names) if class_names else DEFAULT_NUM_CLASSES
    s = min(max(det.score, LOG_FLOOR), 1 - LOG_FLOOR)
    return {det.class_name: math.log(s), "__other__": math.log((1 - s) / max(n - 1, 1))}
