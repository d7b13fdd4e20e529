"""Camera geometry: lifting a 2D box to a world point, projecting it back, 2D and 3D IoU,
the thickened 3D overlaps the association ranks by (`slab`), upright boxes with a yaw.
Depth registration is core/registration.py.

Conventions: OpenCV optical frame (x right, y down, z forward), 4x4 world-from-camera
poses, boxes as (x1, y1, x2, y2) in pixels with x2/y2 exclusive edges.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from objtrack_cli.core.types import Camera, Detection

NEAR_PLANE_M = 0.05
MIN_SIDE = 0.03  # metres: the thickness a flat face counts with in 3D overlaps


@dataclass(frozen=True)
class Lift:
    position: np.ndarray  # world, (3,)
    distance: float  # optical-axis depth used, metres
    size: tuple[float, float]  # metric width, height
    method: str  # which estimate produced it (mean, median-inner, median-box)


def clip_box(box, width: int, height: int) -> tuple[float, float, float, float]:
    x1, y1, x2, y2 = box
    return (
        min(max(float(x1), 0.0), float(width)),
        min(max(float(y1), 0.0), float(height)),
        min(max(float(x2), 0.0), float(width)),
        min(max(float(y2), 0.0), float(height)),
    )


def _pixel_bounds(box, width: int, height: int) -> tuple[int, int, int, int]:
    x1, y1, x2, y2 = clip_box(box, width, height)
    return int(np.floor(x1)), int(np.floor(y1)), int(np.ceil(x2)), int(np.ceil(y2))


def _valid_depths(
    depth: np.ndarray,
    box,
    mask: np.ndarray | None,
    min_depth: float,
    max_depth: float,
) -> np.ndarray:
    h, w = depth.shape
    x1, y1, x2, y2 = _pixel_bounds(box, w, h)
    if x2 <= x1 or y2 <= y1:
        return np.empty(0, dtype=np.float32)
    region = depth[y1:y2, x1:x2]
    valid = (region >= min_depth) & (region <= max_depth)  # NaN compares False
    if not (np.isfinite(min_depth) and np.isfinite(max_depth)):  # else no inf gets through
        valid &= np.isfinite(region)
    if mask is not None:
        valid &= mask[y1:y2, x1:x2]
    return region[valid]


def box_depth(
    depth: np.ndarray,
    det: Detection,
    method: str,
    *,
    inner_fraction: float = 0.5,
    min_depth: float = 0.1,
    max_depth: float = 10.0,
    min_valid: int = 8,
) -> tuple[float, str] | str:
    """Depth that stands for the object, or the reason there is none.

    `mean` is the paper: the mean of all valid pixels of the box (or of the mask when the
    detector gives one). On real sensors that mean mixes the object with the wall behind
    it, which moves the point behind the object's front and makes the re-projected box
    slide with parallax. `median-inner` takes the median of the central part of the box,
    and falls back to the median of the whole box when the centre has no depth (TV screens,
    glass, black plastic return none on Kinect/RealSense).
    """
    if method == "mean":
        values = _valid_depths(depth, det.box, det.mask, min_depth, max_depth)
        if values.size == 0:
            return "no valid depth in box"
        return float(values.mean(dtype=np.float64)), "mean"
    if method != "median-inner":
        raise ValueError(f"unknown lift method {method!r}")
    x1, y1, x2, y2 = det.box
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    hw, hh = (x2 - x1) * inner_fraction / 2, (y2 - y1) * inner_fraction / 2
    inner = _valid_depths(
        depth, (cx - hw, cy - hh, cx + hw, cy + hh), det.mask, min_depth, max_depth
    )
    if inner.size >= min_valid:
        return float(np.median(inner)), "median-inner"
    whole = _valid_depths(depth, det.box, det.mask, min_depth, max_depth)
    if whole.size >= min_valid:
        return float(np.median(whole)), "median-box"
    return "no valid depth in box"


def backproject(u: float, v: float, z: float, K: np.ndarray) -> np.ndarray:
    """Pixel (u, v) at optical depth z to a camera-frame point."""
    return np.array([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])


def to_world(p_cam: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    return T_world_cam[:3, :3] @ p_cam + T_world_cam[:3, 3]


def project_point(p_world, camera: Camera) -> tuple[float, float, float] | None:
    """p = K [R|t] P, with [R|t] the camera-from-world transform. None behind the camera."""
    return _project(camera.projector, float(p_world[0]), float(p_world[1]), float(p_world[2]))


def _project(proj: tuple[float, ...], px: float, py: float, pz: float):
    """(u, v, depth) of a world point through `Camera.projector`, or None behind the camera."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22, tx, ty, tz, fx, fy, cx, cy = proj
    dx, dy, dz = px - tx, py - ty, pz - tz
    z = r20 * dx + r21 * dy + r22 * dz
    if z <= NEAR_PLANE_M:
        return None
    x = r00 * dx + r01 * dy + r02 * dz
    y = r10 * dx + r11 * dy + r12 * dz
    return (fx * x / z + cx, fy * y / z + cy, z)


def lift(
    det: Detection,
    depth: np.ndarray,
    camera: Camera,
    method: str = "mean",
    *,
    inner_fraction: float = 0.5,
    min_depth: float = 0.1,
    max_depth: float = 10.0,
) -> Lift | str:
    """Lift a detection to a world point: its depth back-projected at the box centre.

    Also stores the object's metric extent from the box and that depth
    (w_m = w_px * d / fx, h_m = h_px * d / fy): the paper re-projects a stored object
    into later images, and this extent is what turns the projected centre into a box.
    """
    got = box_depth(
        depth, det, method, inner_fraction=inner_fraction, min_depth=min_depth, max_depth=max_depth
    )
    if isinstance(got, str):
        return got
    z, used = got
    x1, y1, x2, y2 = det.box
    p_cam = backproject((x1 + x2) / 2, (y1 + y2) / 2, z, camera.K)
    size = ((x2 - x1) * z / camera.fx, (y2 - y1) * z / camera.fy)
    return Lift(to_world(p_cam, camera.T_world_cam), z, size, used)


def project_box(
    position, size: tuple[float, float], camera: Camera
) -> tuple[float, float, float, float] | None:
    """Rebuild a stored object's 2D box in `camera`: its metric extent drawn at its projected centre.

    The paper says only that the stored 3D location is projected with K[R|t]; it does not
    say how the box is rebuilt. We keep the object's metric width/height and draw them,
    fronto-parallel, at the projected centre, then clip to the image. Objects behind the
    camera, or whose box lies wholly outside the image, get None (they are not in view).
    """
    xyz = (float(position[0]), float(position[1]), float(position[2]))
    return project_boxes([xyz], [(float(size[0]), float(size[1]))], camera)[0]


def project_boxes(
    positions: Sequence, sizes: Sequence[tuple[float, float]], camera: Camera
) -> list[tuple[float, float, float, float] | None]:
    """`project_box` for several objects (the k candidates of a detection) in one call.

    Positions and sizes must be plain float tuples, not numpy: this runs for the candidates
    of every detection, where numpy's per-call overhead on 3-vectors would dominate.
    """
    proj = camera.projector
    fx, fy = proj[12], proj[13]
    w, h = float(camera.width), float(camera.height)
    out: list[tuple[float, float, float, float] | None] = []
    for (px, py, pz), (sw, sh) in zip(positions, sizes, strict=True):
        got = _project(proj, px, py, pz)
        if got is None:
            out.append(None)
            continue
        u, v, z = got
        hw, hh = sw * fx / (2 * z), sh * fy / (2 * z)
        x1, y1, x2, y2 = _clip(u - hw, w), _clip(v - hh, h), _clip(u + hw, w), _clip(v + hh, h)
        out.append((x1, y1, x2, y2) if x2 > x1 and y2 > y1 else None)
    return out


def _clip(x: float, hi: float) -> float:
    return 0.0 if x < 0.0 else (hi if x > hi else x)


def iou_2d(a, b) -> float:
    """Intersection over union of two xyxy boxes; 0 for empty or degenerate boxes."""
    ax1, ay1, ax2, ay2 = a
    bx1, by1, bx2, by2 = b
    ix = (ax2 if ax2 < bx2 else bx2) - (ax1 if ax1 > bx1 else bx1)
    iy = (ay2 if ay2 < by2 else by2) - (ay1 if ay1 > by1 else by1)
    if ix <= 0 or iy <= 0:
        return 0.0
    inter = ix * iy
    union = (ax2 - ax1) * (ay2 - ay1) + (bx2 - bx1) * (by2 - by1) - inter
    return float(inter / union) if union > 0 else 0.0


def world_aabb(position, size: tuple[float, float], T_world_cam: np.ndarray) -> tuple:
    """Axis-aligned world box of an observation as (min xyz, max xyz): its camera-frame extent
    (w, h, and min(w, h) for the unseen depth) rotated into the world."""
    w, h = size
    half = (w / 2, h / 2, min(w, h) / 2)
    R = T_world_cam[:3, :3].tolist()
    lo, hi = [], []
    for axis in range(3):
        r = R[axis]
        e = abs(r[0]) * half[0] + abs(r[1]) * half[1] + abs(r[2]) * half[2]
        c = float(position[axis])
        lo.append(c - e)
        hi.append(c + e)
    return tuple(lo), tuple(hi)


def iou_3d(a, b) -> float:
    """IoU of two axis-aligned boxes given as ((min x, y, z), (max x, y, z))."""
    (alo, ahi), (blo, bhi) = a, b
    vi = va = vb = 1.0
    for i in range(3):
        e = min(ahi[i], bhi[i]) - max(alo[i], blo[i])
        if e <= 0:
            return 0.0
        vi *= e
        va *= ahi[i] - alo[i]
        vb *= bhi[i] - blo[i]
    return vi / (va + vb - vi)


# A box as the 3D overlaps count it: min x, y, z, max x, y, z (sides thinner than MIN_SIDE
# widened to it about their middle), then its volume.
Slab = tuple[float, float, float, float, float, float, float]


def project_aabbs(boxes: Sequence[tuple], camera: Camera) -> list:
    """The image boxes that world axis-aligned boxes (lo, hi corners) cover: their 8 corners
    projected, clipped.

    Corners behind the camera are dropped (the box is then cut by the near plane, which only
    makes it smaller); None where no corner is in front or the box lies outside the image.
    It runs for the few candidates of every detection: the rotation of all corners is one
    numpy product (the map's figures depend on its BLAS rounding, fused multiply-adds), the
    rest plain float arithmetic, several times cheaper than numpy's per-call cost on 8
    corners a box."""
    if not boxes:
        return []
    proj = camera.projector
    tx, ty, tz, fx, fy, cx, cy = proj[9:16]
    rows = [
        (x - tx, y - ty, z - tz)
        for lo, hi in boxes
        for x in (lo[0], hi[0])
        for y in (lo[1], hi[1])
        for z in (lo[2], hi[2])
    ]
    pc = (np.array(rows, dtype=np.float64) @ camera.T_world_cam[:3, :3]).tolist()
    w, h = float(camera.width), float(camera.height)
    out = []
    for i in range(0, len(pc), 8):
        us, vs = [], []
        for px, py, pz in pc[i : i + 8]:
            if pz > NEAR_PLANE_M:  # corners behind the camera are dropped
                us.append(fx * px / pz + cx)
                vs.append(fy * py / pz + cy)
        if not us:
            out.append(None)
            continue
        a, b = _clip(min(us), w), _clip(min(vs), h)
        c, d = _clip(max(us), w), _clip(max(vs), h)
        out.append((a, b, c, d) if c > a and d > b else None)
    return out


def box_overlap(alo, ahi, blo, bhi) -> tuple[float, float, float]:
    """(3D IoU, intersection over the smaller volume, gap) of two axis-aligned boxes; the gap
    is the distance between them (0 where they touch or overlap). A box of zero thickness
    along an axis counts as MIN_SIDE thick there, so that a flat face still overlaps."""
    return slab_overlap(slab(alo, ahi), slab(blo, bhi))


def slab(lo, hi) -> Slab:
    """The half of `box_overlap` that depends on one box only (thin sides widened, the
    volume): the map keeps it per stored box, instead of redoing it per candidate pair."""
    out: list[float] = [0.0] * 7
    vol = 1.0
    for i in range(3):
        a0, a1 = float(lo[i]), float(hi[i])
        if a1 - a0 < MIN_SIDE:
            m = (a0 + a1) / 2
            a0, a1 = m - MIN_SIDE / 2, m + MIN_SIDE / 2
        out[i], out[i + 3] = a0, a1
        vol *= a1 - a0
    out[6] = vol
    return tuple(out)


def slab_overlap(a: Slab, b: Slab) -> tuple[float, float, float]:
    """`box_overlap` of two boxes from their slabs, unrolled: it runs for every candidate of
    every detection (the figures are reported and thresholded, so the arithmetic and its
    order are fixed; tests/test_core.py checks them against a plain loop)."""
    inter, gap2 = 1.0, 0.0
    e = (a[3] if a[3] <= b[3] else b[3]) - (b[0] if b[0] > a[0] else a[0])
    if e <= 0:
        gap2 += e * e
        inter = 0.0
    else:
        inter *= e
    e = (a[4] if a[4] <= b[4] else b[4]) - (b[1] if b[1] > a[1] else a[1])
    if e <= 0:
        gap2 += e * e
        inter = 0.0
    else:
        inter *= e
    e = (a[5] if a[5] <= b[5] else b[5]) - (b[2] if b[2] > a[2] else a[2])
    if e <= 0:
        gap2 += e * e
        inter = 0.0
    else:
        inter *= e
    if inter == 0.0:
        return 0.0, 0.0, gap2**0.5
    va, vb = a[6], b[6]
    return inter / (va + vb - inter), inter / (vb if vb < va else va), 0.0


@dataclass(frozen=True)
class UprightBox:
    """A box standing on the floor: `size` along (its yaw axis, across it, up), turned by `yaw`
    (radians) about the world's up from the horizontal axis `axis0`."""

    center: np.ndarray
    size: np.ndarray
    yaw: float
    up: np.ndarray
    axis0: np.ndarray

    def axes(self) -> np.ndarray:
        """Columns: the box's own axes in the world (length, width, up)."""
        e2 = cross3(self.up, self.axis0)
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        a = c * self.axis0 + s * e2
        return np.stack((a, cross3(self.up, a), self.up), axis=1)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross of two 3-vectors, the same arithmetic bit for bit, on floats: np.cross costs
    ~24 us a call (its broadcasting set-up), this ~1 us, and the MCAP writer asks for two per
    upright box it writes."""
    a0, a1, a2 = np.asarray(a, dtype=float).tolist()
    b0, b1, b2 = np.asarray(b, dtype=float).tolist()
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def horizontal_axes(up) -> tuple[np.ndarray, np.ndarray]:
    """Two horizontal unit axes (e1, e2) with e1 x e2 = up: e1 is the world axis most
    perpendicular to up, made horizontal (x for a z-up world, so yaw is the usual one)."""
    e1, e2 = _horizontal_axes(tuple(float(v) for v in np.asarray(up, dtype=float).reshape(3)))
    return e1.copy(), e2.copy()


@lru_cache(maxsize=16)
def _horizontal_axes(up: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """`horizontal_axes`, kept per up vector (a bag has one; read for every upright box)."""
    u = np.asarray(up, dtype=float)
    u = u / np.linalg.norm(u)
    axis = np.eye(3)[int(np.argmin(np.abs(u)))]
    e1 = axis - (axis @ u) * u
    e1 /= np.linalg.norm(e1)
    return e1, cross3(u, e1)


def upright_box(points: np.ndarray, up, quantile: float = 0.02) -> UprightBox | None:
    """The upright box of surface points: its yaw from the principal axis of their footprint
    (a 2D PCA across up), its extent from the [q, 1 - q] quantiles along its own axes.

    The arithmetic is np.cov's and np.quantile's (linear), step for step, so the numbers are
    theirs bit for bit (tests/test_geometry3d.py checks it); done here because the two calls'
    own set-up was two thirds of the time, and the MCAP writer asks for an object's upright
    box each time a view is fused into it."""
    pts = np.asarray(points, dtype=float)
    if len(pts) < 3:
        return None
    u = np.asarray(up, dtype=float)
    u = u / np.linalg.norm(u)
    e1, e2 = _horizontal_axes(tuple(u.tolist()))
    a, b, hgt = pts @ e1, pts @ e2, pts @ u
    n = len(pts)
    foot = np.stack((a - a.mean(), b - b.mean()))  # np.cov of these: centred once more, / n-1
    foot -= foot.mean(axis=1)[:, None]
    cov = np.dot(foot, foot.T)
    cov *= np.true_divide(1, n - 1)
    vals, vecs = np.linalg.eigh(cov)
    major = vecs[:, int(np.argmax(vals))]
    yaw = float(np.arctan2(major[1], major[0]))
    yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2  # a box's axis has no direction: (-90, 90]
    c, s = np.cos(yaw), np.sin(yaw)
    ordered = np.stack((c * a + s * b, -s * a + c * b, hgt))
    ordered.sort(axis=1)
    lo, hi = _quantile(ordered, quantile), _quantile(ordered, 1.0 - quantile)
    mid = (lo + hi) / 2
    a0, b0 = c * mid[0] - s * mid[1], s * mid[0] + c * mid[1]
    center = a0 * e1 + b0 * e2 + mid[2] * u
    return UprightBox(center, hi - lo, yaw, u, e1)


def _quantile(ordered: np.ndarray, q: float) -> np.ndarray:
    """np.quantile(rows, q, axis=1) (method linear) of rows already sorted, NaN-free."""
    n = ordered.shape[1]
    virtual = (n - 1) * q  # numpy's virtual index for linear, the same operation
    if virtual >= n - 1:
        return ordered[:, -1].copy()
    if virtual < 0:
        return ordered[:, 0].copy()
    below = int(np.floor(virtual))
    gamma = virtual - below
    a, b = ordered[:, below], ordered[:, below + 1]
    diff = b - a
    return b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma


def box_size(lo, hi) -> float:
    """A box's size as the geometric mean of its two largest sides (a face seen edge-on, the
    thin side of a single view's front surface, does not count): what class checks compare."""
    a, b, _ = sorted(
        (max(float(b) - float(a), MIN_SIDE) for a, b in zip(lo, hi, strict=True)), reverse=True
    )
    return (a * b) ** 0.5
