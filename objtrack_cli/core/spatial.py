"""k-nearest queries over a map that grows and moves while it is queried.

scipy's cKDTree is static: rebuilding it on every insert or fused move is O(n log n) per
detection. A snapshot tree plus a log of the objects changed since (this module's previous
design) stays exact, but in a run's loop one cKDTree.query call costs ~45 us, and with the
changed objects' scan the index took half of an update. Objects of a map are furniture-sized
and a metre or so apart, so the index is a voxel hash instead: each object is filed under the
cube of side `cell` it sits in, an insert or move is a dict operation, and a query visits the
cubes around the query point in order of how close they can possibly be, stopping once no
unvisited cube can hold anything nearer than the k-th object found (15-20 us per query at
10k objects). Answers are exact; only the cost depends on the cell size, and a query with
fewer than k objects within `reach` cells measures every object.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from itertools import product

Point = tuple[float, float, float]


# Up to this many objects a query measures them all (on the TUM desk, ~40 objects: 51 us
# through the cubes when a large box widens the search radius, 8 us measuring all)
SMALL = 64
_SPAN = 1 << 20  # cells per axis in a packed cell key (further out, keys alias: harmless)


def _key(i: int, j: int, m: int) -> int:
    """One int per cube: cheaper to hash and offset than a tuple. Cubes that alias (more than
    ~10^6 cells apart) share a bucket, which costs extra distance checks but loses nothing."""
    return (i * _SPAN + j) * _SPAN + m


def _orders(reach: int) -> list[list[tuple[float, int]]]:
    """For each octant a point can occupy within its cube (which half along x, y, z), the
    cube offsets within `reach` with a lower bound, in cells, on the distance from such a
    point to that cube, nearest first, as (bound, key offset) pairs."""
    out = []
    for octant in product((0, 1), repeat=3):  # 1: the point lies in the upper half
        order = []
        for off in product(range(-reach, reach + 1), repeat=3):
            gaps = []
            for v, upper in zip(off, octant, strict=True):
                if v == 0:
                    gaps.append(0.0)
                else:  # the near side of the cube is at most half a cell closer
                    gaps.append(abs(v) - (1.0 if (v > 0) == bool(upper) else 0.5))
            bound = math.sqrt(sum(g * g for g in gaps))
            if bound < reach:
                order.append((bound, _key(*off)))
        order.sort()
        out.append(order)
    return out


class SpatialIndex:
    """Object positions by id; exact k-nearest queries while objects are added, moved, removed."""

    def __init__(self, cell: float = 1.0, reach: int = 4, small: int = SMALL) -> None:
        """`small`: up to this many objects, queries measure every object."""
        if not cell > 0:
            raise ValueError("cell must be > 0")
        self._inv = 1.0 / cell
        self._small = small
        self._pos: dict[int, Point] = {}
        self._key: dict[int, int] = {}
        self._cells: dict[int, dict[int, Point]] = {}
        # Every cube that may hold a point nearer than reach * cell, nearest first; a query
        # that has not found k objects within that distance measures all of them.
        self._orders = [[(b * cell, d) for b, d in order] for order in _orders(reach)]
        self._beyond = reach * cell

    def __len__(self) -> int:
        return len(self._pos)

    @property
    def positions(self) -> Mapping[int, Point]:
        """Current positions as plain float tuples (read only)."""
        return self._pos

    def _cell_of(self, p: Point) -> int:
        inv = self._inv
        return _key(math.floor(p[0] * inv), math.floor(p[1] * inv), math.floor(p[2] * inv))

    def insert(self, oid: int, p) -> None:
        if oid in self._pos:
            self.remove(oid)
        p = (float(p[0]), float(p[1]), float(p[2]))
        key = self._cell_of(p)
        self._pos[oid] = p
        self._key[oid] = key
        self._cells.setdefault(key, {})[oid] = p

    def move(self, oid: int, p) -> None:
        old = self._key[oid]
        p = (float(p[0]), float(p[1]), float(p[2]))
        key = self._cell_of(p)
        self._pos[oid] = p
        if key == old:
            self._cells[key][oid] = p
            return
        self._drop(old, oid)
        self._key[oid] = key
        self._cells.setdefault(key, {})[oid] = p

    def remove(self, oid: int) -> None:
        self._drop(self._key.pop(oid), oid)
        del self._pos[oid]

    def _drop(self, key: int, oid: int) -> None:
        bucket = self._cells[key]
        del bucket[oid]
        if not bucket:
            del self._cells[key]

    def nearest(self, p, k: int, radius: float = math.inf) -> list[tuple[int, float]]:
        """Up to k (id, distance) pairs within `radius`, nearest first, ties by id."""
        if k < 1:
            return []
        p = (float(p[0]), float(p[1]), float(p[2]))
        dist = math.dist
        if len(self._pos) <= self._small:  # a few dozen objects: measuring all is cheaper
            found = [(d, o) for o, q in self._pos.items() if (d := dist(p, q)) <= radius]
            found.sort()
            return [(oid, d) for d, oid in found[:k]]
        inv = self._inv
        x, y, z = p[0] * inv, p[1] * inv, p[2] * inv
        i, j, m = math.floor(x), math.floor(y), math.floor(z)
        octant = 4 * (x - i >= 0.5) + 2 * (y - j >= 0.5) + (z - m >= 0.5)
        home = _key(i, j, m)
        cells = self._cells
        found: list[tuple[float, int]] = []
        limit = radius  # no unvisited cube can matter once its bound exceeds this
        for bound, offset in self._orders[octant]:
            if bound > limit:
                break
            bucket = cells.get(home + offset)
            if bucket:
                for oid, q in bucket.items():
                    d = dist(p, q)
                    if d <= radius:
                        found.append((d, oid))
                if len(found) >= k:
                    found.sort()
                    del found[k:]
                    limit = min(found[-1][0], radius)
        else:
            if limit >= self._beyond:  # far from every object: measure them all
                found = [(d, o) for o, q in self._pos.items() if (d := dist(p, q)) <= radius]
        found.sort()
        return [(oid, d) for d, oid in found[:k]]
