"""k-nearest queries over a map that grows and moves while it is queried.

scipy's cKDTree is static: rebuilding it on every insert or fused move is O(n log n) per
detection. So the index keeps a cKDTree over a snapshot of the positions plus a small
"dirty" set of objects inserted, moved or removed since then. A query asks the tree
(skipping its stale entries) and scans the dirty set by brute force; the snapshot is
rebuilt when the dirty set outgrows ~3 sqrt(n), which balances the scan against the
amortised rebuild (both a few microseconds per update at 100k objects).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree


def _dirty_limit(n: int) -> int:
    return max(64, int(3 * math.sqrt(n)))


class SpatialIndex:
    def __init__(self) -> None:
        cap = 64
        self._pos = np.zeros((cap, 3))
        self._alive = np.zeros(cap, dtype=bool)
        self._n = 0
        # Snapshot tree, and which of its entries no longer hold (moved or removed since).
        self._tree: cKDTree | None = None
        self._tree_ids = np.empty(0, dtype=np.int64)
        self._generation = 0
        self._in_tree = np.zeros(cap, dtype=bool)
        self._stale: set[int] = set()
        # Objects inserted or moved since the snapshot, with their current positions
        # (removed ones stay with an infinite position until the next rebuild).
        self._dirty_slot: dict[int, int] = {}
        self._dirty_ids = np.zeros(cap, dtype=np.int64)
        self._dirty_pos = np.full((cap, 3), np.inf)
        self._changes: list[int] = []  # ids changed since the snapshot, in order (for Prefetch)

    def __len__(self) -> int:
        return self._n

    def _grow(self, oid: int) -> None:
        cap = len(self._alive)
        if oid < cap:
            return
        extra = max(cap, oid + 1 - cap)
        self._pos = np.concatenate([self._pos, np.zeros((extra, 3))])
        self._alive, self._in_tree = (
            np.concatenate([a, np.zeros(extra, dtype=bool)]) for a in (self._alive, self._in_tree)
        )

    def _mark_dirty(self, oid: int, p) -> None:
        if self._in_tree[oid]:
            self._stale.add(oid)
        slot = self._dirty_slot.get(oid)
        if slot is None:
            slot = len(self._dirty_slot)
            if slot == len(self._dirty_ids):
                self._dirty_ids = np.concatenate([self._dirty_ids, np.zeros(slot, np.int64)])
                self._dirty_pos = np.concatenate([self._dirty_pos, np.full((slot, 3), np.inf)])
            self._dirty_slot[oid] = slot
            self._dirty_ids[slot] = oid
        self._dirty_pos[slot] = p
        self._changes.append(oid)

    def insert(self, oid: int, p) -> None:
        self._grow(oid)
        if not self._alive[oid]:
            self._n += 1
        self._pos[oid] = p
        self._alive[oid] = True
        self._mark_dirty(oid, p)

    def remove(self, oid: int) -> None:
        if not self._alive[oid]:
            raise KeyError(oid)
        self._alive[oid] = False
        self._n -= 1
        self._mark_dirty(oid, (np.inf, np.inf, np.inf))

    def move(self, oid: int, p) -> None:
        if not self._alive[oid]:
            raise KeyError(oid)
        self._pos[oid] = p
        self._mark_dirty(oid, p)

    def nearest(self, p, k: int, radius: float = math.inf) -> list[tuple[int, float]]:
        """Up to k (id, distance) pairs within `radius`, nearest first, ties by id."""
        return self.prefetch(np.asarray(p, dtype=float)[None], k, radius).nearest(0)

    def prefetch(self, points, k: int, radius: float = math.inf) -> Prefetch:
        """Answer several queries (the detections of one frame) with a few vectorised calls.

        The answers stay exact while the index changes afterwards: tree entries that went
        stale are skipped, and objects changed since the prefetch are measured afresh.
        """
        limit = _dirty_limit(self._n)
        # Also bounded: the change log, which grows while the same few objects keep moving.
        if len(self._dirty_slot) > limit or len(self._changes) > 16 * limit:
            self._rebuild()
        return Prefetch(self, np.asarray(points, dtype=float).reshape(-1, 3), k, radius)

    def _tree_query(self, p: np.ndarray, q: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """q nearest snapshot entries of each row of p (missing ones as index len(tree))."""
        q = min(q, len(self._tree_ids))
        shape = (*p.shape[:-1], q)
        if not q or not p.size:
            return np.full(shape, np.inf), np.full(shape, len(self._tree_ids), dtype=np.int64)
        d, j = self._tree.query(p, k=max(q, 2), distance_upper_bound=radius)
        return d[..., :q], j[..., :q]

    def _rebuild(self) -> None:
        ids = np.flatnonzero(self._alive)
        self._generation += 1
        self._tree_ids = ids
        self._tree = cKDTree(self._pos[ids], balanced_tree=False, compact_nodes=False)
        self._in_tree[:] = False
        self._in_tree[ids] = True
        self._stale = set()
        self._dirty_slot = {}
        self._dirty_pos[:] = np.inf
        self._changes = []


class Prefetch:
    """Nearest-neighbour answers for a batch of points, completed per query on demand.

    At creation the tree (the snapshot) and the dirty set are searched for all points at once.
    A query then only merges short lists in Python: snapshot entries that still hold, dirty
    entries not changed since, and the few objects changed since the prefetch, measured afresh.
    """

    def __init__(self, index: SpatialIndex, points: np.ndarray, k: int, radius: float) -> None:
        self._index, self._points, self._k, self._radius = index, points, k, radius
        self._generation = index._generation
        self._start = len(index._changes)
        slack = 2 * k + 2
        self._tree = self._rows(*index._tree_query(points, slack, radius), index._tree_ids)
        self._tree_complete = [len(r) < slack for r in self._tree]
        n_dirty = len(index._dirty_slot)
        self._dirty_ids = index._dirty_ids[:n_dirty]  # slots only append until a rebuild
        if n_dirty and len(points):
            x = points[:, None, :] - index._dirty_pos[None, :n_dirty]
            dd = np.sqrt(np.einsum("ijk,ijk->ij", x, x))  # removed objects sit at infinity
            if radius < math.inf:
                dd[dd > radius] = np.inf
            top = min(slack, n_dirty)
            if top < n_dirty:
                cols = np.argpartition(dd, top - 1, axis=1)[:, :top]
                dd = dd[np.arange(len(points))[:, None], cols]
            else:
                cols = np.broadcast_to(np.arange(n_dirty), dd.shape)
            self._dirty = self._rows(dd, cols, self._dirty_ids)
            self._dirty_complete = [len(r) < top or top == n_dirty for r in self._dirty]
        else:
            self._dirty = [[] for _ in range(len(points))]
            self._dirty_complete = [True] * len(points)

    @staticmethod
    def _rows(d: np.ndarray, j: np.ndarray, ids: np.ndarray):
        """Per query, the finite (distance, id) pairs as Python lists (j indexes ids; missing
        entries have infinite distance)."""
        n = len(ids)
        oid = ids[np.minimum(j, max(n - 1, 0))] if n else np.zeros_like(j)
        return [
            [(dist, o) for dist, o in zip(dr, orow, strict=True) if dist < math.inf]
            for dr, orow in zip(d.tolist(), oid.tolist(), strict=True)
        ]

    def nearest(self, i: int) -> list[tuple[int, float]]:
        index, k, radius = self._index, self._k, self._radius
        p = self._points[i]
        if self._generation != index._generation:  # the tree was rebuilt since: start over
            return index.nearest(p, k, radius)
        changed = set(index._changes[self._start :])
        stale = index._stale
        # 1) snapshot entries that still hold
        found = [(d, o) for d, o in self._tree[i] if o not in stale]
        complete, q = self._tree_complete[i], 8 * k + 8
        while len(found) < k and not complete:  # many went stale: ask the tree for more
            row = self._rows(*index._tree_query(p[None], q, radius), index._tree_ids)[0]
            found = [(d, o) for d, o in row if o not in stale]
            complete, q = len(row) < q, 4 * q
        # 2) dirty at prefetch time and not changed since
        got = [(d, o) for d, o in self._dirty[i] if o not in changed]
        if len(got) < k and not self._dirty_complete[i]:  # many changed since: measure all
            ids = self._dirty_ids
            x = p - index._pos[ids]
            dd = np.sqrt(np.einsum("ij,ij->i", x, x)).tolist()
            alive = index._alive[ids].tolist()
            got = [
                (d, o)
                for d, o, a in zip(dd, ids.tolist(), alive, strict=True)
                if a and d <= radius and o not in changed
            ]
        found += got
        # 3) changed since the prefetch: current positions
        for oid in changed:
            if index._alive[oid]:
                d = math.dist(index._pos[oid], p)
                if d <= radius:
                    found.append((d, oid))
        found.sort()
        return [(oid, d) for d, oid in found[:k]]
