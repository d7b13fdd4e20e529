"""A spatial hash for k-nearest queries over a map that grows and moves while it is queried.

scipy's cKDTree is static: rebuilding it on every insert or fused move is O(n log n) per
detection. A uniform grid keeps insert/move/remove O(1) and answers k-nearest by visiting
rings of cells around the query until the k-th distance is known to be final.
"""

from __future__ import annotations

import math
from itertools import product

import numpy as np

BRUTE_FORCE_BELOW = 256
MAX_RINGS = 6


class SpatialIndex:
    def __init__(self, cell: float = 1.0) -> None:
        self.cell = float(cell)
        self._cells: dict[tuple[int, int, int], list[int]] = {}
        self._key: dict[int, tuple[int, int, int]] = {}
        self._pos = np.zeros((64, 3))
        self._alive = np.zeros(64, dtype=bool)
        self._rings: dict[int, list[tuple[int, int, int]]] = {}

    def __len__(self) -> int:
        return len(self._key)

    def _cell_of(self, p) -> tuple[int, int, int]:
        c = self.cell
        return (math.floor(p[0] / c), math.floor(p[1] / c), math.floor(p[2] / c))

    def _grow(self, oid: int) -> None:
        cap = len(self._alive)
        if oid < cap:
            return
        new = max(cap * 2, oid + 1)
        pos = np.zeros((new, 3))
        pos[:cap] = self._pos
        alive = np.zeros(new, dtype=bool)
        alive[:cap] = self._alive
        self._pos, self._alive = pos, alive

    def insert(self, oid: int, p) -> None:
        self._grow(oid)
        self._pos[oid] = p
        self._alive[oid] = True
        key = self._cell_of(p)
        self._key[oid] = key
        self._cells.setdefault(key, []).append(oid)

    def remove(self, oid: int) -> None:
        key = self._key.pop(oid)
        bucket = self._cells[key]
        bucket.remove(oid)
        if not bucket:
            del self._cells[key]
        self._alive[oid] = False

    def move(self, oid: int, p) -> None:
        key = self._cell_of(p)
        self._pos[oid] = p
        if key != self._key[oid]:
            bucket = self._cells[self._key[oid]]
            bucket.remove(oid)
            if not bucket:
                del self._cells[self._key[oid]]
            self._key[oid] = key
            self._cells.setdefault(key, []).append(oid)

    def _ring(self, r: int) -> list[tuple[int, int, int]]:
        ring = self._rings.get(r)
        if ring is None:
            rng = range(-r, r + 1)
            ring = [o for o in product(rng, rng, rng) if max(map(abs, o)) == r]
            self._rings[r] = ring
        return ring

    def nearest(self, p, k: int, radius: float = math.inf) -> list[tuple[int, float]]:
        """Up to k (id, distance) pairs within `radius`, nearest first, ties by id."""
        if not self._key:
            return []
        p = np.asarray(p, dtype=float)
        if len(self._key) < BRUTE_FORCE_BELOW:
            return self._brute(p, k, radius)
        ci, cj, cl = self._cell_of(p)
        found: list[int] = []
        for r in range(MAX_RINGS + 1):
            if r * self.cell > radius + self.cell:
                break
            cells = self._cells
            for di, dj, dl in self._ring(r):
                bucket = cells.get((ci + di, cj + dj, cl + dl))
                if bucket:
                    found.extend(bucket)
            if len(found) >= k:
                ids = np.array(found)
                d = np.linalg.norm(self._pos[ids] - p, axis=1)
                kth = np.partition(d, k - 1)[k - 1]
                if kth <= r * self.cell or r * self.cell >= radius:
                    return self._select(ids, d, k, radius)
        if radius < math.inf and found:
            ids = np.array(found)
            return self._select(ids, np.linalg.norm(self._pos[ids] - p, axis=1), k, radius)
        return self._brute(p, k, radius)

    def _brute(self, p: np.ndarray, k: int, radius: float) -> list[tuple[int, float]]:
        ids = np.flatnonzero(self._alive)
        return self._select(ids, np.linalg.norm(self._pos[ids] - p, axis=1), k, radius)

    @staticmethod
    def _select(ids: np.ndarray, d: np.ndarray, k: int, radius: float) -> list[tuple[int, float]]:
        keep = d <= radius
        ids, d = ids[keep], d[keep]
        order = np.lexsort((ids, d))[:k]
        return [(int(ids[i]), float(d[i])) for i in order]
