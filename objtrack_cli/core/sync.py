"""Pairing colour and depth stamps: arrays in, indices out, no I/O.

Each colour stamp takes the nearest depth stamp within a tolerance, each depth stamp is used
at most once, and the closest pairs are settled first (so a depth image between two colour
images goes to the nearer one, and the other colour image takes its next-nearest depth).
"""

from __future__ import annotations

import heapq
from bisect import bisect_left
from dataclasses import dataclass

import numpy as np


class SyncError(ValueError):
    """Stamps that cannot be paired as given (not 1-D integer nanoseconds, negative tolerance)."""


@dataclass(frozen=True)
class Pairing:
    """`rgb[i]` pairs with `depth[j]` for each (i, j) in zip(rgb_index, depth_index), in
    colour order; `repeated`: colour stamps equal to an earlier one (skipped); `unmatched`:
    distinct colour stamps with no depth within the tolerance."""

    rgb_index: np.ndarray
    depth_index: np.ndarray
    repeated: int
    unmatched: int


def median_step(stamps: np.ndarray) -> float:
    """The median time between sorted, distinct stamps (a stream's period), in their unit;
    0 with fewer than 3."""
    return float(np.median(np.diff(stamps))) if len(stamps) > 2 else 0.0


def _stamps(name: str, a) -> np.ndarray:
    arr = np.asarray(a)
    if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
        raise SyncError(f"{name} stamps must be a 1-D array of integer nanoseconds")
    return arr.astype(np.int64, copy=False)


def pair_nearest(rgb, depth, tolerance_ns: int) -> Pairing:
    """Nearest depth within `tolerance_ns` of each colour stamp, each depth used at most once.

    The pairs are settled closest first (ties: colour index, then depth index), as sorting
    every pair within the tolerance would; but each colour stamp offers one candidate at a
    time, its nearest depth not yet taken, from a heap. The work grows with the stamps, not
    with the tolerance: a tolerance of a minute at 30 Hz made ~3600 candidates per frame."""
    if tolerance_ns < 0:
        raise SyncError(f"tolerance must not be negative (got {tolerance_ns} ns)")
    rgb, dep = _stamps("colour", rgb), _stamps("depth", depth)
    order = np.argsort(dep, kind="stable")
    ds = dep[order].tolist()
    index = order.tolist()
    seen: set[int] = set()
    repeated = 0
    heap: list[tuple[int, int, int]] = []
    cursors: dict[int, _Nearest] = {}
    for i, t in enumerate(rgb.tolist()):
        if t in seen:
            repeated += 1
            continue
        seen.add(t)
        cursors[i] = cur = _Nearest(ds, index, t, tolerance_ns)
        first = cur.next()
        if first is not None:
            heap.append((first[0], i, first[1]))
    heapq.heapify(heap)
    used: set[int] = set()
    pairs: dict[int, int] = {}
    while heap:
        _, i, j = heapq.heappop(heap)
        if j not in used:
            used.add(j)
            pairs[i] = j
            continue
        nxt = cursors[i].next()  # that depth went to a closer pair: the next nearest
        if nxt is not None:
            heapq.heappush(heap, (nxt[0], i, nxt[1]))
    ri = np.array(sorted(pairs), dtype=np.int64)
    di = np.array([pairs[i] for i in ri.tolist()], dtype=np.int64)
    return Pairing(ri, di, repeated, len(seen) - len(pairs))


class _Nearest:
    """The depths within the tolerance of one stamp `t`, nearest first (ties: the lower
    depth index), one at a time: the sorted depths on each side of t, merged. Equal stamps
    on the left are given in index order, as on the right (a stable sort keeps them so)."""

    def __init__(self, ds: list[int], index: list[int], t: int, tol: int) -> None:
        self.ds, self.index, self.t, self.tol = ds, index, t, tol
        self.right = bisect_left(ds, t)  # next position on the right (stamps >= t)
        self.left = self.right - 1  # next position on the left, walking down
        self.run: list[int] = []  # positions of a run of equal stamps on the left, to give

    def _left(self) -> tuple[int, int, int] | None:
        if not self.run:
            p = self.left
            if p < 0 or self.t - self.ds[p] > self.tol:
                return None
            q = p
            while q > 0 and self.ds[q - 1] == self.ds[p]:
                q -= 1
            self.run = list(range(p, q - 1, -1))  # popped from the end: index order
            self.left = q - 1
        p = self.run[-1]
        return self.t - self.ds[p], self.index[p], p

    def _right(self) -> tuple[int, int, int] | None:
        p = self.right
        if p >= len(self.ds) or self.ds[p] - self.t > self.tol:
            return None
        return self.ds[p] - self.t, self.index[p], p

    def next(self) -> tuple[int, int] | None:
        """(distance, depth index) of the next nearest depth, or None: none left."""
        a, b = self._left(), self._right()
        if a is None and b is None:
            return None
        if b is None or (a is not None and a[:2] < b[:2]):
            self.run.pop()
            return a[0], a[1]
        self.right += 1
        return b[0], b[1]
