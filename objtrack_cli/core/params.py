"""Map parameters, the paper's preset and the default that holds on real data."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

from objtrack_cli.core import association, labels
from objtrack_cli.errors import ConfigError

ASSOCIATIONS = tuple(association.ASSOCIATIONS)
LABEL_POLICIES = tuple(labels.LABEL_POLICIES)
LIFTS = ("mean", "median-inner")
DEPTH_SCORES = ("clamp", "plateau")
EXTENTS = ("size", "points")
UP_AXES = ("auto", "x", "-x", "y", "-y", "z", "-z")

# The IoU threshold each association uses when none is given (reproj-iou: the paper's 0.9).
DEFAULT_IOU = {name: r.default_iou for name, r in association.ASSOCIATIONS.items()}


@dataclass(frozen=True)
class MapParams:
    """Every knob of the map. Field docs are shown by `objtrack run --help`."""

    alpha: float = 0.4  # weight of the class probability in S_obj (paper: 0.4)
    dmin: float = 0.8  # metres; S_depth is 0 at or below (paper: 0.8)
    dmax: float = 3.0  # metres; S_depth is 1 at or above (paper: 3.0)
    depth_score: str = "clamp"  # clamp (paper) | plateau (falls again beyond dmax)
    lift: str = "mean"  # mean (paper) | median-inner (robust, falls back to the whole box)
    inner_fraction: float = 0.5  # part of the box used by median-inner
    min_depth: float = 0.1  # metres; depth readings outside [min_depth, max_depth] are invalid
    max_depth: float = 10.0
    association: str = "reproj-iou"  # reproj-iou (paper) | iou3d | centroid | hybrid
    iou: float | None = None  # association threshold; None: the association's default
    k: int = 3  # nearest stored objects compared (paper: 3)
    gate: float = 0.5  # metres; 3D gate of centroid/hybrid, at least this large
    gap: float = 0.1  # metres; geometric: same-class boxes this close are one object
    near_size_ratio: float = 3.0  # geometric: touching boxes of two classes join within this
    drift: float = 0.05  # m per sqrt(s); geometric: same-class reach grows as odometry drifts
    gate_scale: float = 0.75  # hybrid: gate grows to gate_scale * object extent
    label_policy: str = "objectness"  # objectness | maxprob | latest | vote | bayes
    class_compatible: bool = False  # different classes match only if similar in size
    max_size_ratio: float = 2.5  # size ratio beyond which two classes are different objects
    # (extent points: of the two largest sides of the 3D boxes, else of the metric w x h)
    fuse_position: bool = False  # weighted mean of observations instead of replacement
    merge_duplicates: bool = False  # merge objects that converge onto each other
    one_to_one: bool = False  # at most one detection of a frame per stored object
    min_score: float = 0.0  # detections below this class probability are skipped
    min_observations: int = 1  # objects seen fewer times stay tentative: kept, not reported
    # size (paper: w x h at the box's depth) | points (the 3D box of the object's depth pixels)
    extent: str = "size"
    iou_3d: float = 0.2  # geometric association: 3D IoU of the boxes that joins them
    containment: float = 0.5  # geometric association: share of the smaller box inside the other
    support: bool = True  # extent points: drop the table/floor an object stands on (needs up)
    box_share: int = 4  # extent points: one box face in this many may be an outlier (fusion)
    # report objects detected in at least this share of the frames they were in view (0: off)
    min_detection_rate: float = 0.0
    # the world's up: auto (estimated per bag) | x | -x | y | -y | z | -z | ux,uy,uz
    up: str = "auto"

    @property
    def iou_threshold(self) -> float:
        return DEFAULT_IOU[self.association] if self.iou is None else self.iou

    def validate(self) -> MapParams:
        def bad(key: str, why: str) -> ConfigError:
            return ConfigError(f"parameter '{key}' {why}", key=key)

        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise bad(f.name, f"must be a finite number, got {value}")
        if not 0.0 <= self.alpha <= 1.0:
            raise bad("alpha", f"must be in [0, 1], got {self.alpha}")
        if self.dmin < 0 or self.dmin >= self.dmax:
            raise bad(
                "dmin", f"must satisfy 0 <= dmin < dmax, got dmin={self.dmin}, dmax={self.dmax}"
            )
        if not 0 < self.inner_fraction <= 1:
            raise bad("inner_fraction", f"must be in (0, 1], got {self.inner_fraction}")
        if self.min_depth < 0 or self.min_depth >= self.max_depth:
            raise bad("min_depth", "must satisfy 0 <= min_depth < max_depth")
        if self.iou is not None and not 0.0 <= self.iou <= 1.0:
            raise bad("iou", f"must be in [0, 1], got {self.iou}")
        if self.k < 1:
            raise bad("k", f"must be >= 1, got {self.k}")
        if self.gate <= 0:
            raise bad("gate", f"must be positive, got {self.gate}")
        if self.gate_scale < 0:
            raise bad("gate_scale", f"must be >= 0, got {self.gate_scale}")
        if self.gap < 0:
            raise bad("gap", f"must be >= 0, got {self.gap}")
        if self.drift < 0:
            raise bad("drift", f"must be >= 0, got {self.drift}")
        if self.near_size_ratio < 1:
            raise bad("near_size_ratio", "must be >= 1")
        if self.max_size_ratio < 1:
            raise bad("max_size_ratio", "must be >= 1")
        for key in ("iou_3d", "containment"):
            if not 0.0 <= getattr(self, key) <= 1.0:
                raise bad(key, f"must be in [0, 1], got {getattr(self, key)}")
        if self.association == "geometric" and self.extent != "points":
            raise bad(
                "association",
                "geometric compares the 3D boxes of the depth points: it needs extent 'points' "
                f"(got extent {self.extent!r}; with 'size' use hybrid, centroid, iou3d or reproj-iou)",
            )
        parse_up(self.up)
        if self.box_share < 1:
            raise bad("box_share", f"must be >= 1, got {self.box_share}")
        if not 0.0 <= self.min_detection_rate <= 1.0:
            raise bad("min_detection_rate", f"must be in [0, 1], got {self.min_detection_rate}")
        if self.min_observations < 1:
            raise bad("min_observations", f"must be >= 1, got {self.min_observations}")
        if not 0.0 <= self.min_score <= 1.0:
            raise bad("min_score", f"must be in [0, 1], got {self.min_score}")
        for key, allowed in (
            ("association", ASSOCIATIONS),
            ("label_policy", LABEL_POLICIES),
            ("lift", LIFTS),
            ("depth_score", DEPTH_SCORES),
            ("extent", EXTENTS),
        ):
            if getattr(self, key) not in allowed:
                raise bad(key, f"must be one of {', '.join(allowed)}; got {getattr(self, key)!r}")
        return self

    def to_dict(self) -> dict:
        out = asdict(self)
        out["iou_effective"] = self.iou_threshold
        return out

    def with_(self, **changes) -> MapParams:
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ConfigError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        return replace(self, **changes).validate()


def parse_up(text: str) -> tuple[float, float, float] | None:
    """The up vector a setting names (unit length), or None for `auto`."""
    t = str(text).strip().lower()
    if t == "auto":
        return None
    axes = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
    if t.lstrip("+-") in axes:
        sign = -1.0 if t.startswith("-") else 1.0
        return tuple(sign * v for v in axes[t.lstrip("+-")])
    try:
        v = [float(x) for x in t.split(",")]
    except ValueError:
        v = []
    if len(v) == 3 and all(map(math.isfinite, v)):
        # scaled by its largest component first: squares of 1e308 overflow, of 1e-200 vanish
        big = max(map(abs, v))
        v = [x / big for x in v] if big > 0 else v
    n = math.sqrt(sum(x * x for x in v)) if len(v) == 3 else 0.0
    if not (len(v) == 3 and all(map(math.isfinite, v)) and n > 1e-9):
        raise ConfigError(
            f"parameter 'up' must be auto, x, -x, y, -y, z, -z or a non-zero vector ux,uy,uz; got {text!r}",
            key="up",
        )
    return (v[0] / n, v[1] / n, v[2] / n)


PRESETS: dict[str, MapParams] = {
    # Exactly the paper: k=3, re-projection IoU > 0.9, alpha 0.4, mean depth, clamped S_depth,
    # stored object replaced wholesale when S_obj is higher.
    "paper": MapParams(),
    # What holds on real poses and real depth (see README, "Why the default differs").
    # Each part chosen by benchmarks/ablate_preset.py (simulated bags with odometry drift,
    # simulated and real detectors, and the real TUM cabinet).
    "robust": MapParams(
        lift="median-inner",
        association="geometric",
        label_policy="vote",
        class_compatible=True,
        max_size_ratio=6.0,
        fuse_position=True,
        min_observations=3,
        extent="points",
        k=8,
        min_detection_rate=0.2,
    ),
}
DEFAULT_PRESET = "robust"


def preset(name: str = DEFAULT_PRESET) -> MapParams:
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") from None
