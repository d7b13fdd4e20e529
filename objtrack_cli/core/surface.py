"""The object's own surface inside a detection box: its depth pixels, world points and box.

A detection box holds more than its object: the wall or the room behind it, the table under
it, a neighbour's edge. Real sensors (Kinect, RealSense) add noise that grows with d^2,
missing depth on black or glossy surfaces, and, with unregistered depth, a few pixels of
offset at every depth edge. What is kept as the object's surface:
1. the box's depth pixels, sampled on a regular grid (a few hundred, so a 640x480 frame with a
   handful of boxes costs well under a millisecond), inside the mask when the detector gives one;
2. the reference depth: the median of the inner part of the box (the object sits in the
   middle of its box), the whole box when the inner part has no depth (screens, glass);
3. the connected surface holding the reference: neighbouring samples belong together unless
   their depths step by more than a smooth surface allows (`gap + gap_rel * z` per pixel of
   grid spacing); the region holding most of the box's inner samples is the object, which
   drops the background behind it, a neighbour in front, and a second object behind it
   that the same depths elsewhere in the box would not separate;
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
from scipy import ndimage


@dataclass(frozen=True)
class SurfaceParams:
    max_samples: int = 400  # depth pixels read per box (on a grid)
    inner_fraction: float = 0.5  # central part of the box that gives the reference depth
    min_depth: float = 0.1
    max_depth: float = 10.0
    gap: float = 0.02  # metres of depth step between grid neighbours that ends a surface ...
    gap_rel: float = 0.01  # ... plus this share of the depth, per pixel of grid spacing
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
    z_ref: float  # the surface's median depth along the optical axis, metres
    coverage: float  # share of the box's valid depth samples kept as the object
    method: str  # which reference was used: median-inner or median-box

    @property
    def center(self) -> np.ndarray:
        return (self.lo + self.hi) / 2


def _regions(z: np.ndarray, valid: np.ndarray, step: float) -> np.ndarray:
    """Connected regions of a depth grid (labels 1..n, 0 where there is no depth): neighbours
    join when both have depth and differ by at most `step`.

    Labelled with scipy.ndimage on a grid of twice the resolution, whose odd cells are the
    links between neighbours: measured 70 us for 600 samples, against 180 us for
    scipy.sparse.csgraph on the same graph."""
    rows, cols = z.shape
    big = np.zeros((2 * rows - 1, 2 * cols - 1), dtype=bool)
    big[::2, ::2] = valid
    with np.errstate(invalid="ignore"):
        big[::2, 1::2] = valid[:, :-1] & valid[:, 1:] & (np.abs(np.diff(z, axis=1)) <= step)
        big[1::2, ::2] = valid[:-1, :] & valid[1:, :] & (np.abs(np.diff(z, axis=0)) <= step)
    labels, _ = ndimage.label(big)
    return labels[::2, ::2]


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
        z_ref, method = _median(inner), "median-inner"
    else:
        z_ref, method = _median(z[valid]), "median-box"
    # The surface around the reference (step 3): the connected region of the grid, split at
    # depth steps a smooth surface cannot make, holding most of the inner samples.
    step = s * (params.gap + params.gap_rel * z_ref)
    labels = _regions(z, valid, step)
    inner_labels = labels[r0:r1, c0:c1][valid[r0:r1, c0:c1]]
    pool = inner_labels if inner_labels.size else labels[valid]
    counts = np.bincount(pool)
    counts[0] = 0  # label 0: no depth
    region = labels == int(np.argmax(counts))
    vi, ui = np.nonzero(region)
    zs = z[vi, ui]
    # Cut to the depth span the box allows (step 4), around the region's own median.
    fx, fy = float(K[0, 0]), float(K[1, 1])
    z_mid = _median(zs)
    side = max((x2 - x1) / fx, (y2 - y1) / fy) * z_mid
    span = max(params.min_span, params.depth_span * side)
    keep = (zs >= z_mid - span / 2) & (zs <= z_mid + span / 2)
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
    ordered = np.sort(pts, axis=0)
    n = len(pts) - 1
    lo, hi = ordered[int(q * n)], ordered[int(np.ceil((1.0 - q) * n))]
    return Surface(pts, lo, hi, z_mid, len(pts) / n_valid, method)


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
    base = float(np.partition(height, int(0.02 * (len(height) - 1)))[int(0.02 * (len(height) - 1))])
    top = base + params.support_thickness
    flat = height <= top
    n = len(pts)
    if flat.sum() < 0.15 * n or (height > base + 2 * params.support_thickness).sum() < n / 3:
        return pts
    centre = height[inner] if inner.any() else height
    if _median(centre) <= base + 2 * params.support_thickness:
        return pts
    return pts[~flat]


def _median(a: np.ndarray) -> float:
    """The upper median (np.median averages the two middle values; one partition is cheaper)."""
    k = len(a) // 2
    return float(np.partition(a, k)[k])
