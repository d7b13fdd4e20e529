"""An object's 3D box fused over its observations, and a bounded sample of its surface.

Each observation brings the world box of the object's depth points as seen from one view.
Views differ: a close-up sees one end of a table, a far view all of it, a view from the side
another face. So the fused box is a union of the views' boxes, made robust by order
statistics: each face of the box is the k-th most extreme of that face over the observations,
with k = 1 + n // share (n observations, at most `KEEP`; share 4 by default, see params).
- A partial view never shrinks a well-seen object: it only adds values on the inner side of
  each face, and the face is set by the most extreme ones.
- One bad lift (the wall behind, a neighbour) cannot blow it up once the object has `share`
  observations: its values are the most extreme and are skipped; a side has to be seen in
  one observation in `share` to count.
Only the KEEP most extreme values per face are kept, so the cost per object is bounded; past
share * KEEP observations a side then needs KEEP of them, not one in `share`. Measured with
the bound raised to 256 (the exact quantile for these bags): share 4 gave mean 0.526 against
0.534 and share 3 0.539, better on every TUM desk case (OMQ 0.39 -> 0.43 with YOLOX-Nano,
0.25 -> 0.38 with PicoDet) and worse on every simulated loop (room class-aware F1 0.75 ->
0.67): the desk is seen from one place, the loops from all sides, whose faces seen in fewer
than a third of the views a larger share cuts. Kept as it is until a second real scene seen
from several sides decides.

Measured against the alternative the issue named, cells of a voxel grid kept where enough
observations saw them (the way the TUM desk's ground truth was built): on the TUM desk with
mocap poses both are close, but with odometry drift successive views of an object land in
different cells, no cell gathers support and the box collapses (kitchen and room
simulations: class-aware F1 0.52 and 0.60 with cells against 0.55 and 0.74 with faces).
"""

from __future__ import annotations

from bisect import insort

import numpy as np

KEEP = 32
PART = 16  # surface points kept per observation (for the object's upright box and yaw) ...
PARTS = 32  # ... from at most this many observations


Vec3 = tuple[float, float, float]


class BoxFusion:
    __slots__ = ("_bounds", "_box", "_center", "_hi", "_lo", "_size", "n", "share")

    def __init__(self, share: int = 4) -> None:
        """`share`: one face value in `share` may be an outlier and is skipped."""
        self.share = share
        self._box: tuple[Vec3, Vec3] | None = None  # cached until the next add, as are:
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None
        self._center: Vec3 | None = None
        self._size: float | None = None
        self.n = 0
        self._lo: list[list[float]] = [[], [], []]  # ascending: smallest (most extreme) first
        self._hi: list[list[float]] = [[], [], []]  # negated, ascending: largest first

    def add(self, lo, hi) -> None:
        self._box = self._bounds = self._center = self._size = None
        self.n += 1
        # a tolist each, not six numpy scalars (this runs at every fusion)
        lo = lo.tolist() if isinstance(lo, np.ndarray) else lo
        hi = hi.tolist() if isinstance(hi, np.ndarray) else hi
        for axis in range(3):
            _push(self._lo[axis], float(lo[axis]))
            _push(self._hi[axis], -float(hi[axis]))

    def absorb(self, other: BoxFusion) -> None:
        """Merge another object's observations into this one (duplicates merged)."""
        self._box = self._bounds = self._center = self._size = None
        self.n += other.n
        for axis in range(3):
            for v in other._lo[axis]:
                _push(self._lo[axis], v)
            for v in other._hi[axis]:
                _push(self._hi[axis], v)

    def box(self) -> tuple[Vec3, Vec3]:
        """The fused box (min, max corners) as plain floats: what the map's per-candidate
        arithmetic reads (numpy's per-call cost on 3-vectors is several times the arithmetic).
        A max face below its min face (outliers on both sides) is raised to it."""
        if self._box is None:
            # The six face lists always have the same length: every add (and absorb) pushes
            # to all six, and each keeps at most KEEP.
            i = min(1 + self.n // self.share, KEEP, len(self._lo[0])) - 1
            # Unrolled over the three axes: called after every fusion, and the generator
            # expressions this replaced were most of its cost.
            lx, ly, lz = self._lo
            hx, hy, hz = self._hi
            x0, y0, z0 = lx[i], ly[i], lz[i]
            x1, y1, z1 = -hx[i], -hy[i], -hz[i]
            self._box = (
                (x0, y0, z0),
                (
                    x0 if x1 < x0 else x1,
                    y0 if y1 < y0 else y1,
                    z0 if z1 < z0 else z1,
                ),
            )
        return self._box

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """`box` as numpy arrays."""
        if self._bounds is None:
            lo, hi = self.box()
            self._bounds = (np.array(lo), np.array(hi))
        return self._bounds

    def size(self) -> float:
        """`geometry.box_size` of the fused box (what class checks compare), cached."""
        if self._size is None:
            # geometry imports core.types, which imports this module
            from objtrack_cli.core.geometry import box_size

            self._size = box_size(*self.box())
        return self._size

    def center(self) -> Vec3:
        if self._center is None:
            (x0, y0, z0), (x1, y1, z1) = self.box()
            self._center = ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2)
        return self._center


def _push(faces: list[float], v: float) -> None:
    if len(faces) < KEEP:
        insort(faces, v)
    elif v < faces[-1]:
        insort(faces, v)
        faces.pop()


def add_sample(parts: list[np.ndarray], points: np.ndarray) -> None:
    """Keep a bounded, deterministic sample of an object's surface: PART points of each view;
    past PARTS views, every other view is dropped (old and new stay represented). O(1) per
    observation: the points are joined only when a box is asked for."""
    step = max(1, len(points) // PART)
    # a copy: a slice would keep the whole view's points alive (25x the bytes, ~300 kB a
    # well-seen object)
    parts.append(points[::step][:PART].copy())
    if len(parts) > PARTS:
        del parts[1::2]
