"""Detections -> observations: each box lifted into the world with the frame's depth.

With the `points` extent (the robust preset) an observation is the object's own depth surface
in its box (core/surface.py): a world box, and its centre as the position; with the `size`
extent (the paper) one point at the box centre from the configured depth estimate
(core/geometry.py `lift`). The map (core/objmap.py) then decides what each observation is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from objtrack_cli.core import geometry as geo
from objtrack_cli.core.params import MapParams
from objtrack_cli.core.surface import SurfaceParams, surface
from objtrack_cli.core.types import Camera, Detection, Observation


def lift_key(params: MapParams) -> tuple:
    """The parameters an observation depends on: settings with the same key share their lifts
    (what `objtrack compare` computes once per bag). The world's up is not among them: a bag
    has one, and compare lifts every setting with it."""
    return (
        params.extent,
        params.lift,
        params.inner_fraction,
        params.min_depth,
        params.max_depth,
        params.min_score,
        params.support and params.extent == "points",
    )


def surface_params(params: MapParams) -> SurfaceParams:
    return SurfaceParams(
        min_depth=params.min_depth,
        max_depth=params.max_depth,
        support=params.support,
    )


def reject_reason(det: Detection, camera: Camera, min_score: float) -> str | None:
    """Why a detection cannot be used at all (bad numbers, empty or off-image box), or None."""
    x1, y1, x2, y2 = det.box
    if not all(map(math.isfinite, det.box)) or not math.isfinite(det.score):
        return "non-finite box or score"
    if x2 <= x1 or y2 <= y1:
        return "empty box"
    cx1, cy1, cx2, cy2 = geo.clip_box(det.box, camera.width, camera.height)
    if cx2 <= cx1 or cy2 <= cy1:
        return "box outside the image"
    if det.score < min_score:
        return f"score below min_score {min_score}"
    return None


def lift_detections(
    detections: Sequence[Detection],
    depth: np.ndarray,
    camera: Camera,
    params: MapParams,
    frame_index: int = 0,
    stamp_ns: int = 0,
    up: Sequence[float] | None = None,
) -> tuple[list[Observation | None], dict[int, str]]:
    """Observations (None where a detection cannot be lifted) and the reason for each None.

    With the `points` extent each observation is the object's own depth surface in its box
    (core/surface.py): a world box, and its centre as the position; otherwise (the paper) one
    point at the box centre and the configured depth estimate."""
    if params.extent == "points":
        sp = surface_params(params)
        up_v = None if up is None else np.asarray(up, dtype=float)

        def lift_one(det: Detection, box) -> Observation | str:
            got = surface(depth, box, camera.K, camera.T_world_cam, sp, det.mask, up_v)
            if isinstance(got, str):
                return got
            z = got.z_ref
            size = ((box[2] - box[0]) * z / camera.fx, (box[3] - box[1]) * z / camera.fy)
            return Observation(
                det,
                got.center,
                z,
                size,
                stamp_ns,
                frame_index,
                box,
                points=got.points,
                lo=got.lo,
                hi=got.hi,
                coverage=got.coverage,
                n_points=len(got.points),
            )

    else:

        def lift_one(det: Detection, box) -> Observation | str:
            got = geo.lift(
                det,
                depth,
                camera,
                params.lift,
                inner_fraction=params.inner_fraction,
                min_depth=params.min_depth,
                max_depth=params.max_depth,
            )
            if isinstance(got, str):
                return got
            return Observation(
                det, got.position, got.distance, got.size, stamp_ns, frame_index, box
            )

    observations: list[Observation | None] = []
    reasons: dict[int, str] = {}
    for i, det in enumerate(detections):
        why = reject_reason(det, camera, params.min_score)
        got = (
            why
            if why is not None
            else lift_one(det, geo.clip_box(det.box, camera.width, camera.height))
        )
        if isinstance(got, str):
            reasons[i] = got
            observations.append(None)
        else:
            observations.append(got)
    return observations, reasons
