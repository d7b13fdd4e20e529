"""How often each stored object was in view: the denominator of its detection rate.

A real object in view is detected again and again; a detector's mistake on a poster, a lamp or
the floor under a desk comes back now and then. The share of the frames in which an object was
in view, unoccluded and large enough to detect, that also brought a detection of it separates
the two far better than a count of detections alone (a real object seen in 300 frames and
detected in 100 is as sure as one seen in 10 and detected in 5; a thing seen in 300 and
detected in 8 is not).

One frame's check is vectorised (centres and sizes are kept in arrays by slot). In a large map
only the objects filed in the cubes of side BLOCK that the camera can see into are checked: a
building of 100k objects costs what a room does instead of 1.5 ms a frame. Both paths apply the
same per-object arithmetic, so they give the same answer.
"""

from __future__ import annotations

import math

import numpy as np

from objtrack_cli.core.types import Camera

MIN_PIXELS = 12.0  # an object smaller than this in the image is not expected to be detected
BLOCK = 4.0  # metres: the cubes a large map files its objects under
ALL_UP_TO = 4096  # objects: up to this many, every object is checked (cheaper than the cubes)
_SPAN = 1 << 21  # a packed cube key: (i * _SPAN + j) * _SPAN + m, within int64 ...
_LIMIT = (1 << 20) - 1  # ... for cube indices clipped to +-_LIMIT (4,000 km: nothing is lost)


class ViewCounter:
    """Centres and sizes of the stored objects by slot; which of them a camera sees."""

    def __init__(self, capacity: int = 256) -> None:
        self._xyz = np.zeros((capacity, 3))
        self._size = np.zeros(capacity)
        self._oid = np.full(capacity, -1, dtype=np.int64)
        self._slot: dict[int, int] = {}
        self._free: list[int] = []
        self._top = 0
        # The cubes, filed from the first frame the map is large (a room's map never is)
        self._filed = False
        self._block_of: dict[int, int] = {}  # slot -> cube key
        self._blocks: dict[int, set[int]] = {}  # cube key -> slots
        # cube key -> its slots as an array, for one concatenate per frame instead of a Python
        # pass over every slot; the cubes whose slots changed are rebuilt at the next query
        self._arrays: dict[int, np.ndarray] = {}
        self._stale: set[int] = set()
        self._offsets: dict[int, tuple] = {}  # see _ball
        self._planes: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}  # see _frustum

    def set(self, oid: int, xyz, size: float) -> None:
        slot = self._slot.get(oid)
        if slot is None:
            if self._free:
                slot = self._free.pop()
            else:
                if self._top == len(self._oid):
                    self._grow()
                slot, self._top = self._top, self._top + 1
            self._slot[oid] = slot
            self._oid[slot] = oid
        self._xyz[slot] = xyz
        self._size[slot] = size
        if self._filed:
            self._file(slot, xyz)

    def _file(self, slot: int, xyz) -> None:
        """File a slot under the cube its centre `xyz` (as stored in `_xyz`) lies in."""
        x, y, z = xyz
        key = _key(
            math.floor(float(x) / BLOCK), math.floor(float(y) / BLOCK), math.floor(float(z) / BLOCK)
        )
        old = self._block_of.get(slot)
        if old != key:
            if old is not None:
                self._unfile(old, slot)
            self._block_of[slot] = key
            self._blocks.setdefault(key, set()).add(slot)
            self._stale.add(key)

    def remove(self, oid: int) -> None:
        slot = self._slot.pop(oid, None)
        if slot is not None:
            self._oid[slot] = -1
            self._free.append(slot)
            if self._filed:
                self._unfile(self._block_of.pop(slot), slot)

    def _unfile(self, key: int, slot: int) -> None:
        block = self._blocks[key]
        block.discard(slot)
        if not block:
            del self._blocks[key]
        self._stale.add(key)

    def _refresh(self) -> None:
        """Rebuild the slot arrays of the cubes that changed since the last query (a frame
        moves a few objects, so this is a few small arrays, not the whole map)."""
        blocks, arrays = self._blocks, self._arrays
        for key in self._stale:
            block = blocks.get(key)
            if block:
                arrays[key] = np.fromiter(block, dtype=np.int64, count=len(block))
            else:
                arrays.pop(key, None)
        self._stale.clear()

    def _grow(self) -> None:
        n = len(self._oid) * 2
        self._xyz = np.resize(self._xyz, (n, 3))
        self._size = np.resize(self._size, n)
        oid = np.full(n, -1, dtype=np.int64)
        oid[: len(self._oid)] = self._oid
        self._oid = oid

    def in_view(
        self, camera: Camera, depth: np.ndarray | None, max_depth: float = 10.0
    ) -> np.ndarray:
        """Ids of the objects whose centre this camera sees: in front, inside the image, at
        least MIN_PIXELS large, within `max_depth`, and not hidden behind a nearer surface
        (the depth at the projected centre, scaled to the depth image's own size)."""
        n = self._top
        if not n:
            return np.zeros(0, dtype=np.int64)
        T = camera.T_world_cam
        if len(self._slot) <= ALL_UP_TO:
            idx = np.nonzero(self._oid[:n] >= 0)[0]
        else:
            if not self._filed:
                self._filed = True
                for slot in self._slot.values():
                    self._file(slot, self._xyz[slot])
            idx = self._near(camera, max_depth)
        # Depth first; the projection only for those in range. Written per column (not a
        # matrix product) so that an object's figures do not depend on which others are
        # checked. Rows are gathered with `take` (several times cheaper than fancy indexing
        # for ~1000 rows), and the camera's figures are plain floats.
        (r00, r01, r02, tx), (r10, r11, r12, ty), (r20, r21, r22, tz) = T[:3].tolist()
        fx, fy, cx, cy = camera.fx, camera.fy, float(camera.K[0, 2]), float(camera.K[1, 2])
        xyz = self._xyz.take(idx, axis=0)
        dx, dy, dz = xyz[:, 0] - tx, xyz[:, 1] - ty, xyz[:, 2] - tz
        z = dx * r02 + dy * r12 + dz * r22
        near = np.flatnonzero((z > 0.1) & (z <= max_depth))
        idx, z = idx.take(near), z.take(near)
        dx, dy, dz = dx.take(near), dy.take(near), dz.take(near)
        x = dx * r00 + dy * r10 + dz * r20
        y = dx * r01 + dy * r11 + dz * r21
        u = fx * x / z + cx
        v = fy * y / z + cy
        ok = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
        ok &= self._size.take(idx) * fx / z >= MIN_PIXELS
        ok = np.flatnonzero(ok)
        idx = idx.take(ok)
        if depth is not None and len(idx):
            z, u, v = z.take(ok), u.take(ok), v.take(ok)
            dh, dw = depth.shape[:2]
            ui = np.minimum((u * dw / camera.width).astype(np.int64), dw - 1)
            vi = np.minimum((v * dh / camera.height).astype(np.int64), dh - 1)
            seen = np.asarray(depth[vi, ui], dtype=np.float64)
            margin = np.maximum(0.15, 0.5 * self._size[idx])
            with np.errstate(invalid="ignore"):
                hidden = np.isfinite(seen) & (seen > 0) & (seen < z - margin)
            idx = idx[~hidden]
        return self._oid[idx]

    def _near(self, camera: Camera, max_depth: float) -> np.ndarray:
        """Slots (ascending) of the objects filed in cubes the camera can see into: cubes whose
        centre lies within half a cube diagonal of the view frustum (in front, within
        `max_depth`, inside the four planes through the image's edges). Every point of a cube
        lies that close to its centre, so no cube holding an object `in_view` passes is left
        out; the frustum passes half the objects a sphere around the camera did (bench_map's
        building at 10k objects: 326 slots a frame instead of 713)."""
        K, T = camera.K, camera.T_world_cam
        tx = max(K[0, 2], camera.width - K[0, 2]) / K[0, 0]
        ty = max(K[1, 2], camera.height - K[1, 2]) / K[1, 1]
        half = BLOCK * math.sqrt(3) / 2  # a cube's centre to its corners
        limit = max_depth * math.sqrt(1 + tx * tx + ty * ty) + half
        offsets, centres, steps, span = self._ball(limit / BLOCK)
        eye = T[:3, 3].tolist()
        home = np.floor(T[:3, 3] / BLOCK).astype(np.int64).tolist()  # as numpy casts odd poses
        rel = centres + np.array([[i * BLOCK - e] for i, e in zip(home, eye, strict=True)])
        normals, bounds = self._frustum(camera, max_depth, half)
        # plane by plane on rows of ~500 (numpy is several times slower along short rows)
        keep = np.flatnonzero((normals @ T[:3, :3].T @ rel >= bounds).all(axis=0))
        if max(map(abs, home)) + span > _LIMIT:  # cube indices to clip (np.clip costs ~8 us)
            c = np.clip(np.array(home) + offsets.take(keep, axis=0), -_LIMIT, _LIMIT)
            keys = ((c[:, 0] * _SPAN + c[:, 1]) * _SPAN + c[:, 2]).tolist()
        else:  # the packed key is linear in the cube indices
            keys = (steps.take(keep) + _key(*home)).tolist()
        if self._stale:
            self._refresh()
        parts = [a for a in map(self._arrays.get, keys) if a is not None]
        if not parts:
            return np.zeros(0, dtype=np.int64)
        slots = np.concatenate(parts)
        slots.sort()
        return slots

    def _ball(self, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """The cube offsets whose cube centre can lie within `radius` cubes of a camera anywhere
        in the home cube (at most half a diagonal off the home centre): the per-frame test then
        runs on these ~500 rows, not on a whole block of (2 reach + 1)^3 offsets. Kept by radius
        in quarter cubes, and widened by a margin, so that it never drops a cube the frustum
        keeps. With them: their centres' offsets in metres from the home cube's low corner
        (3 x n), their packed keys, and the largest offset along an axis."""
        quarters = math.ceil(radius * 4)
        got = self._offsets.get(quarters)
        if got is None:
            bound = quarters / 4 + math.sqrt(3) / 2 + 1e-6
            span = math.ceil(bound)
            r = np.arange(-span, span + 1)
            every = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
            offsets = every[np.einsum("ij,ij->i", every, every) <= bound * bound]
            steps = (offsets[:, 0] * _SPAN + offsets[:, 1]) * _SPAN + offsets[:, 2]
            got = offsets, np.ascontiguousarray(((offsets + 0.5) * BLOCK).T), steps, span
            self._offsets[quarters] = got
        return got

    def _frustum(
        self, camera: Camera, max_depth: float, margin: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame normals (6 x 3, one plane a row) and bounds (6 x 1) of the view
        frustum's planes, each moved out by `margin` metres (and a micrometre for rounding): a
        point p (camera frame) lies within `margin` of the frustum only if normals @ p >= bounds.
        The planes are z >= 0, z <= max_depth and the image's edges: u >= 0 is
        x + cx / fx * z >= 0, u <= width is (width - cx) / fx * z - x >= 0, v likewise. Kept
        per intrinsics (a run has one camera)."""
        key = (*camera.K.ravel().tolist(), camera.width, camera.height, max_depth, margin)
        got = self._planes.get(key)
        if got is None:
            fx, fy = camera.fx, camera.fy
            cx, cy = float(camera.K[0, 2]), float(camera.K[1, 2])
            a, b = cx / fx, (camera.width - cx) / fx
            c, d = cy / fy, (camera.height - cy) / fy
            rows = [(0, 0, 1), (0, 0, -1), (1, 0, a), (-1, 0, b), (0, 1, c), (0, -1, d)]
            beyond = [0.0, max_depth, 0.0, 0.0, 0.0, 0.0]
            bounds = [
                -o - math.hypot(*r) * margin - 1e-6 for o, r in zip(beyond, rows, strict=True)
            ]
            got = np.array(rows, dtype=float), np.array(bounds)[:, None]
            self._planes[key] = got
        return got


def _key(i: int, j: int, m: int) -> int:
    """One int per cube, as `_near` computes them in int64 (cubes beyond _LIMIT share a key)."""
    lim = _LIMIT  # written out: this runs at every move of an object in a large map
    i = -lim if i < -lim else (lim if i > lim else i)
    j = -lim if j < -lim else (lim if j > lim else j)
    m = -lim if m < -lim else (lim if m > lim else m)
    return (i * _SPAN + j) * _SPAN + m
