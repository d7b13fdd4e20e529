"""Association rules: is a stored object the one a new observation sees?

Each rule is a function of one (observation, stored object) `Pair`, registered by name in
`ASSOCIATIONS`; `objtrack run --association NAME` and `--help` come from this table. A rule
answers whether the pair may be the same object and how good the pair is (the best-ranked
matching candidate is the one updated). Class checks are separate: core/objmap.py applies
`class_compatible` and `max_size_ratio`, whether two classes may name one physical object, from
its size.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:  # params validates names against this module's registry
    from objtrack_cli.core.params import MapParams


@dataclass(slots=True)
class Candidate:
    """One stored object a detection was compared with, as decisions.jsonl reports it."""

    id: int
    class_name: str
    iou: float  # the overlap the rule ranks by: re-projected 2D IoU (3D IoU for iou3d)
    distance: float  # centre distance, metres
    s_stored: float
    match: bool
    box: tuple[float, float, float, float] | None  # the stored object re-projected, or None
    iou_3d: float | None = None  # 3D IoU of the observation's and the object's boxes
    containment: float | None = None  # their intersection over the smaller box's volume

    def to_dict(self) -> dict:
        out = {
            "id": self.id,
            "class": self.class_name,
            "iou": self.iou,
            "distance": self.distance,
            "s_stored": self.s_stored,
            "match": self.match,
            "box": self.box,
        }
        if self.iou_3d is not None:
            out["iou_3d"] = self.iou_3d
            out["containment"] = self.containment
        return out


class Pair(NamedTuple):
    """What a rule may look at: the overlaps of the pair, its distance and its gate.

    A named tuple, not a frozen dataclass: one is made per candidate of every detection, and a
    frozen dataclass's __init__ (object.__setattr__ per field) cost more than the rule itself."""

    iou_2d: float  # re-projected stored box vs detection box
    distance: float  # centre distance, metres
    gate: float  # the 3D gate for this pair, metres
    same_class: bool
    iou_3d: float = 0.0  # observation box vs stored box (world, axis-aligned)
    containment: float = 0.0
    gap: float = math.inf  # distance between the two boxes (0 where they touch), metres
    size_ratio: float = 1.0  # of the two sizes (3D boxes, else metric w x h)
    reach: float = 0.0  # geometric: how far apart same-class boxes may be, metres


@dataclass(frozen=True)
class Rule:
    name: str
    help: str
    default_iou: float  # the threshold `--iou` sets, when not given
    fn: Callable[[Pair, MapParams, float], tuple[bool, float]]  # (hit, rank)
    overlap_3d: bool = False  # needs the 3D boxes of both sides (computed only then)
    scales_gate: bool = False  # the 3D gate grows with the pair's larger extent (gate_scale)


def _reproj_iou(p: Pair, params: MapParams, thr: float) -> tuple[bool, float]:
    return p.iou_2d > thr, p.iou_2d


def _iou3d(p: Pair, params: MapParams, thr: float) -> tuple[bool, float]:
    return p.iou_3d > thr, p.iou_3d


def _centroid(p: Pair, params: MapParams, thr: float) -> tuple[bool, float]:
    return p.distance <= p.gate, p.iou_2d - p.distance / p.gate


def _hybrid(p: Pair, params: MapParams, thr: float) -> tuple[bool, float]:
    return p.iou_2d >= thr or p.distance <= p.gate, p.iou_2d - p.distance / p.gate


def _geometric(p: Pair, params: MapParams, thr: float) -> tuple[bool, float]:
    """Overlap first. Boxes that agree (re-projected 2D IoU, or 3D IoU) join whatever the
    class: a monitor called tv, then laptop, is one object. Boxes that touch join for the same
    class (one inside the other, as a partial view lies inside the whole object, or apart by at
    most `reach`: `gap` for depth noise and pose error, growing with the time since the object
    was last seen as odometry drifts, up to the 3D gate), and for two classes only when of a
    similar size (`near_size_ratio`) and within `gap`: a chair seen close up as "bench" joins the
    chair, a book or a keyboard lying on a table, inside the table's box, stays its own object."""
    agree = p.iou_2d >= thr or p.iou_3d >= params.iou_3d
    inside = p.containment >= params.containment
    if p.same_class:
        hit = agree or inside or p.gap <= p.reach
    else:
        hit = agree or ((inside or p.gap <= params.gap) and p.size_ratio <= params.near_size_ratio)
    return hit, max(p.iou_2d, p.iou_3d, p.containment) - p.gap / max(p.reach, 1e-6)


ASSOCIATIONS: dict[str, Rule] = {
    r.name: r
    for r in (
        Rule("reproj-iou", "the paper: re-projected 2D IoU above --iou (0.9)", 0.9, _reproj_iou),
        Rule(
            "iou3d", "3D IoU of the world boxes above --iou (0.25)", 0.25, _iou3d, overlap_3d=True
        ),
        Rule("centroid", "centre distance within the 3D gate", 0.0, _centroid),
        Rule(
            "hybrid",
            "re-projected 2D IoU >= --iou (0.3) or centre within the 3D gate",
            0.3,
            _hybrid,
            scales_gate=True,
        ),
        Rule(
            "geometric",
            "3D boxes of the depth points: 2D or 3D IoU for any class; containment or --gate "
            "between the boxes for the same class",
            0.3,
            _geometric,
            overlap_3d=True,
        ),
    )
}


def size_ratio(a: tuple[float, float], b: tuple[float, float]) -> float:
    """Ratio of two metric sizes (w, h), by the square root of their areas."""
    ea, eb = max(math.sqrt(a[0] * a[1]), 1e-6), max(math.sqrt(b[0] * b[1]), 1e-6)
    return max(ea, eb) / min(ea, eb)
