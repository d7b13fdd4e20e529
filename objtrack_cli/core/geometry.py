"""Camera geometry: lifting a 2D box to a world point, projecting it back, 2D and 3D IoU.

Conventions: OpenCV optical frame (x right, y down, z forward), 4x4 world-from-camera
poses, boxes as (x1, y1, x2, y2) in pixels with x2/y2 exclusive edges.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from objtrack_cli.core.types import Camera, Detection

NEAR_PLANE_M = 0.05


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
    valid = np.isfinite(region) & (region >= min_depth) & (region <= max_depth)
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


def to_camera(p_world: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    R = T_world_cam[:3, :3]
    return R.T @ (np.asarray(p_world, dtype=float) - T_world_cam[:3, 3])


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


def iou_2d_many(boxes: np.ndarray, box) -> np.ndarray:
    """IoU of each row of an (N, 4) array with one box (used by NMS and the map)."""
    ix = np.clip(np.minimum(boxes[:, 2], box[2]) - np.maximum(boxes[:, 0], box[0]), 0, None)
    iy = np.clip(np.minimum(boxes[:, 3], box[3]) - np.maximum(boxes[:, 1], box[1]), 0, None)
    inter = ix * iy
    area = np.clip(boxes[:, 2] - boxes[:, 0], 0, None) * np.clip(boxes[:, 3] - boxes[:, 1], 0, None)
    union = area + max(box[2] - box[0], 0) * max(box[3] - box[1], 0) - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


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


# ---------------------------------------------------------------- depth registration
# A depth camera beside the colour camera (its own K, a few cm of extrinsic, as Kinect and
# RealSense drivers publish by default) sees the scene from elsewhere: its image is re-projected
# into the colour camera before anything reads depth at colour pixels.


def register_depth(
    depth: np.ndarray, Kd: np.ndarray, Kc: np.ndarray, T_c_d: np.ndarray, shape
) -> np.ndarray:
    """Re-project a depth image into the colour camera, nearest surface wins (exact, slow).

    The reference `DepthRegistration` is tested against: every valid depth pixel in float64,
    rounded to the nearest colour pixel, collisions resolved with `np.minimum.at`."""
    h, w = shape
    v, u = np.nonzero(np.isfinite(depth))
    z = depth[v, u].astype(np.float64)
    pts = np.stack([(u - Kd[0, 2]) * z / Kd[0, 0], (v - Kd[1, 2]) * z / Kd[1, 1], z])
    pc = T_c_d[:3, :3] @ pts + T_c_d[:3, 3:4]
    ok = pc[2] > NEAR_PLANE_M
    pc = pc[:, ok]
    uc = np.round(Kc[0, 0] * pc[0] / pc[2] + Kc[0, 2]).astype(np.int64)
    vc = np.round(Kc[1, 1] * pc[1] / pc[2] + Kc[1, 2]).astype(np.int64)
    inside = (uc >= 0) & (uc < w) & (vc >= 0) & (vc < h)
    uc, vc, zc = uc[inside], vc[inside], pc[2, inside]
    out = np.full(h * w, np.inf, dtype=np.float64)
    np.minimum.at(out, vc * w + uc, zc)
    out[~np.isfinite(out)] = np.nan
    return out.reshape(h, w).astype(np.float32)


_INF = np.float32(np.inf)
_BLOCK = 65536  # depth pixels per block of in-place passes
HOLE_TOLERANCE = 0.05  # a 1-pixel hole is filled only when its two neighbours agree this well


class DepthRegistration:
    """`register_depth` for one fixed pair of cameras, fast: float32, the per-pixel rays
    precomputed, every pass in place.

    A depth pixel (u, v) at depth z lands at colour pixel U0 + Cx s, V0 + Cy s, with
    s = 1 / (rz z + tz) the inverse colour-frame depth and U0, Cx, V0, Cy, rz fixed per depth
    pixel, so a frame costs a dozen array passes and one `np.minimum.at` (numpy >= 1.25 runs
    it without the per-element Python overhead of older versions). It agrees with the
    float64 reference except where float32 rounding moves a point across a pixel boundary.

    `region()` registers only a colour rectangle, from the block of depth pixels that can
    land in it (the rectangle's corners taken back into the depth image at the frame's
    nearest and farthest depth): the lift reads depth only inside the detection boxes, and
    this makes a frame's registration cost follow their area. Its pixels are bit-identical to
    the same pixels of `full()`.

    When the colour camera magnifies (larger focal length than the depth camera), depth
    pixels land further apart than one colour pixel and forward projection leaves 1-pixel
    holes; those are filled from their two neighbours (left/right, then up/down) where the
    two agree within HOLE_TOLERANCE. Larger holes (no reading, occlusion shadows) stay NaN.
    """

    def __init__(
        self,
        Kd: np.ndarray,
        Kc: np.ndarray,
        T_c_d: np.ndarray,
        depth_shape: tuple[int, int],
        shape: tuple[int, int],
        fill_holes: bool | None = None,
    ) -> None:
        hd, wd = depth_shape
        self.depth_shape = (int(hd), int(wd))
        self.shape = (int(shape[0]), int(shape[1]))
        self.Kd, self.Kc = np.asarray(Kd, float), np.asarray(Kc, float)
        self.T_c_d = np.asarray(T_c_d, float)
        self.T_d_c = np.linalg.inv(self.T_c_d)
        if fill_holes is None:
            fill_holes = self.Kc[0, 0] > self.Kd[0, 0] or self.Kc[1, 1] > self.Kd[1, 1]
        self.fill_holes = bool(fill_holes)
        v, u = np.mgrid[0:hd, 0:wd].astype(np.float64)
        a = (u - self.Kd[0, 2]) / self.Kd[0, 0]
        b = (v - self.Kd[1, 2]) / self.Kd[1, 1]
        R, t = self.T_c_d[:3, :3], self.T_c_d[:3, 3]
        rx = R[0, 0] * a + R[0, 1] * b + R[0, 2]
        ry = R[1, 0] * a + R[1, 1] * b + R[1, 2]
        rz = R[2, 0] * a + R[2, 1] * b + R[2, 2]
        fx, fy, cx, cy = self.Kc[0, 0], self.Kc[1, 1], self.Kc[0, 2], self.Kc[1, 2]
        ax, bx = fx * rx + cx * rz, fx * t[0] + cx * t[2]
        ay, by = fy * ry + cy * rz, fy * t[1] + cy * t[2]
        ahead = rz > 1e-6  # rays that can reach the colour camera's front
        safe = np.where(ahead, rz, 1.0)
        # u = (ax z + bx) / (rz z + tz) = ax / rz + (bx - ax tz / rz) s; +1.5: rounding and
        # the one-pixel border that catches points outside the image.
        self.U0 = np.where(ahead, ax / safe + 1.5, -1.0).astype(np.float32)
        self.Cx = np.where(ahead, bx - ax * t[2] / safe, 0.0).astype(np.float32)
        self.V0 = np.where(ahead, ay / safe + 1.5, -1.0).astype(np.float32)
        self.Cy = np.where(ahead, by - ay * t[2] / safe, 0.0).astype(np.float32)
        self.rz = np.where(ahead, rz, -1.0).astype(np.float32)
        self.tz = np.float32(t[2])
        self.rz_range = (float(rz[ahead].min()), float(rz[ahead].max())) if ahead.any() else None

    # ------------------------------------------------------------ whole image
    def full(self, depth: np.ndarray) -> np.ndarray:
        """The whole depth image in colour pixels: (h, w) float32 metres, NaN = no depth."""
        h, w = self.shape
        return self._register(depth, 0, self.depth_shape[0], 0, self.depth_shape[1], 0, h, 0, w)

    # ------------------------------------------------------------ one rectangle
    def depth_range(self, depth: np.ndarray) -> tuple[float, float] | None:
        """Nearest and farthest colour-frame depth any pixel of `depth` can have (None: none)."""
        d = depth.reshape(-1)
        zmin, zmax = float(np.fmin.reduce(d)), float(np.fmax.reduce(d))
        if not (np.isfinite(zmin) and np.isfinite(zmax)) or self.rz_range is None:
            return None
        lo, hi = self.rz_range
        zc = sorted((lo * zmin, lo * zmax, hi * zmin, hi * zmax))
        tz = float(self.tz)
        return max(zc[0] + tz, NEAR_PLANE_M), zc[-1] + tz

    def region(
        self,
        depth: np.ndarray,
        y1: int,
        y2: int,
        x1: int,
        x2: int,
        zrange: tuple[float, float] | None = None,
    ) -> np.ndarray:
        """`full(depth)[y1:y2, x1:x2]`, computed from the depth pixels that can land there."""
        h, w = self.shape
        y1, y2, x1, x2 = max(y1, 0), min(y2, h), max(x1, 0), min(x2, w)
        if y2 <= y1 or x2 <= x1:
            return np.full((max(y2 - y1, 0), max(x2 - x1, 0)), np.nan, np.float32)
        if zrange is None:
            zrange = self.depth_range(depth)
        if zrange is None or zrange[1] <= NEAR_PLANE_M:
            return np.full((y2 - y1, x2 - x1), np.nan, np.float32)
        block = self._source_block(y1, y2, x1, x2, zrange)
        if block is None:
            return np.full((y2 - y1, x2 - x1), np.nan, np.float32)
        return self._register(depth, *block, y1, y2, x1, x2)

    def _source_block(self, y1, y2, x1, x2, zrange) -> tuple[int, int, int, int] | None:
        """Depth pixels whose projection can fall in colour rows y1:y2, columns x1:x2.

        For a fixed colour-frame depth the rectangle maps into the depth image as a
        quadrilateral (a plane-induced homography), and as the depth varies each of its
        points moves along a straight epipolar segment: the bounding box of its corners at
        the nearest and farthest depth holds every candidate. One pixel of margin for the
        rounding, plus one for the hole filling's neighbours."""
        pad = 1 if self.fill_holes else 0
        xs = np.array([x1 - pad - 0.5, x2 + pad - 0.5])
        ys = np.array([y1 - pad - 0.5, y2 + pad - 0.5])
        Kc, Kd, T = self.Kc, self.Kd, self.T_d_c
        px, py = np.meshgrid(xs, ys)
        rays = np.stack(
            [(px.ravel() - Kc[0, 2]) / Kc[0, 0], (py.ravel() - Kc[1, 2]) / Kc[1, 1], np.ones(4)]
        )
        pts = np.concatenate([rays * zrange[0], rays * zrange[1]], axis=1)
        pd = T[:3, :3] @ pts + T[:3, 3:4]
        if (pd[2] <= 1e-6).any():  # the rectangle reaches behind the depth camera: all of it
            return 0, self.depth_shape[0], 0, self.depth_shape[1]
        qu = Kd[0, 0] * pd[0] / pd[2] + Kd[0, 2]
        qv = Kd[1, 1] * pd[1] / pd[2] + Kd[1, 2]
        hd, wd = self.depth_shape
        u1, u2 = max(int(np.floor(qu.min())) - 1, 0), min(int(np.ceil(qu.max())) + 2, wd)
        v1, v2 = max(int(np.floor(qv.min())) - 1, 0), min(int(np.ceil(qv.max())) + 2, hd)
        if u2 <= u1 or v2 <= v1:
            return None
        return v1, v2, u1, u2

    # ------------------------------------------------------------ the arithmetic
    def _register(self, depth, dv1, dv2, du1, du2, y1, y2, x1, x2) -> np.ndarray:
        """Depth pixels [dv1:dv2, du1:du2] forward-projected into colour rows y1:y2 and
        columns x1:x2 (grown by one pixel on each side when holes are filled)."""
        h, w = self.shape
        pad = 1 if self.fill_holes else 0
        gy1, gy2, gx1, gx2 = max(y1 - pad, 0), min(y2 + pad, h), max(x1 - pad, 0), min(x2 + pad, w)
        oh, ow = gy2 - gy1, gx2 - gx1
        W = ow + 2  # a one-pixel border on each side catches the points that fall outside
        nr, nc = dv2 - dv1, du2 - du1
        zc = np.empty((nr, nc), np.float32)
        idx = np.empty((nr, nc), np.intp)
        step = max(1, _BLOCK // max(nc, 1))  # rows per block: the passes stay in cache
        for r1 in range(0, nr, step):
            r2 = min(r1 + step, nr)
            rows, cols = slice(dv1 + r1, dv1 + r2), slice(du1, du2)
            self._indices(depth[rows, cols], rows, cols, zc[r1:r2], idx[r1:r2], gx1, gy1, ow, oh)
        buf = np.full((oh + 2) * W, _INF, np.float32)
        np.minimum.at(buf, idx.reshape(-1), zc.reshape(-1))
        out = buf.reshape(oh + 2, W)[1 : oh + 1, 1 : ow + 1].copy()
        if self.fill_holes:
            _fill_one_pixel_holes(out)
            if (gy1, gy2, gx1, gx2) != (y1, y2, x1, x2):
                out = out[y1 - gy1 : y2 - gy1, x1 - gx1 : x2 - gx1].copy()
        out[np.isinf(out)] = np.nan
        return out

    def _indices(self, depth, rows, cols, zc, idx, x0: int, y0: int, ow: int, oh: int) -> None:
        """Colour-frame depth `zc` and flat index `idx` into the bordered (oh + 2) x (ow + 2)
        buffer of one block of depth pixels, every pass in place."""
        np.fmin(depth, _INF, out=zc)  # NaN (no reading) -> inf, which is never the nearest
        zc *= self.rz[rows, cols]
        zc += self.tz
        if zc.min() <= NEAR_PLANE_M:  # at or behind the colour camera: dropped
            zc[zc <= NEAR_PLANE_M] = _INF
        s = np.empty(zc.shape, np.float32)
        np.divide(np.float32(1.0), zc, out=s)
        v = np.empty(zc.shape, np.float32)
        np.multiply(s, self.Cy[rows, cols], out=v)
        v += self.V0[rows, cols]
        if y0:
            v -= np.float32(y0)
        np.clip(v, np.float32(0), np.float32(oh + 1), out=v)
        np.floor(v, out=v)
        v *= np.float32(ow + 2)
        s *= self.Cx[rows, cols]
        s += self.U0[rows, cols]
        if x0:
            s -= np.float32(x0)
        np.clip(s, np.float32(0), np.float32(ow + 1), out=s)
        np.floor(s, out=s)
        v += s
        np.copyto(idx, v, casting="unsafe")


def _fill_one_pixel_holes(img: np.ndarray, tol: float = HOLE_TOLERANCE) -> None:
    """In place: an empty (inf) pixel between two readings that agree within `tol` takes their
    mean, first along rows, then along columns (which also closes the corner where a missing
    row meets a missing column)."""
    w = img.shape[1]
    flat = img.reshape(-1)
    for step, edge in ((1, "cols"), (w, "rows")):
        empty = np.isinf(img)
        if edge == "cols":
            empty[:, 0] = empty[:, -1] = False
        else:
            empty[0, :] = empty[-1, :] = False
        i = np.flatnonzero(empty)
        if not i.size:
            continue
        a, b = flat[i - step], flat[i + step]
        with np.errstate(invalid="ignore"):
            ok = np.abs(a - b) <= np.float32(tol) * np.minimum(a, b)
        flat[i[ok]] = (a[ok] + b[ok]) * np.float32(0.5)


class RegisteredDepth:
    """A depth image in colour pixels, registered lazily where it is read.

    Supports exactly what the lift uses: `.shape`, `.dtype`, and 2D slicing
    `d[y1:y2, x1:x2]` (step 1), which returns float32 metres (NaN = no depth) registered for
    that rectangle only. Anything else (`np.asarray(d)`, other indexing) registers the whole
    image once and answers from it; so does slicing once the rectangles asked for add up to
    half the image, where the whole image is cheaper than more rectangles."""

    dtype = np.dtype(np.float32)

    def __init__(self, depth: np.ndarray, registration: DepthRegistration) -> None:
        self.raw = depth
        self.registration = registration
        self.shape = registration.shape
        self.ndim = 2
        self._full: np.ndarray | None = None
        self._zrange: tuple[float, float] | bool | None = False
        self._area = 0
        self._cache: dict[tuple[int, int, int, int], np.ndarray] = {}

    def full(self) -> np.ndarray:
        if self._full is None:
            self._full = self.registration.full(self.raw)
            self._cache.clear()
        return self._full

    def __array__(self, dtype=None, copy=None):
        arr = self.full()
        return arr if dtype is None else arr.astype(dtype, copy=False)

    def __getitem__(self, key):
        if self._full is not None:
            return self._full[key]
        rect = _rectangle(key, self.shape)
        if rect is None:
            return self.full()[key]
        got = self._cache.get(rect)
        if got is not None:
            return got.copy()
        y1, y2, x1, x2 = rect
        self._area += (y2 - y1) * (x2 - x1)
        if 2 * self._area >= self.shape[0] * self.shape[1]:
            return self.full()[key]
        if self._zrange is False:
            self._zrange = self.registration.depth_range(self.raw)
        got = self.registration.region(self.raw, y1, y2, x1, x2, self._zrange or None)
        self._cache[rect] = got
        return got.copy()


def _rectangle(key, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """(y1, y2, x1, x2) of a `[y1:y2, x1:x2]` key with step 1, or None for any other key."""
    if not (isinstance(key, tuple) and len(key) == 2):
        return None
    out = []
    for k, n in zip(key, shape, strict=True):
        if not isinstance(k, slice):
            return None
        a, b, step = k.indices(n)
        if step != 1:
            return None
        out += [a, max(a, b)]
    return out[0], out[1], out[2], out[3]
