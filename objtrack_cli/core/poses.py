"""Pose time series and a tf tree: interpolation (linear + slerp) within a maximum gap."""

from __future__ import annotations

import math
from array import array
from collections import deque
from dataclasses import dataclass, field
from graphlib import CycleError, TopologicalSorter
from itertools import pairwise

import numpy as np

from objtrack_cli.core.sync import median_step


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N, 4) xyzw unit quaternions to (N, 3, 3) rotation matrices."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation to an xyzw quaternion with w >= 0 (Shepperd: branch on the largest
    component, stable for every rotation). Plain floats: it runs once per written frame,
    where scipy's Rotation costs more than the rest of the frame's pose handling."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, dtype=float).tolist()
    tr = m00 + m11 + m22
    if tr > max(m00, m11, m22):
        s = 2.0 * math.sqrt(1.0 + tr)
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, s / 4)
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 1e-12))
        q = (s / 4, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 1e-12))
        q = ((m01 + m10) / s, s / 4, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 1e-12))
        q = ((m02 + m20) / s, (m12 + m21) / s, s / 4, (m10 - m01) / s)
    out = np.array(q)
    out /= np.linalg.norm(out)
    return -out if out[3] < 0 else out


def make_transform(t, q) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.asarray(q, dtype=float)[None])[0]
    T[:3, 3] = t
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms."""
    R = T[..., :3, :3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1
    return out


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot)
    close = dot > 0.9995
    theta = np.arccos(np.clip(dot, -1, 1))
    s = np.sin(theta)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(close, 1 - u, np.sin((1 - u) * theta) / s)
        b = np.where(close, u, np.sin(u * theta) / s)
    q = a[:, None] * q0 + b[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def valid_samples(t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which (N, 3) translations and (N, 4) quaternions make a pose, and the quaternions'
    norms: all finite, and a norm that is neither zero nor overflows (a component of 1e300
    squares to inf: kept, it divides to a zero quaternion and NaN poses)."""
    with np.errstate(over="ignore", invalid="ignore"):
        norm = np.linalg.norm(q, axis=1)
    ok = np.isfinite(t).all(axis=1) & np.isfinite(q).all(axis=1) & np.isfinite(norm) & (norm > 1e-6)
    return ok, norm


# Why a pose could not be sampled at a stamp (0: it could)
NO_POSE = 1  # outside the series by more than the slack: no extrapolation
POSE_GAP = 2  # the samples around it are too far apart


@dataclass
class PoseSeries:
    """Time-stamped transforms parent <- child. Bad samples (NaN, zero quaternions) are dropped."""

    stamps: np.ndarray  # int64 ns, sorted, unique
    t: np.ndarray  # (N, 3)
    q: np.ndarray  # (N, 4) xyzw unit
    dropped: int = 0
    renormalised: int = 0  # kept samples whose quaternion was not unit length
    invalid: int = 0  # of the dropped: NaN or infinite values, a zero or overflowing quaternion

    @classmethod
    def from_samples(cls, stamps, t, q) -> PoseSeries:
        stamps = np.asarray(stamps, dtype=np.int64)
        t = np.asarray(t, dtype=float).reshape(-1, 3)
        q = np.asarray(q, dtype=float).reshape(-1, 4)
        ok, norm = valid_samples(t, q)
        dropped = invalid = int((~ok).sum())
        renormalised = int((ok & (np.abs(norm - 1) > 1e-3)).sum())
        stamps, t, q = stamps[ok], t[ok], q[ok] / norm[ok, None]
        order = np.argsort(stamps, kind="stable")
        stamps, t, q = stamps[order], t[order], q[order]
        keep = np.ones(len(stamps), dtype=bool)
        keep[1:] = stamps[1:] != stamps[:-1]  # repeated stamps: keep the first
        dropped += int((~keep).sum())
        return cls(stamps[keep], t[keep], q[keep], dropped, renormalised, invalid)

    def __len__(self) -> int:
        return len(self.stamps)

    def period_ns(self) -> int:
        """The median time between samples (0 with fewer than 3)."""
        return int(median_step(self.stamps))

    def at(
        self, query: np.ndarray, max_gap_ns: int, slack_ns: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated (N, 4, 4) transforms and a reason code per query (0 = ok).

        1: outside the series by more than `slack_ns` (no extrapolation), 2: the
        bracketing samples are more than `max_gap_ns` apart.
        """
        query = np.asarray(query, dtype=np.int64)
        n = len(self.stamps)
        T = np.tile(np.eye(4), (len(query), 1, 1))
        code = np.zeros(len(query), dtype=np.int8)
        if n == 0:
            code[:] = NO_POSE
            return T, code
        i = np.searchsorted(self.stamps, query, side="right")
        lo = np.clip(i - 1, 0, n - 1)
        hi = np.clip(i, 0, n - 1)
        before = i == 0
        after = i == n
        edge = before | after
        near = np.where(before, self.stamps[0] - query, query - self.stamps[-1])
        code[edge & (near > slack_ns)] = NO_POSE
        span = (self.stamps[hi] - self.stamps[lo]).astype(np.float64)
        # A sample within slack of the query is good enough whatever the gap to the next one.
        nearest = np.minimum(np.abs(query - self.stamps[lo]), np.abs(self.stamps[hi] - query))
        code[~edge & (span > max_gap_ns) & (nearest > slack_ns)] = POSE_GAP
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(span > 0, (query - self.stamps[lo]) / span, 0.0)
        u = np.where(edge, 0.0, np.clip(u, 0, 1))
        lo = np.where(after, n - 1, lo)
        hi = np.where(edge, lo, hi)
        t = self.t[lo] + u[:, None] * (self.t[hi] - self.t[lo])
        q = slerp(self.q[lo], self.q[hi], u)
        T[:, :3, :3] = quat_to_matrix(q)
        T[:, :3, 3] = t
        return T, code


@dataclass
class TfSamples:
    """One dynamic edge's samples as packed arrays (64 bytes a sample instead of ~400 as
    tuples of Python floats: on a long bag with tf at 100 Hz, most of what a run keeps)."""

    stamps: array = field(default_factory=lambda: array("q"))
    t: array = field(default_factory=lambda: array("d"))
    q: array = field(default_factory=lambda: array("d"))

    def __len__(self) -> int:
        return len(self.stamps)


@dataclass
class TfTree:
    """A tf buffer over a whole bag: dynamic and static edges, parent <- child."""

    dynamic: dict[tuple[str, str], TfSamples] = field(default_factory=dict)
    static: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    _series: dict[tuple[str, str], PoseSeries] = field(default_factory=dict)
    _order: dict[tuple[str, str], int] = field(default_factory=dict)  # edge -> first seen
    # slow correction edges a lookup interpolated over their own rate, and the gap they got
    relaxed: dict[tuple[str, str], int] = field(default_factory=dict)

    def add(self, parent: str, child: str, stamp_ns: int, t, q, is_static: bool) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        self._order.setdefault((parent, child), len(self._order))
        if is_static:
            self.static[(parent, child)] = (
                make_transform(t, q) if np.linalg.norm(q) > 1e-6 else np.eye(4)
            )
        else:
            rows = self.dynamic.setdefault((parent, child), TfSamples())
            rows.stamps.append(int(stamp_ns))
            rows.t.extend(float(v) for v in t)
            rows.q.extend(float(v) for v in q)
            self._series.pop((parent, child), None)

    def series(self, edge: tuple[str, str]) -> PoseSeries:
        s = self._series.get(edge)
        if s is None:
            rows = self.dynamic[edge]
            s = PoseSeries.from_samples(
                np.frombuffer(rows.stamps, dtype=np.int64),
                np.frombuffer(rows.t, dtype=np.float64),
                np.frombuffer(rows.q, dtype=np.float64),
            )
            self._series[edge] = s
        return s

    def break_cycles(self) -> list[str]:
        """Remove the edges that close a cycle (a -> b -> c -> a: tf must be a tree, and a path
        through the cycle takes a shortcut no robot has), each the edge of its cycle that
        appeared last in the bag; one note per cycle. graphlib finds the cycles."""
        notes = []
        while True:
            graph: dict[str, set[str]] = {}
            for p, c in list(self.static) + list(self.dynamic):
                graph.setdefault(c, set()).add(p)
            try:
                TopologicalSorter(graph).prepare()
            except CycleError as err:
                cycle = err.args[1]  # each frame a parent of the next, the first one repeated
                edges = list(pairwise(cycle))
                last = max(edges, key=lambda e: self._order.get(e, -1))
                self.static.pop(last, None)
                self.dynamic.pop(last, None)
                self._series.pop(last, None)
                notes.append(
                    f"tf has a cycle {' -> '.join(cycle)}: tf must be a tree; the transform "
                    f"{last[0]} -> {last[1]} (the last of the cycle to appear) is not used"
                )
            else:
                return notes

    def series_used(self) -> dict[tuple[str, str], PoseSeries]:
        """The dynamic edges' series built so far (those a lookup went through)."""
        return dict(self._series)

    @property
    def frames(self) -> set[str]:
        out = set()
        for p, c in list(self.dynamic) + list(self.static):
            out.update((p, c))
        return out

    def parents(self, frame: str, static_only: bool = False) -> list[str]:
        """Ancestors of `frame`, nearest first; through fixed transforms only with
        `static_only`, else through moving ones too."""
        edges = list(self.static) + ([] if static_only else list(self.dynamic))
        up = {c: p for p, c in edges}
        out, seen = [], {frame}
        while frame in up and up[frame] not in seen:
            frame = up[frame]
            seen.add(frame)
            out.append(frame)
        return out

    def path(self, target: str, source: str) -> list[tuple[tuple[str, str], bool]] | None:
        """Edges from target to source; each (edge, forward) with forward meaning parent->child."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return []
        adj: dict[str, list[tuple[str, tuple[str, str], bool]]] = {}
        for edge in list(self.static) + list(self.dynamic):
            p, c = edge
            adj.setdefault(p, []).append((c, edge, True))
            adj.setdefault(c, []).append((p, edge, False))
        prev: dict[str, tuple[str, tuple[str, str], bool]] = {}
        todo = deque([target])
        seen = {target}
        while todo:
            f = todo.popleft()
            if f == source:
                break
            for nxt, edge, fwd in sorted(adj.get(f, []), key=lambda x: x[0]):
                if nxt not in seen:
                    seen.add(nxt)
                    prev[nxt] = (f, edge, fwd)
                    todo.append(nxt)
        if source not in prev:
            return None
        out = []
        f = source
        while f != target:
            p, edge, fwd = prev[f]
            out.append((edge, fwd))
            f = p
        return out[::-1]

    def lookup(
        self, target: str, source: str, stamps: np.ndarray, max_gap_ns: int, slack_ns: int
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """target <- source at each stamp, with per-stamp reason codes; None if unconnected.

        A moving edge published much slower than the fastest one of the chain (a localiser's
        map -> odom at 1-2 Hz above odom -> base_link at 50 Hz) is a correction that changes
        slowly: it is interpolated over up to 3 of its own periods, as tf interpolates any gap,
        and the gap limit holds for the fast edges, which carry the motion (`relaxed`: such
        edges and the gap they got)."""
        path = self.path(target, source)
        if path is None:
            return None
        stamps = np.asarray(stamps, dtype=np.int64)
        T = np.tile(np.eye(4), (len(stamps), 1, 1))
        code = np.zeros(len(stamps), dtype=np.int8)
        periods = {e: self.series(e).period_ns() for e, _ in path if e in self.dynamic}
        fastest = min((p for p in periods.values() if p), default=0)
        for edge, fwd in path:
            if edge not in periods:  # a fixed transform
                E = np.broadcast_to(self.static[edge], T.shape)
            else:
                gap, period = max_gap_ns, periods[edge]
                if fastest and period >= 4 * fastest and 3 * period > max_gap_ns:
                    gap = 3 * period
                    self.relaxed[edge] = gap
                E, c = self.series(edge).at(stamps, gap, slack_ns)
                code = np.maximum(code, c)
            T = T @ (E if fwd else invert(E))
        return T, code
