"""A simulated detector driven by ground-truth masks: a measuring instrument, not a model.

It fails the way real detectors are seen to fail, with seeded randomness:
- misses objects whose mask is tiny (< min_pixels) and some others at random (miss_rate);
- close up (< close_range m) or cut by the image border, it often gives a WRONG class with
  HIGH confidence (the paper's chair -> "traffic light" 0.97): close_confusion;
- far away (> far_range m) it gives wrong classes with LOW confidence: far_confusion;
- in between it is mostly right and confident.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CONFUSIONS = {
    "chair": ("traffic light", "umbrella", "bench"),
    "tv": ("laptop", "microwave", "refrigerator"),
    "dining table": ("bed", "bench", "toilet"),
    "cup": ("vase", "bowl", "bottle"),
    "teddy bear": ("fire hydrant", "dog", "bear"),
    "sports ball": ("apple", "orange", "frisbee"),
    "bottle": ("vase", "cup", "fire hydrant"),
    "couch": ("bed", "chair", "bench"),
    "potted plant": ("broccoli", "vase", "umbrella"),
    "book": ("cell phone", "laptop", "remote"),
    "keyboard": ("laptop", "remote", "book"),
}


@dataclass(frozen=True)
class SimDetectorParams:
    min_pixels: int = 150
    miss_rate: float = 0.05
    close_range: float = 1.0
    close_confusion: float = 0.6
    far_range: float = 3.5
    far_confusion: float = 0.3
    mid_confusion: float = 0.03
    box_jitter: float = 0.03


def simulate_detections(
    seg: np.ndarray,
    depth: np.ndarray,
    objects: dict[int, str],
    params: SimDetectorParams,
    rng: np.random.Generator,
    names: list[str],
) -> list[tuple]:
    """(x1, y1, x2, y2, class name, score) per detected object, in object-id order."""
    h, w = seg.shape
    out = []
    for oid in sorted(objects):
        ys, xs = np.nonzero(seg == oid)
        u = rng.random(6)
        if len(xs) < params.min_pixels or u[0] < params.miss_rate:
            continue
        d = float(np.nanmedian(depth[ys, xs])) if np.isfinite(depth[ys, xs]).any() else 0.0
        x1, y1, x2, y2 = float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)
        truncated = x1 <= 0 or y1 <= 0 or x2 >= w or y2 >= h
        true = objects[oid]
        wrong = CONFUSIONS.get(true, ("person",))[int(u[1] * 3) % 3]
        if d < params.close_range or truncated:
            label, score = (
                (wrong, 0.8 + 0.18 * u[2])
                if u[3] < params.close_confusion
                else (true, 0.45 + 0.3 * u[2])
            )
        elif d > params.far_range:
            label, score = (
                (wrong, 0.3 + 0.25 * u[2])
                if u[3] < params.far_confusion
                else (true, 0.4 + 0.3 * u[2])
            )
        else:
            label, score = (
                (wrong, 0.3 + 0.2 * u[2])
                if u[3] < params.mid_confusion
                else (true, 0.7 + 0.25 * u[2])
            )
        jx, jy = params.box_jitter * (x2 - x1), params.box_jitter * (y2 - y1)
        j = rng.uniform(-1, 1, 4)
        box = (
            max(0.0, x1 + jx * j[0]),
            max(0.0, y1 + jy * j[1]),
            min(float(w), x2 + jx * j[2]),
            min(float(h), y2 + jy * j[3]),
        )
        out.append((*box, label, round(float(score), 4)))
    return out
