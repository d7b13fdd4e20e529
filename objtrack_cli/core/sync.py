"""Pairing colour and depth stamps: arrays in, indices out, no I/O.

Each colour stamp takes the nearest depth stamp within a tolerance, each depth stamp is used
at most once, and the closest pairs are settled first (so a depth image between two colour
images goes to the nearer one, and the other colour image takes its next-nearest depth).
"""

from __future__ import annotations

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


def _stamps(name: str, a) -> np.ndarray:
    arr = np.asarray(a)
    if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
        raise SyncError(f"{name} stamps must be a 1-D array of integer nanoseconds")
    return arr.astype(np.int64, copy=False)


def pair_nearest(rgb, depth, tolerance_ns: int) -> Pairing:
    """Nearest depth within `tolerance_ns` of each colour stamp, each depth used at most once."""
    if tolerance_ns < 0:
        raise SyncError(f"tolerance must not be negative (got {tolerance_ns} ns)")
    rgb, dep = _stamps("colour", rgb), _stamps("depth", depth)
    order = np.argsort(dep, kind="stable")
    ds = dep[order]
    candidates: list[tuple[int, int, int]] = []
    seen: set[int] = set()
    repeated = 0
    for i, t in enumerate(rgb.tolist()):
        if t in seen:
            repeated += 1
            continue
        seen.add(t)
        lo = int(np.searchsorted(ds, t - tolerance_ns, side="left"))
        hi = int(np.searchsorted(ds, t + tolerance_ns, side="right"))
        for j in range(lo, hi):  # every depth within the tolerance: a few at camera rates
            candidates.append((abs(int(ds[j]) - t), i, int(order[j])))
    candidates.sort()
    used_rgb: set[int] = set()
    used_depth: set[int] = set()
    pairs: dict[int, int] = {}
    for _dt, i, j in candidates:
        if i in used_rgb or j in used_depth:
            continue
        used_rgb.add(i)
        used_depth.add(j)
        pairs[i] = j
    ri = np.array(sorted(pairs), dtype=np.int64)
    di = np.array([pairs[i] for i in ri.tolist()], dtype=np.int64)
    return Pairing(ri, di, repeated, len(seen) - len(pairs))


__all__ = ["Pairing", "SyncError", "pair_nearest"]
