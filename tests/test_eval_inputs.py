"""`objtrack eval`'s OMQ and duplicate counts against brute-force references on random small
maps."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from objtrack_cli.core.evaluate import GtEntry, MapEntry, omq, pair_quality, self_duplicates

# --- OMQ and self_duplicates against brute force

CLASSES = ["chair", "tv", "cup", "background"]


def _random_map(rng, n: int, m: int) -> tuple[list[MapEntry], list[GtEntry]]:
    def box():
        lo = rng.uniform(0, 3, 3)
        return np.stack([lo, lo + rng.uniform(0.1, 1.5, 3)])

    objects = []
    for i in range(n):
        b = box()
        probs = dict(zip(CLASSES, rng.dirichlet(np.ones(len(CLASSES))).tolist(), strict=True))
        objects.append(MapEntry(b.mean(0), max(probs, key=probs.get), b, probs, object_id=i))
    gt = [GtEntry(f"g{j}", str(rng.choice(CLASSES[:3])), box()) for j in range(m)]
    return objects, gt


def _omq_square(objects: list[MapEntry], gt: list[GtEntry]) -> dict:
    """BenchBot's OMQ as its evaluator computes it: a square (gt x map) table padded with
    zero-quality pairs, one Hungarian assignment over all of it, float32 costs."""
    n = max(len(objects), len(gt))
    quality = np.zeros((n, n))
    for (c, g), (r, o) in itertools.product(enumerate(gt), enumerate(objects)):
        quality[c, r] = pair_quality(o, g)[0]
    cost = (1.0 - quality).astype(np.float32)
    rows, cols = linear_sum_assignment(cost)
    q = 1.0 - cost[rows, cols].astype(np.float64)
    pairs = {int(c): (int(r), float(v)) for c, r, v in zip(rows, cols, q, strict=True) if v > 0}
    fp = [r for r in range(len(objects)) if r not in {r for r, _ in pairs.values()}]
    fp_cost = sum(
        max((v for k, v in objects[r].label_probs.items() if k != "background"), default=0.0)
        for r in fp
    )
    tp, fn = len(pairs), len(gt) - len(pairs)
    denom = tp + fn + fp_cost
    return {
        "omq": q.sum() / denom if denom > 0 else 0.0,
        "tp": tp,
        "fp": len(fp),
        "fn": fn,
        "fp_cost": fp_cost,
        "pairs": pairs,
    }


@pytest.mark.parametrize("seed", range(40))
def test_omq_equals_benchbots_square_table(seed):
    """Random maps of 0-14 objects against 1-14 ground-truth objects (wider, taller or square
    tables): the same assignment, counts and OMQ as BenchBot's padded square table."""
    rng = np.random.default_rng(seed)
    objects, gt = _random_map(rng, int(rng.integers(0, 15)), int(rng.integers(1, 15)))
    got, want = omq(objects, gt), _omq_square(objects, gt)
    assert got["pairs"] == want["pairs"]
    assert (got["tp"], got["fp"], got["fn"]) == (want["tp"], want["fp"], want["fn"])
    assert got["fp_cost"] == pytest.approx(want["fp_cost"], rel=1e-12)
    assert got["omq"] == pytest.approx(want["omq"], rel=1e-12)


@pytest.mark.parametrize("seed", range(20))
def test_self_duplicates_counts_every_close_pair(seed):
    """Pairs of map objects within the gate, counted pair by pair; some centres sit exactly
    the gate apart (on the boundary, which counts)."""
    rng = np.random.default_rng(seed)
    objects, _ = _random_map(rng, int(rng.integers(0, 40)), 1)
    gate = float(rng.choice([0.25, 0.5, 1.0]))
    for o in objects[: len(objects) // 4]:  # a twin exactly `gate` away along x
        twin = o.center + np.array([gate, 0.0, 0.0])
        objects.append(MapEntry(twin, o.class_name, o.aabb, o.label_probs))
    want = sum(
        bool(gate >= np.linalg.norm(a.center - b.center))
        for a, b in itertools.combinations(objects, 2)
    )
    assert self_duplicates(objects, gate) == want
