"""Records that flow one way: Detection (2D) -> Observation (3D) -> Decision, MapObject."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from objtrack_cli.core.fusion import BoxFusion

EXISTENCE_PRIOR = 5.0  # observations: an object seen 5 times exists with odds 1:1


@dataclass(frozen=True)
class Camera:
    """Pinhole camera of one frame: K, image size, 4x4 world-from-camera pose (OpenCV optical axes)."""

    K: np.ndarray
    width: int
    height: int
    T_world_cam: np.ndarray

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def projector(self) -> tuple[float, ...]:
        """R^T (row-major), t, fx, fy, cx, cy as plain floats, for per-candidate projection.

        Computed once per camera (functools.cached_property takes a lock on every first
        access on Python 3.10 and 3.11, which costs more than the tuple).
        """
        got = self.__dict__.get("_projector")
        if got is None:
            T, K = self.T_world_cam.tolist(), self.K.tolist()
            got = (
                *(float(T[r][c]) for c in range(3) for r in range(3)),  # R^T, row-major
                *(float(T[r][3]) for r in range(3)),
                *(float(v) for v in (K[0][0], K[1][1], K[0][2], K[1][2])),
            )
            object.__setattr__(self, "_projector", got)
        return got


@dataclass
class Detection:
    """One 2D detection: xyxy box in image pixels, class, score in [0, 1].

    `probs` is the full class-probability vector when the detector gives one (used by the
    `bayes` label policy); `mask` is a boolean HxW instance mask when it gives one (used by
    the depth lift, as the paper did with Mask R-CNN).
    """

    box: tuple[float, float, float, float]
    class_id: int
    class_name: str
    score: float
    probs: np.ndarray | None = None
    mask: np.ndarray | None = None

    @property
    def width(self) -> float:
        return self.box[2] - self.box[0]

    @property
    def height(self) -> float:
        return self.box[3] - self.box[1]


@dataclass
class Observation:
    """A detection lifted into the world: where it is, how far it was, how big it looked.

    With the `points` extent it also carries the world box of the object's own depth pixels
    (`lo`, `hi`) and the share of the box's depth samples they are (`coverage`); `position`
    is then that box's centre.
    """

    detection: Detection
    position: np.ndarray  # (3,) world frame, metres
    distance: float  # depth along the optical axis, metres
    size: tuple[float, float]  # metric width, height (w_px * d / fx, h_px * d / fy)
    stamp_ns: int
    frame_index: int
    box: tuple[float, float, float, float]  # detection box clipped to the image
    points: np.ndarray | None = None  # (n, 3) world points of the object's surface
    lo: np.ndarray | None = None  # (3,) world box of the surface points, min corner
    hi: np.ndarray | None = None
    coverage: float | None = None
    n_points: int = 0

    @property
    def has_box(self) -> bool:
        return self.lo is not None

    def upright(self, up):
        """This view's upright box (core.geometry.UprightBox: extent along its yaw, across it
        and along `up`) from its surface points, or None without points."""
        from objtrack_cli.core.geometry import upright_box  # geometry imports this module

        return None if self.points is None else upright_box(self.points, up)


@dataclass
class MapObject:
    """One maintained object: its label and scores (as the label policy decides), its
    position and metric size, the fused 3D box of its depth points (`geometry`) and a bounded
    sample of them (`sample_parts`: arrays the map appends and drops, never changes in place,
    which the MCAP writer relies on), and its observation and view counts."""

    id: int
    class_id: int
    class_name: str
    position: np.ndarray
    size: tuple[float, float]
    s_obj: float
    s_poc: float
    s_depth: float
    distance: float
    first_seen_ns: int
    last_seen_ns: int
    n_obs: int = 0  # observations fused into it (the map counts the first one too)
    n_view: int = 0  # frames it was in view since first seen (with min_detection_rate)
    class_counts: dict[str, int] = field(default_factory=dict)
    log_probs: dict[str, float] = field(default_factory=dict)
    log_other: float = 0.0  # what every class not in log_probs has accumulated
    best_prob: dict[str, float] = field(default_factory=dict)
    fused_sum: list[float] | None = None  # weighted sums of x, y, z, width, height
    fused_weight: float = 0.0
    flips: int = 0
    geometry: BoxFusion | None = None  # the fused 3D box (extent "points")
    sample_parts: list = field(default_factory=list)  # a bounded sample of its surface points
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)  # the world's up, for boxes without points

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned box (min, max corners): the fused box of the object's depth points,
        or, without points, its metric width and height at its position (height along up)."""
        if self.geometry is not None and self.geometry.n:
            return self.geometry.bounds()
        w, h = self.size
        up = np.abs(np.asarray(self.up, dtype=float))
        half = (w * (1.0 - up) + h * up) / 2
        c = np.asarray(self.position, dtype=float)
        return c - half, c + half

    def upright(self):
        """The upright box (core.geometry.UprightBox) of its surface sample within its fused
        box (points outside it are the outliers the fusion left out), or None."""
        from objtrack_cli.core.geometry import upright_box  # geometry imports this module

        if not self.sample_parts:
            return None
        sample = np.concatenate(self.sample_parts)
        lo, hi = self.bounds()
        inside = np.all((sample >= lo - 0.01) & (sample <= hi + 0.01), axis=1)
        return upright_box(sample[inside], self.up)

    def _bbox_dict(self, lo, hi) -> dict:
        out = {
            "min": [round(float(v), 6) for v in lo],
            "max": [round(float(v), 6) for v in hi],
            "extent": [round(float(b - a), 6) for a, b in zip(lo, hi, strict=True)],
            "from": "depth points" if self.geometry is not None and self.geometry.n else "size",
        }
        box = self.upright()
        if box is not None:
            out["upright"] = {
                "center": [round(float(v), 6) for v in box.center],
                "size": [round(float(v), 6) for v in box.size],
                "yaw": round(float(box.yaw), 6),
                "yaw_from": [round(float(v), 6) for v in box.axis0],
                "up": [round(float(v), 6) for v in box.up],
            }
        return out

    def label_probs(self) -> dict[str, float]:
        """The object's class distribution: the share of its observations that gave each class,
        times the odds that it exists at all, n / (n + EXISTENCE_PRIOR) after n observations;
        what is missing up to 1 is background. (Measured on the TUM desk and the simulated
        rooms: better OMQ than the mean detector score, which says how sure one detection was,
        not which class a persistent object has.)"""
        total = sum(self.class_counts.values())
        if not total:
            return {self.class_name: min(max(self.s_poc, 0.0), 1.0)}
        exists = total / (total + EXISTENCE_PRIOR)
        counts = dict(self.class_counts)
        others = max((n for c, n in counts.items() if c != self.class_name), default=0)
        if counts.get(self.class_name, 0) <= others:  # the policy chose a less observed class:
            counts[self.class_name] = others + 1  # it stays the peak, as the map says
        share = sum(counts.values())
        return {k: exists * n / share for k, n in sorted(counts.items())}

    def to_dict(self, world_frame: str) -> dict:
        lo, hi = self.bounds()
        return {
            "id": self.id,
            "class_id": self.class_id,
            "class": self.class_name,
            "s_obj": round(self.s_obj, 6),
            "s_poc": round(self.s_poc, 6),
            "s_depth": round(self.s_depth, 6),
            "position": [round(float(v), 6) for v in self.position],
            "frame_id": world_frame,
            "size": [round(float(v), 6) for v in self.size],
            "bbox": self._bbox_dict(lo, hi),
            "distance_at_label": round(self.distance, 6),
            "first_seen_ns": self.first_seen_ns,
            "last_seen_ns": self.last_seen_ns,
            "observations": self.n_obs,
            **({"frames_in_view": self.n_view} if self.n_view else {}),
            "class_history": dict(sorted(self.class_counts.items())),
            "label_probs": {k: round(v, 6) for k, v in self.label_probs().items()},
            "label_changes": self.flips,
        }


@dataclass
class Decision:
    """What the map did with one detection: exactly one per detection, skipped ones included,
    plus one per merge of two converged objects (action "merged", detection_index -1)."""

    frame_index: int
    stamp_ns: int
    detection_index: int
    action: str  # inserted | replaced | kept | skipped | merged
    object_id: int | None = None
    reason: str | None = None
    old_class: str | None = None
    new_class: str | None = None
    s_new: float | None = None
    s_stored: float | None = None
    s_poc: float | None = None
    s_depth: float | None = None
    iou: float | None = None
    distance_3d: float | None = None
    # the k nearest stored objects compared (core/association.py Candidate)
    candidates: list = field(default_factory=list)

    def to_dict(self) -> dict:
        out = {"action": self.action}
        for key in (
            "object_id",
            "reason",
            "old_class",
            "new_class",
            "s_new",
            "s_stored",
            "s_poc",
            "s_depth",
            "iou",
            "distance_3d",
        ):
            value = getattr(self, key)
            if value is not None:
                out[key] = round(value, 6) if isinstance(value, float) else value
        out["candidates"] = [
            {k: _rounded(v) for k, v in c.to_dict().items()} for c in self.candidates
        ]
        return out


def _rounded(v):
    if isinstance(v, float):
        return round(v, 6)
    if isinstance(v, tuple | list):
        return [_rounded(x) for x in v]
    return v
