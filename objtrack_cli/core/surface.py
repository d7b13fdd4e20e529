"""The object's own surface inside a detection box: its depth pixels, world points and box.

A detection box holds more than its object: the wall or the room behind it, the table under
it, a neighbour's edge. Real sensors (Kinect, RealSense) add noise that grows with d^2,
missing depth on black or glossy surfaces, and, with unregistered depth, a few pixels of
offset at every depth edge. What is kept as the object's surface:
1. the box's depth pixels, sampled on a regular grid (a few hundred, so a 640x480 frame with a
   handful of boxes costs well under a millisecond), inside the mask when the detector gives one;
2. the reference depth: the median of the inner part of the box (the object sits in the
   middle of its box), the whole box when the inner part has no depth (screens, glass);
3. the depth layer holding that reference: the sorted depths are cut wherever two consecutive
   values are further apart than the sensor could smear one surface (`gap + gap_rel * z`);
   only the layer around the reference stays, which drops the background behind the object
   and anything in front of it at a depth discontinuity;
4. the layer is cut to a depth span the box's own size allows (an object is about as deep as
   it is wide, `depth_span` times its larger side, at least `min_span`): a floor or table
   top running continuously away from the camera does not stretch the object along the ray;
5. when the up direction is known, a supporting surface is removed: if the lowest points are
   a flat horizontal layer (the table under a cup, the floor under a chair) with points above
   it, that layer goes;
6. the kept pixels are back-projected and moved into the world; the box is the `quantile` /
   1 - `quantile` range of the points per world axis, so a few stray pixels do not set it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SurfaceParams:
    max_samples: int = 600  # depth pixels read per box (on a grid)
    inner_fraction: float = 0.5  # central part of the box that gives the reference depth
    min_depth: float = 0.1
    max_depth: float = 10.0
    gap: float = 0.04  # metres between consecutive sorted depths that end a layer ...
    gap_rel: float = 0.02  # ... plus this share of the depth
    depth_span: float = 1.0  # the kept layer is at most this many times the box's larger side deep
    min_span: float = 0.15  # metres, at least
    quantile: float = 0.05  # box = [q, 1 - q] quantiles of the points per axis
    min_points: int = 8
    support: bool = True  # remove a supporting horizontal layer (needs `up`)
    support_thickness: float = 0.025  # metres: how flat a supporting layer is


@dataclass(frozen=True)
class Surface:
    points: np.ndarray  # (n, 3) float64 world points of the object's surface
    lo: np.ndarray  # (3,) world box, min corner
    hi: np.ndarray  # (3,) max corner
    z_ref: float  # reference depth along the optical axis, metres
    coverage: float  # share of the box's valid depth samples kept as the object
    method: str  # which reference was used: median-inner or median-box

    @property
    def center(self) -> np.ndarray:
        return (self.lo + self.hi) / 2


def _grid(x1: int, y1: int, x2: int, y2: int, max_samples: int) -> int:
    area = max((x2 - x1) * (y2 - y1), 1)
    return max(1, int(np.ceil(np.sqrt(area / max_samples))))


def surface(
    depth: np.ndarray,
    box: tuple[float, float, float, float],
    K: np.ndarray,
    T_world_cam: np.ndarray,
    params: SurfaceParams = SurfaceParams(),
    mask: np.ndarray | None = None,
    up: np.ndarray | None = None,
) -> Surface | str:
    """The object's surface in `box` (clipped xyxy pixels), or why there is none."""
    h, w = depth.shape[:2]
    x1, y1 = max(int(np.floor(box[0])), 0), max(int(np.floor(box[1])), 0)
    x2, y2 = min(int(np.ceil(box[2])), w), min(int(np.ceil(box[3])), h)
    if x2 <= x1 or y2 <= y1:
        return "box outside the image"
    s = _grid(x1, y1, x2, y2, params.max_samples)
    # Sample the centre of each s x s cell rather than its corner, so the grid is symmetric.
    ox, oy = min(s // 2, x2 - x1 - 1), min(s // 2, y2 - y1 - 1)
    z = np.asarray(depth[y1 + oy : y2 : s, x1 + ox : x2 : s], dtype=np.float64)
    rows, cols = z.shape
    with np.errstate(invalid="ignore"):
        valid = (z >= params.min_depth) & (z <= params.max_depth)  # NaN compares False
    if mask is not None:
        valid &= np.asarray(mask[y1 + oy : y2 : s, x1 + ox : x2 : s], dtype=bool)
    n_valid = int(valid.sum())
    if n_valid < params.min_points:
        return "no valid depth in box"
    # Reference depth: the median of the inner part, else of the whole box.
    f = (1.0 - params.inner_fraction) / 2
    r0, r1 = int(rows * f), max(int(np.ceil(rows * (1 - f))), int(rows * f) + 1)
    c0, c1 = int(cols * f), max(int(np.ceil(cols * (1 - f))), int(cols * f) + 1)
    inner = z[r0:r1, c0:c1][valid[r0:r1, c0:c1]]
    if inner.size >= params.min_points or inner.size * 4 >= n_valid:
        z_ref, method = float(np.median(inner)), "median-inner"
    else:
        z_ref, method = float(np.median(z[valid])), "median-box"
    vi, ui = np.nonzero(valid)
    zs = z[vi, ui]
    # The depth layer around the reference (step 3), cut to the span the box allows (step 4).
    order = np.argsort(zs, kind="stable")
    sorted_z = zs[order]
    cut = np.diff(sorted_z) > params.gap + params.gap_rel * sorted_z[:-1]
    layer = np.concatenate(([0], np.cumsum(cut)))
    at = min(int(np.searchsorted(sorted_z, z_ref)), len(sorted_z) - 1)
    keep_sorted = layer == layer[at]
    lo_z, hi_z = sorted_z[keep_sorted][[0, -1]]
    fx, fy = float(K[0, 0]), float(K[1, 1])
    side = max((x2 - x1) / fx, (y2 - y1) / fy) * z_ref
    span = max(params.min_span, params.depth_span * side)
    lo_z = max(lo_z, z_ref - span / 2)
    hi_z = min(hi_z, lo_z + span)
    keep = (zs >= lo_z) & (zs <= hi_z)
    inner_kept = ((vi >= r0) & (vi < r1) & (ui >= c0) & (ui < c1))[keep]
    if int(keep.sum()) < params.min_points:
        return "no valid depth in box"
    zk = zs[keep]
    u = (x1 + ox + s * ui[keep]).astype(np.float64)
    v = (y1 + oy + s * vi[keep]).astype(np.float64)
    cam = np.stack(((u - K[0, 2]) * zk / fx, (v - K[1, 2]) * zk / fy, zk))
    pts = (T_world_cam[:3, :3] @ cam).T + T_world_cam[:3, 3]
    if up is not None and params.support:
        pts = _without_support(pts, inner_kept, np.asarray(up, dtype=np.float64), params)
        if len(pts) < params.min_points:
            return "no valid depth in box"
    q = params.quantile if len(pts) >= 20 else 0.0
    lo, hi = np.quantile(pts, [q, 1.0 - q], axis=0)
    return Surface(pts, lo, hi, z_ref, len(pts) / n_valid, method)


def _without_support(
    pts: np.ndarray, inner: np.ndarray, up: np.ndarray, params: SurfaceParams
) -> np.ndarray:
    """Drop a flat horizontal layer at the bottom of the points when the object stands on it.

    The table under a cup or a book fills the lower rows of the cup's box at the height of
    its base: a layer a couple of centimetres thick at the lowest height. It is a support only
    if it holds a fair share of the points (>= 15 %), at least a third of the points stand
    clearly above it, and the middle of the box (where the object is) stands above it too: a
    desk with monitors on it, whose box centre is desk, keeps its top.
    """
    height = pts @ up
    base = float(np.quantile(height, 0.02))
    top = base + params.support_thickness
    flat = height <= top
    n = len(pts)
    if flat.sum() < 0.15 * n or (height > base + 2 * params.support_thickness).sum() < n / 3:
        return pts
    centre = height[inner] if inner.any() else height
    if float(np.median(centre)) <= base + 2 * params.support_thickness:
        return pts
    return pts[~flat]


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The 8 corners of an axis-aligned box, (8, 3)."""
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])],
        dtype=np.float64,
    )
