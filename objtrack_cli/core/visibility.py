"""How often each stored object was in view: the denominator of its detection rate.

A real object in view is detected again and again; a detector's mistake on a poster, a lamp or
the floor under a desk comes back now and then. The share of the frames in which an object was
in view, unoccluded and large enough to detect, that also brought a detection of it separates
the two far better than a count of detections alone (a real object seen in 300 frames and
detected in 100 is as sure as one seen in 10 and detected in 5; a thing seen in 300 and
detected in 8 is not).

One frame's check is vectorised over all objects (their centres and sizes are kept in arrays
by slot), so it costs a few numpy operations per frame whatever the map's size.
"""

from __future__ import annotations

import numpy as np

from objtrack_cli.core.types import Camera

MIN_PIXELS = 12.0  # an object smaller than this in the image is not expected to be detected


class ViewCounter:
    """Centres and sizes of the stored objects by slot; which of them a camera sees."""

    def __init__(self, capacity: int = 256) -> None:
        self._xyz = np.zeros((capacity, 3))
        self._size = np.zeros(capacity)
        self._oid = np.full(capacity, -1, dtype=np.int64)
        self._slot: dict[int, int] = {}
        self._free: list[int] = []
        self._top = 0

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

    def remove(self, oid: int) -> None:
        slot = self._slot.pop(oid, None)
        if slot is not None:
            self._oid[slot] = -1
            self._free.append(slot)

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
        d = self._xyz[:n] - T[:3, 3]
        # Depth first, over all objects; the projection only for those in range (in a large
        # map a few percent: 10k objects, 164 -> 50 us a frame).
        z_all = d @ T[:3, 2]
        idx = np.nonzero((self._oid[:n] >= 0) & (z_all > 0.1) & (z_all <= max_depth))[0]
        z = z_all[idx]
        pc = d[idx] @ T[:3, :2]
        u = camera.K[0, 0] * pc[:, 0] / z + camera.K[0, 2]
        v = camera.K[1, 1] * pc[:, 1] / z + camera.K[1, 2]
        ok = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
        ok &= self._size[idx] * camera.K[0, 0] / z >= MIN_PIXELS
        idx, z, u, v = idx[ok], z[ok], u[ok], v[ok]
        if depth is not None and len(idx):
            dh, dw = depth.shape[:2]
            ui = np.minimum((u * dw / camera.width).astype(np.int64), dw - 1)
            vi = np.minimum((v * dh / camera.height).astype(np.int64), dh - 1)
            seen = np.asarray(depth[vi, ui], dtype=np.float64)
            margin = np.maximum(0.15, 0.5 * self._size[idx])
            with np.errstate(invalid="ignore"):
                hidden = np.isfinite(seen) & (seen > 0) & (seen < z - margin)
            idx = idx[~hidden]
        return self._oid[idx]
