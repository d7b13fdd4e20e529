"""Score a map against ground truth: matching, precision/recall, class accuracy, duplicates, OMQ."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from objtrack_cli.core.geometry import iou_3d


@dataclass
class MapEntry:
    """What evaluation needs of one map object."""

    center: np.ndarray
    class_name: str
    aabb: np.ndarray  # (2, 3)
    label_probs: dict[str, float]
    flips: int = 0


@dataclass
class GtEntry:
    id: int
    class_name: str
    aabb: np.ndarray

    @property
    def center(self) -> np.ndarray:
        return (self.aabb[0] + self.aabb[1]) / 2


def evaluate(objects: list[MapEntry], gt: list[GtEntry], gate: float = 0.5) -> dict:
    """Hungarian matching on 3D centre distance (pairs farther than `gate` never match).

    OMQ follows BenchBot: pairwise quality sqrt(IoU3D * p(true class)), false positives
    cost their highest class probability, OMQ = sum(q) / (TP + FN + FP cost).
    """
    n, m = len(objects), len(gt)
    matches: list[tuple[int, int, float]] = []
    if n and m:
        C = np.linalg.norm(
            np.array([o.center for o in objects])[:, None, :]
            - np.array([g.center for g in gt])[None, :, :],
            axis=2,
        )
        big = 1e6
        rows, cols = linear_sum_assignment(np.where(gate >= C, C, big))
        matches = [
            (int(r), int(c), float(C[r, c]))
            for r, c in zip(rows, cols, strict=True)
            if C[r, c] <= gate
        ]
    tp = len(matches)
    precision = tp / n if n else 0.0
    recall = tp / m if m else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    correct = [(r, c) for r, c, _ in matches if objects[r].class_name == gt[c].class_name]
    cp = len(correct) / n if n else 0.0
    cr = len(correct) / m if m else 0.0
    matched_obj = {r for r, _, _ in matches}
    matched_gt = {c for _, c, _ in matches}
    duplicates = 0
    for r in range(n):
        if r in matched_obj:
            continue
        if any(np.linalg.norm(objects[r].center - gt[c].center) <= gate for c in matched_gt):
            duplicates += 1
    quality = 0.0
    per_gt = []
    for r, c, dist in matches:
        q = float(
            np.sqrt(
                iou_3d(objects[r].aabb, gt[c].aabb)
                * objects[r].label_probs.get(gt[c].class_name, 0.0)
            )
        )
        quality += q
        per_gt.append(
            {
                "gt_id": gt[c].id,
                "gt_class": gt[c].class_name,
                "map_index": r,
                "map_class": objects[r].class_name,
                "distance": round(dist, 4),
                "quality": round(q, 4),
            }
        )
    fp_cost = sum(
        max(objects[r].label_probs.values(), default=1.0) for r in range(n) if r not in matched_obj
    )
    denom = tp + (m - tp) + fp_cost
    for c in range(m):
        if c not in matched_gt:
            per_gt.append(
                {
                    "gt_id": gt[c].id,
                    "gt_class": gt[c].class_name,
                    "map_index": None,
                    "map_class": None,
                    "distance": None,
                    "quality": 0.0,
                }
            )
    per_gt.sort(key=lambda row: row["gt_id"])
    return {
        "objects": n,
        "ground_truth": m,
        "matched": tp,
        "precision": round(precision, 4),
        "recall": round(recall, 4),
        "f1": round(f1, 4),
        "class_accuracy": round(len(correct) / tp, 4) if tp else 0.0,
        "class_f1": round(2 * cp * cr / (cp + cr), 4) if cp + cr else 0.0,
        "duplicates": duplicates,
        "label_flips": int(sum(o.flips for o in objects)),
        "omq": round(quality / denom, 4) if denom else 0.0,
        "gate_m": gate,
        "per_object": per_gt,
    }


def self_duplicates(objects: list[MapEntry], gate: float) -> int:
    """Pairs of map objects within the gate of each other (what can be known without ground truth)."""
    if len(objects) < 2:
        return 0
    P = np.array([o.center for o in objects])
    D = np.linalg.norm(P[:, None] - P[None], axis=2)
    return int((np.triu(gate >= D, 1)).sum())
