"""The object's own surface inside a detection box: its depth pixels, world points and box.

A detection box holds more than its object: the wall or the room behind it, the table under
or in front of it, a neighbour's edge. Real sensors (Kinect, RealSense) add noise that grows
with d^2, miss depth on black or glossy surfaces, and, with unregistered depth, shift a few
pixels at every depth edge. What is kept as the object's surface:
1. the depth pixels of the box and of a ring around it (`ring` of the box size), sampled on a
   regular grid (a few hundred samples: a 640x480 frame with a handful of boxes costs well
   under a millisecond), inside the mask when the detector gives one;
2. the grid split into surfaces: neighbouring samples belong together unless their depths step
   by more than a smooth surface allows (`gap + gap_rel * z` per pixel of grid spacing);
3. the object is the surface that fills its box and stays in it: a detector's box bounds its
   object, while the wall behind, the floor, or the table in front of a chair tucked under it
   run on beyond the box. Each surface scores its samples inside the box times the square of
   the share of its samples that are inside (1 for a surface wholly in the box); the best
   scoring one is the object;
4. it is cut to the depth span the box's own size allows (an object is about as deep as it is
   wide: `depth_span` times its larger side, at least `min_span`), around its median depth;
5. when the up direction is known, a supporting surface is removed: if the lowest points are a
   flat horizontal layer (the table under a cup, the floor under a chair) with the object
   standing clearly above it, that layer goes;
6. the kept pixels are back-projected and moved into the world; the box is the `quantile` /
   1 - `quantile` range of the points per world axis, so a few stray pixels do not set it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SurfaceParams:
    max_samples: int = 400  # depth pixels read per box and ring (on a grid)
    ring: float = 0.15  # share of the box's width/height sampled around it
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

    @property
    def center(self) -> np.ndarray:
        return (self.lo + self.hi) / 2


def _regions(z: np.ndarray, valid: np.ndarray, step: float) -> tuple[np.ndarray, int]:
    """Connected regions of a depth grid (labels 1..n, 0 where there is no depth), and n:
    neighbours join when both have depth and differ by at most `step`.

    Labelled on a grid of twice the resolution, whose odd cells are the links between
    neighbours, with OpenCV's connectedComponents (4-connectivity): 8 us for 600 samples
    against 28 us for scipy.ndimage.label (and 180 us for scipy.sparse.csgraph), and importing
    scipy.ndimage cost `run` 0.3 s, importing cv2 0.03 s. Both number the regions in the order
    a row-by-row scan first meets them, so the labels are the same (checked on 20 000 random
    grids and every box of a rendered bag)."""
    rows, cols = z.shape
    big = np.zeros((2 * rows - 1, 2 * cols - 1), dtype=bool)
    big[::2, ::2] = valid
    with np.errstate(invalid="ignore"):
        big[::2, 1::2] = valid[:, :-1] & valid[:, 1:] & (np.abs(z[:, 1:] - z[:, :-1]) <= step)
        big[1::2, ::2] = valid[:-1, :] & valid[1:, :] & (np.abs(z[1:, :] - z[:-1, :]) <= step)
    n, labels = _cv2().connectedComponents(big.view(np.uint8), connectivity=4, ltype=_CV_32S)
    return labels[::2, ::2], int(n) - 1


_CV_32S = 4  # cv2.CV_32S: int32 labels


def _cv2():
    """cv2, imported on the first lift (not for `--help` or `info`)."""
    import cv2

    return cv2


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
    mx, my = int(params.ring * (x2 - x1)), int(params.ring * (y2 - y1))
    X1, Y1, X2, Y2 = max(x1 - mx, 0), max(y1 - my, 0), min(x2 + mx, w), min(y2 + my, h)
    s = max(1, int(np.ceil(np.sqrt((X2 - X1) * (Y2 - Y1) / params.max_samples))))
    # The first sample's pixel, the others `s` apart: the centre of each s x s cell rather
    # than its corner, so the grid is symmetric.
    u0, v0 = X1 + min(s // 2, X2 - X1 - 1), Y1 + min(s // 2, Y2 - Y1 - 1)
    z = np.asarray(depth[v0:Y2:s, u0:X2:s], dtype=np.float64)
    # The samples inside the box: a block of the grid, rows r0:r1 and columns c0:c1,
    # indexed as a block, not masked as a grid.
    rows, cols = z.shape
    r0, r1 = _first(v0, s, y1, rows), _first(v0, s, y2, rows)
    c0, c1 = _first(u0, s, x1, cols), _first(u0, s, x2, cols)
    with np.errstate(invalid="ignore"):
        valid = (z >= params.min_depth) & (z <= params.max_depth)  # NaN compares False
    if mask is not None:
        valid &= np.asarray(mask[v0:Y2:s, u0:X2:s], dtype=bool)
    in_box = np.zeros_like(valid)
    in_box[r0:r1, c0:c1] = valid[r0:r1, c0:c1]  # valid and in the box
    n_valid = int(np.count_nonzero(in_box))
    if n_valid < params.min_points:
        return "no valid depth in box"
    z_box = z[in_box]
    step = s * (params.gap + params.gap_rel * _median(z_box))
    labels, n_labels = _regions(z, valid, step)
    # Step 3: the surface that fills the box and stays in it. Every label 1..n has a valid
    # sample (label 0 has none), and one of them is in the box (n_valid > 0): the scores of
    # 1..n are all defined, and the best is among them.
    inside = np.bincount(labels[in_box], minlength=n_labels + 1).astype(np.float64)[1:]
    total = np.bincount(labels[valid], minlength=n_labels + 1).astype(np.float64)[1:]
    score = inside * (inside / total) ** 2
    best = int(np.argmax(score)) + 1
    vi, ui = np.nonzero(labels[r0:r1, c0:c1] == best)
    vi += r0
    ui += c0
    zs = z[vi, ui]
    # Step 4: cut to the depth span the box allows, around the region's own median.
    fx, fy = float(K[0, 0]), float(K[1, 1])
    z_mid = _median(zs)
    side = max((x2 - x1) / fx, (y2 - y1) / fy) * z_mid
    span = max(params.min_span, params.depth_span * side)
    keep = (zs >= z_mid - span / 2) & (zs <= z_mid + span / 2)
    if int(keep.sum()) < params.min_points:
        return "no valid depth in box"
    zk = zs[keep]
    u = (u0 + s * ui[keep]).astype(np.float64)
    v = (v0 + s * vi[keep]).astype(np.float64)
    # The middle of the box, where the object is: what the support test asks about.
    cx1, cx2 = x1 + 0.25 * (x2 - x1), x2 - 0.25 * (x2 - x1)
    cy1, cy2 = y1 + 0.25 * (y2 - y1), y2 - 0.25 * (y2 - y1)
    middle = (u >= cx1) & (u < cx2) & (v >= cy1) & (v < cy2)
    cam = np.empty((3, len(zk)))  # the camera-frame points, row by row (np.stack: 3x the cost)
    np.multiply(u - K[0, 2], zk, out=cam[0])
    cam[0] /= fx
    np.multiply(v - K[1, 2], zk, out=cam[1])
    cam[1] /= fy
    cam[2] = zk
    pts = (T_world_cam[:3, :3] @ cam).T + T_world_cam[:3, 3]
    if up is not None and params.support:
        pts = _without_support(pts, middle, np.asarray(up, dtype=np.float64), params)
        if len(pts) < params.min_points:
            return "no valid depth in box"
    q = params.quantile if len(pts) >= 20 else 0.0
    ordered = np.sort(pts, axis=0)
    n = len(pts) - 1
    lo, hi = ordered[int(q * n)], ordered[int(np.ceil((1.0 - q) * n))]
    return Surface(pts, lo, hi, z_mid, len(pts) / n_valid)


def _without_support(
    pts: np.ndarray, middle: np.ndarray, up: np.ndarray, params: SurfaceParams
) -> np.ndarray:
    """Drop a flat horizontal layer at the bottom of the points when the object stands on it.

    The table under a cup or a book fills the lower rows of the cup's box at the height of
    its base: a layer a couple of centimetres thick at the lowest height. It is a support only
    if it holds a fair share of the points (>= 15 %), at least a third of the points stand
    clearly above it, and the middle of the box (where the object is) stands above it too: a
    desk with monitors on it, whose box centre is desk, keeps its top.
    """
    height = pts @ up
    k = int(0.02 * (len(height) - 1))
    base = float(np.partition(height, k)[k])
    flat = height <= base + params.support_thickness
    above = base + 2 * params.support_thickness
    n = len(pts)
    if flat.sum() < 0.15 * n or (height > above).sum() < n / 3:
        return pts
    centre = height[middle] if middle.any() else height
    if _median(centre) <= above:
        return pts
    return pts[~flat]


def _first(start: int, step: int, bound: int, n: int) -> int:
    """Index of the first of the n samples start, start + step, ... at or above `bound` (n
    when none): integer arithmetic, a tenth of what np.searchsorted costs on so few."""
    return min(max(-((start - bound) // step), 0), n)


def _median(a: np.ndarray) -> float:
    """The upper median (np.median averages the two middle values; one partition is cheaper)."""
    k = len(a) // 2
    return float(np.partition(a, k)[k])
