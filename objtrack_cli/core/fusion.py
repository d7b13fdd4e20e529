"""An object's 3D box fused over its observations.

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
Only the KEEP most extreme values per face are kept, so the cost per object is bounded.
"""

from __future__ import annotations

from bisect import insort

import numpy as np

KEEP = 32


class BoxFusion:
    __slots__ = ("_bounds", "_hi", "_lo", "n", "share")

    def __init__(self, share: int = 10) -> None:
        """`share`: one face value in `share` may be an outlier and is skipped."""
        self.share = share
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None  # cached until the next add
        self.n = 0
        self._lo: list[list[float]] = [[], [], []]  # ascending: smallest (most extreme) first
        self._hi: list[list[float]] = [[], [], []]  # negated, ascending: largest first

    def add(self, lo, hi) -> None:
        self._bounds = None
        self.n += 1
        for axis in range(3):
            _push(self._lo[axis], float(lo[axis]))
            _push(self._hi[axis], -float(hi[axis]))

    def absorb(self, other: BoxFusion) -> None:
        """Merge another object's observations into this one (duplicates merged)."""
        self._bounds = None
        self.n += other.n
        for axis in range(3):
            for v in other._lo[axis]:
                _push(self._lo[axis], v)
            for v in other._hi[axis]:
                _push(self._hi[axis], v)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        if self._bounds is None:
            k = min(1 + self.n // self.share, KEEP)
            lo = np.array([faces[min(k, len(faces)) - 1] for faces in self._lo])
            hi = np.array([-faces[min(k, len(faces)) - 1] for faces in self._hi])
            self._bounds = (lo, np.maximum(hi, lo))
        return self._bounds

    def center(self) -> tuple[float, float, float]:
        lo, hi = self.bounds()
        c = (lo + hi) / 2
        return float(c[0]), float(c[1]), float(c[2])


def _push(faces: list[float], v: float) -> None:
    if len(faces) < KEEP:
        insort(faces, v)
    elif v < faces[-1]:
        insort(faces, v)
        faces.pop()
