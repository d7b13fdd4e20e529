"""Depth registration: a depth camera's image re-projected into the colour camera.

A depth camera beside the colour camera (its own K, a few cm of extrinsic, as Kinect and
RealSense drivers publish by default) sees the scene from elsewhere: its image is re-projected
into the colour camera, nearest surface kept, before anything reads depth at colour pixels.
`register_depth` is the exact float64 method (the test oracle, and the simulator's);
`DepthRegistration` the fast one a run uses, in the read-ahead thread.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from objtrack_cli.core.geometry import NEAR_PLANE_M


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
SPLAT_FROM = 2.0  # magnification from which a depth point covers its footprint (k x k pixels)
HOLE_TOLERANCE = 0.05  # a 1-pixel hole is filled only when its two neighbours agree this well


class DepthRegistration:
    """`register_depth` for one fixed pair of cameras, fast: float32, the per-pixel terms
    precomputed, each pass one numpy call over the whole image.

    A depth pixel (u, v) at depth z lands in the colour camera at depth zc = rz (z + B) and at
    pixel U0 + Cu / (z + B), V0 + Cv / (z + B), with rz, B, U0, Cu, V0, Cv fixed per depth pixel
    (the extrinsic is fixed), so a frame costs an add, a multiply, two divide-adds, an integer
    conversion and a clip per coordinate, and one `np.minimum.at` into a z-buffer with a
    one-pixel border that catches whatever falls outside the image (a missing reading, NaN,
    goes there too: no pass of its own). `np.minimum.at` is the z-buffer: numpy >= 1.25 runs it
    without per-element Python overhead, faster than a fancy assignment followed by a check of
    the collisions, and exact where ordering the writes by the epipole would only be nearly so.
    The passes run over the whole image, not over cache-sized blocks: at 640x480 a numpy
    call's fixed cost (~3 us) outweighs what the cache saves (blocks of 64k pixels cost 40 %
    more, of 4k four times as much). It agrees with the float64 reference except where float32
    rounding moves a point across a pixel boundary.

    When the colour camera magnifies (larger focal length than the depth camera), depth
    pixels land further apart than one colour pixel and forward projection leaves 1-pixel
    holes; those are filled from their two neighbours (left/right, then up/down) where the
    two agree within HOLE_TOLERANCE. Larger holes (no reading, occlusion shadows) stay NaN.
    From SPLAT_FROM x (Kinect v2's depth into its HD colour is 2.9x, Azure Kinect's up to 3.6x:
    a lattice of points 2-3 pixels apart, 38 % of the pixels at 2.4x) each depth point also
    covers the k x k colour pixels around it, k = ceil(magnification) made odd (centred),
    nearest surface kept, as its footprint does; then the 1-pixel fill.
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
        if fill_holes is None:
            fill_holes = self.Kc[0, 0] > self.Kd[0, 0] or self.Kc[1, 1] > self.Kd[1, 1]
        self.fill_holes = bool(fill_holes)
        magnify = max(self.Kc[0, 0] / self.Kd[0, 0], self.Kc[1, 1] / self.Kd[1, 1])
        # odd: a footprint centred on the point (an even one shifts every surface by half a
        # pixel); below SPLAT_FROM the 1-pixel fill covers the lattice (99 % at 1.6x)
        self.splat = math.ceil(magnify) | 1 if magnify >= SPLAT_FROM else 1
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

        def flat(values) -> np.ndarray:
            return np.ascontiguousarray(values, dtype=np.float32).reshape(-1)

        # zc = rz z + tz = rz (z + B) with B = tz / rz, and u = (ax z + bx) / zc
        # = ax / rz + (bx - ax B) / (rz (z + B)) = U0 + Cu / (z + B); +1.5: rounding and the
        # one-pixel border. A ray that cannot reach the front has B NaN: its points land in the
        # border like a missing reading.
        self.B = flat(np.where(ahead, t[2] / safe, np.nan))
        self.rz = flat(np.where(ahead, rz, np.nan))
        self.U0 = flat(np.where(ahead, ax / safe + 1.5, 0.0))
        self.Cu = flat(np.where(ahead, (bx - ax * t[2] / safe) / safe, 0.0))
        self.V0 = flat(np.where(ahead, ay / safe + 1.5, 0.0))
        self.Cv = flat(np.where(ahead, (by - ay * t[2] / safe) / safe, 0.0))
        h, w = self.shape
        self._size = (h + 2) * (w + 2)  # the bordered (h + 2) x (w + 2) z-buffer
        self._scratch: tuple | None = None
        self._lock = threading.Lock()  # the scratch arrays serve one frame at a time

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        """`depth` (the depth camera's image, metres, NaN = no reading) in colour pixels:
        (h, w) float32 metres, NaN = no depth."""
        if depth.shape != self.depth_shape:
            raise ValueError(
                f"depth image is {depth.shape}, registration made for {self.depth_shape}"
            )
        with self._lock:
            return self._register(np.ascontiguousarray(depth, dtype=np.float32).reshape(-1))

    # ------------------------------------------------------------ the arithmetic
    def _register(self, depth: np.ndarray) -> np.ndarray:
        h, w = self.shape
        n = depth.size
        if self._scratch is None:  # reused: fresh arrays cost their page faults every frame
            self._scratch = (
                np.empty(n, np.float32),
                np.empty(n, np.float32),
                np.empty(n, np.float32),
                np.empty(n, np.int32),
                np.empty(n, np.int32),
                np.empty(self._size, bool),
                np.zeros(self._size, bool),  # its ends are never written: they stay False
            )
        zc, wz, t, idx, col, empty, cand = self._scratch
        # The z-buffer is the caller's: the image handed out is a view into it (no copy out
        # of the border, a pass over the image saved), and a fresh one per frame.
        buf = np.full(self._size, _INF, np.float32)
        with np.errstate(invalid="ignore"):  # NaN (no reading) in compares and conversions
            self._indices(depth, zc, wz, t, idx, col)
            np.minimum.at(buf, idx, zc)
            if self.splat > 1:
                self._splat(buf, idx, zc)
        grid = buf.reshape(h + 2, w + 2)
        if self.fill_holes:
            _fill_holes_bordered(grid, empty, cand)  # leaves `empty` on what stays empty
        else:
            np.isinf(buf, out=empty)
        np.copyto(buf, np.float32(np.nan), where=empty)  # no depth: inf -> NaN
        return grid[1 : h + 1, 1 : w + 1]

    def _splat(self, buf: np.ndarray, idx: np.ndarray, zc: np.ndarray) -> None:
        """Each point that landed in the image also into the k x k pixels around it (clipped
        to the image), nearest surface kept: the footprint of a depth pixel the colour camera
        magnifies k times. Points in the border (outside, no reading) are left out first: an
        offset would bring them in."""
        h, w = self.shape
        row, col = np.divmod(idx, w + 2)
        ok = (row >= 1) & (row <= h) & (col >= 1) & (col <= w) & np.isfinite(zc)
        row, col, z = row[ok], col[ok], zc[ok]
        k = self.splat
        for dy in range(-((k - 1) // 2), k // 2 + 1):
            rows = np.clip(row + dy, 1, h) * (w + 2)
            for dx in range(-((k - 1) // 2), k // 2 + 1):
                if dy or dx:
                    np.minimum.at(buf, rows + np.clip(col + dx, 1, w), z)

    def _indices(self, depth, zc, wz, t, idx, col) -> None:
        """Colour-frame depth `zc` and flat index `idx` into the bordered (h + 2) x (w + 2)
        buffer of every depth pixel, in place (`wz`, `t`, `col`: scratch).

        A coordinate is truncated to an integer and clipped into the border: truncation is
        floor for what is not clipped, and NaN (a missing reading, or a point dropped at the
        near plane) converts to an integer beyond the clip limits (x86: INT_MIN, ARM: 0), so it
        lands in the border with no pass of its own."""
        h, w = self.shape
        np.add(depth, self.B, out=wz)  # z + B
        np.multiply(wz, self.rz, out=zc)
        if np.fmin.reduce(zc) <= NEAR_PLANE_M:  # at or behind the colour camera: dropped
            near = zc <= NEAR_PLANE_M
            zc[near] = np.nan
            wz[near] = np.nan
        np.divide(self.Cv, wz, out=t)
        t += self.V0
        np.copyto(idx, t, casting="unsafe")
        np.clip(idx, 0, h + 1, out=idx)
        idx *= w + 2
        np.divide(self.Cu, wz, out=t)
        t += self.U0
        np.copyto(col, t, casting="unsafe")
        np.clip(col, 0, w + 1, out=col)
        idx += col


def _fill_holes_bordered(grid: np.ndarray, empty: np.ndarray, cand: np.ndarray) -> None:
    """`_fill_one_pixel_holes` in the bordered z-buffer `grid`, in place, leaving `empty` True
    where no depth is (`empty`, `cand`: flat boolean scratch of its size, `cand` False at its
    two ends). The border is emptied first (it holds what fell outside the image),
    so a pixel at the edge has no neighbour there.

    Only an empty pixel whose two neighbours both hold a reading can be filled, so those are
    found with boolean passes over the image and only they are listed (listing every empty
    pixel, no readings and shadows included, cost three times as much). The passes run on
    the flat buffer, where the pixels one apart are the left and right neighbours and those a
    row apart the upper and lower: a border pixel is empty and has an empty neighbour, so it
    is never listed, and no slicing of the image into rows is needed."""
    grid[0] = grid[-1] = grid[:, 0] = grid[:, -1] = _INF
    flat = grid.reshape(-1)
    np.isinf(flat, out=empty)
    for step in (1, grid.shape[1]):  # left and right, then up and down after the rows
        mid = cand[step:-step]
        np.logical_or(empty[: -2 * step], empty[2 * step :], out=mid)
        np.greater(empty[step:-step], mid, out=mid)  # empty, and neither neighbour is
        i = np.flatnonzero(cand)
        if not i.size:
            continue
        a, b = flat[i - step], flat[i + step]
        ok = np.abs(a - b) <= np.float32(HOLE_TOLERANCE) * np.minimum(a, b)
        i = i[ok]
        flat[i] = (a[ok] + b[ok]) * np.float32(0.5)
        empty[i] = False


def _fill_one_pixel_holes(img: np.ndarray, tol: float = HOLE_TOLERANCE) -> None:
    """In place: an empty (inf) pixel between two readings that agree within `tol` takes their
    mean, first along rows, then along columns (which also closes the corner where a missing
    row meets a missing column). The empty pixels are listed once; both passes work on that
    list, not on the whole image."""
    h, w = img.shape
    flat = img.reshape(-1)
    empty = np.flatnonzero(np.isinf(flat))
    col = empty % w
    for step, keep in ((1, (col != 0) & (col != w - 1)), (w, (empty >= w) & (empty < (h - 1) * w))):
        i = empty[keep & np.isinf(flat[empty])]
        if not i.size:
            continue
        a, b = flat[i - step], flat[i + step]
        with np.errstate(invalid="ignore"):
            ok = np.abs(a - b) <= np.float32(tol) * np.minimum(a, b)
        flat[i[ok]] = (a[ok] + b[ok]) * np.float32(0.5)
