"""Score a map against ground truth: detection metrics by centre distance, and BenchBot's OMQ.

Matchings, each the one its metric is defined with:
- precision / recall / F1, class accuracy and duplicates pair map objects with ground-truth
  objects by centre distance (Hungarian, pairs farther than `gate` never match);
- class-aware F1 matches the same way within each class (a true positive is an object of the
  ground truth's class within the gate), over the same objects and ground truth;
- OMQ is BenchBot's object map quality exactly (benchbot-addons/eval_omq): pairwise quality is
  the geometric mean of the 3D IoU (axis-aligned boxes) and the probability the object gives
  the true class; the Hungarian assignment minimises 1 - quality over a square table padded
  with zero-quality pairs, with no gate; assigned pairs of quality > 0 are true positives, other
  objects false positives that cost their highest class probability (background excluded),
  other ground-truth objects false negatives; OMQ = sum(quality) / (TP + FN + FP cost). An
  unassigned object is no false positive (and costs nothing) when, as BenchBot's `isgroup`
  rule says, the ground-truth object it pairs best with is a group (`isgroup`), its most
  probable class other than background is the group's class, and at least half of its box
  lies inside the group's box.

Ground-truth objects marked `difficult` (seen in a few frames, heavily truncated, or with an
uncertain box) are "don't care", as in PASCAL VOC: a map object that matches one counts neither
as a true nor as a false positive, and a difficult object left unmatched is not a miss. Both
matchings first pair the map with the ordinary objects; what is left of the map is then paired
with the difficult ones, and those pairs leave the evaluation. `count_difficult=True` scores
difficult objects like any other.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from objtrack_cli.core.geometry import iou_3d


@dataclass
class MapEntry:
    """What evaluation needs of one map object: its world box and class distribution."""

    center: np.ndarray
    class_name: str
    aabb: np.ndarray  # (2, 3): min, max corners
    label_probs: dict[str, float]  # over classes; what is missing up to 1 is background
    flips: int = 0
    object_id: int | str | None = None


@dataclass
class GtEntry:
    id: int | str
    class_name: str
    aabb: np.ndarray
    difficult: bool = False
    center_: np.ndarray | None = field(default=None, repr=False)
    group: bool = False  # BenchBot's `isgroup`: a group of like objects (books on a shelf)

    @property
    def center(self) -> np.ndarray:
        if self.center_ is not None:
            return self.center_
        return (self.aabb[0] + self.aabb[1]) / 2


def _centres(entries) -> np.ndarray:
    return np.array([e.center for e in entries], dtype=float).reshape(-1, 3)


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise centre distances, the arithmetic every figure below uses (a full table's
    np.linalg.norm over its last axis gives the same bits)."""
    return np.linalg.norm(a - b, axis=1)


def _within(a: np.ndarray, b: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """(row, column) of every pair of a's and b's points at most `gate` apart, and their
    distances: found with k-d trees, so memory follows the pairs, not len(a) x len(b)."""
    from scipy.spatial import cKDTree

    if not len(a) or not len(b):
        return np.zeros((0, 2), int), np.zeros(0)
    # The trees compare squared distances with their own rounding: a slightly wider radius,
    # then each candidate decided on its distance as computed here.
    near = cKDTree(a).sparse_distance_matrix(cKDTree(b), gate * (1 + 1e-9), output_type="ndarray")
    ij = np.column_stack([near["i"], near["j"]]).astype(int)
    d = _distances(a[ij[:, 0]], b[ij[:, 1]])
    keep = gate >= d
    return ij[keep], d[keep]


DENSE_CELLS = 4_000_000  # up to this many map x ground-truth pairs, one table (~100 MB)


def match_by_distance(
    objects: list[MapEntry], gt: list[GtEntry], gate: float
) -> list[tuple[int, int, float]]:
    """(object index, gt index, distance) of the Hungarian pairing on centre distance within
    `gate`, by object index.

    Up to DENSE_CELLS pairs, one assignment on the table of every centre distance. Beyond,
    where that table alone costs gigabytes (10 GB at 20,000 x 20,000), each group of objects
    and ground truth linked by pairs within the gate (a connected component) is solved on
    its own table: the pairing with the most matches, then the least distance, is the union
    of the groups'. Memory and time then follow the pairs within the gate. Where several
    pairings are equally good (objects at the same distance from two ground-truth objects),
    the two ways can pick different ones; below the bound, the choice is the one table's."""
    a, b = _centres(objects), _centres(gt)
    if not len(a) or not len(b):
        return []
    from scipy.optimize import linear_sum_assignment  # here: map.png reads ground truth too

    if len(a) * len(b) <= DENSE_CELLS:
        C = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(np.where(gate >= C, C, 1e6))
        return [
            (int(r), int(c), float(C[r, c]))
            for r, c in zip(rows, cols, strict=True)
            if C[r, c] <= gate
        ]
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    ij, d = _within(a, b, gate)
    if not len(d):
        return []
    n = len(objects)
    links = coo_matrix((np.ones(len(d)), (ij[:, 0], n + ij[:, 1])), shape=(n + len(gt),) * 2)
    _, group = connected_components(links, directed=False)
    order = np.argsort(group[ij[:, 0]], kind="stable")
    ij, d = ij[order], d[order]
    starts = np.flatnonzero(np.diff(group[ij[:, 0]], prepend=-1))
    out = []
    for pairs, dist in zip(np.split(ij, starts[1:]), np.split(d, starts[1:]), strict=True):
        rows, r_at = np.unique(pairs[:, 0], return_inverse=True)
        cols, c_at = np.unique(pairs[:, 1], return_inverse=True)
        cost = np.full((len(rows), len(cols)), 1e6)  # no pair: never a match
        cost[r_at, c_at] = dist
        for i, j in zip(*linear_sum_assignment(cost), strict=True):
            if cost[i, j] <= gate:
                out.append((int(rows[i]), int(cols[j]), float(cost[i, j])))
    return sorted(out)


def _nearest(points: np.ndarray, to: np.ndarray) -> list[tuple[int, float]]:
    """For each point, the index of the nearest of `to` (the lowest index among equally near
    ones) and its distance."""
    from scipy.spatial import cKDTree

    tree = cKDTree(to)
    k = min(2, len(to))
    d, i = tree.query(points, k=k)
    d, i = d.reshape(len(points), k), i.reshape(len(points), k)
    # A clear nearest (the second is farther by more than the tree's rounding): that one.
    # Otherwise every one about as near, measured as everywhere else here.
    clear = d[:, -1] > d[:, 0] * (1 + 1e-9) + 1e-12 if k == 2 else np.ones(len(points), bool)
    best = i[:, 0].copy()
    for r in np.flatnonzero(~clear):
        idx = np.array(tree.query_ball_point(points[r], d[r, 0] * (1 + 1e-9) + 1e-12), dtype=int)
        dist = _distances(points[r][None], to[idx])
        best[r] = idx[dist == dist.min()].min()
    return list(zip(best.tolist(), _distances(points, to[best]).tolist(), strict=True))


def pair_quality(o: MapEntry, g: GtEntry) -> tuple[float, float, float]:
    """BenchBot's (overall, spatial, label) quality of one pair."""
    spatial = float(iou_3d(o.aabb, g.aabb))
    label = float(o.label_probs.get(g.class_name, 0.0))
    return float(np.sqrt(spatial * label)), spatial, label


# Pairs scored per numpy pass in omq's quality table: bounds its temporaries (a few
# float64 arrays of this many elements, times 3) whatever the map and ground-truth sizes.
_CHUNK_PAIRS = 1 << 18


def _boxes(entries) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(min corners, max corners, volumes) of entries' boxes, the volume multiplied axis by
    axis in iou_3d's order so the table below repeats its arithmetic bit for bit."""
    lo = np.array([e.aabb[0] for e in entries], dtype=float).reshape(-1, 3)
    hi = np.array([e.aabb[1] for e in entries], dtype=float).reshape(-1, 3)
    side = hi - lo
    return lo, hi, side[:, 0] * side[:, 1] * side[:, 2]


def _positive_quality(
    objects: list[MapEntry], gt: list[GtEntry]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(gt index, object index, float32 cost 1 - quality) of every pair of positive quality.

    iou_3d and pair_quality vectorised over a block of ground-truth rows at a time: only the
    pairs that can be matched with quality > 0 are kept, so memory follows the overlaps, not
    the product of the two sizes. The cost is rounded to float32 as BenchBot's table is.
    """
    olo, ohi, ovol = _boxes(objects)
    glo, ghi, gvol = _boxes(gt)
    names = sorted({g.class_name for g in gt})
    column = {k: i for i, k in enumerate(names)}
    # p(gt class) of every object as a sparse (objects x gt classes) table: a dict lookup per
    # stored probability, not per pair
    at: list[int] = []
    of: list[int] = []
    value: list[float] = []
    for r, o in enumerate(objects):
        for k, v in o.label_probs.items():
            if k in column and v:
                at.append(r)
                of.append(column[k])
                value.append(v)
    from scipy.sparse import csc_matrix

    probs = csc_matrix(
        (np.array(value, float), (np.array(at, int), np.array(of, int))),
        shape=(len(objects), len(names)),
    )
    gcol = np.array([column[g.class_name] for g in gt])
    found: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    step = max(1, _CHUNK_PAIRS // max(1, len(objects)))
    for c0 in range(0, len(gt), step):
        c1 = min(len(gt), c0 + step)
        edge = np.minimum(ohi[None], ghi[c0:c1, None]) - np.maximum(olo[None], glo[c0:c1, None])
        c, r = np.nonzero((edge > 0).all(axis=2))
        if not len(c):
            continue
        e = edge[c, r]
        inter = e[:, 0] * e[:, 1] * e[:, 2]
        spatial = inter / (ovol[r] + gvol[c0 + c] - inter)
        label = np.asarray(probs[:, gcol[c0:c1]].toarray().T[c, r]).ravel()
        cost = (1.0 - np.sqrt(spatial * label)).astype(np.float32)
        keep = cost < 1.0  # quality 1 - float32 cost > 0
        found.append((c[keep] + c0, r[keep], cost[keep]))
    if not found:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0, np.float32)
    return tuple(np.concatenate(a) for a in zip(*found, strict=True))  # type: ignore[return-value]


def omq(objects: list[MapEntry], gt: list[GtEntry]) -> dict:
    """BenchBot's object map quality of one map, with the counts and averages it reports.

    BenchBot pads its (ground truth x map) table to a square with zero-quality pairs; every
    pairing of zero quality leaves the assignment's value alone, so the Hungarian runs on
    the rectangle of ground-truth and map objects that have some pair of positive quality,
    and the objects outside any positive pair are the false negatives and false positives.
    """
    fp_cost_of = [max((v for k, v in o.label_probs.items() if k != "background"), default=0.0)
                  for o in objects]  # fmt: skip
    pairs: dict[int, tuple[int, float]] = {}  # gt index -> (object index, quality)
    total = tot_spatial = tot_label = 0.0
    cs, rs, costs = _positive_quality(objects, gt) if objects and gt else ([], [], [])
    if len(cs):
        from scipy.optimize import linear_sum_assignment

        grows, ocols = np.unique(cs), np.unique(rs)
        cost = np.ones((len(grows), len(ocols)), np.float32)
        cost[np.searchsorted(grows, cs), np.searchsorted(ocols, rs)] = costs
        rows, cols = linear_sum_assignment(cost)
        # in ground-truth order, the order BenchBot sums in
        for i, j in sorted(zip(rows.tolist(), cols.tolist(), strict=True)):
            q = 1.0 - float(cost[i, j])
            if q <= 0:
                continue
            c, r = int(grows[i]), int(ocols[j])
            _, spatial, label = pair_quality(objects[r], gt[c])
            total += q
            tot_spatial += spatial
            tot_label += label
            pairs[c] = (r, q)
    tp, fn = len(pairs), len(gt) - len(pairs)
    matched = {r for r, _ in pairs.values()}
    grouped = _in_groups(objects, gt, matched, cs, rs, costs)
    # fsum: the false positives' order is the assignment's, which ties leave open
    fp_cost = math.fsum(
        v for r, v in enumerate(fp_cost_of) if r not in matched and r not in grouped
    )
    denom = tp + fn + fp_cost
    return {
        "omq": total / denom if denom > 0 else 0.0,
        "tp": tp,
        "fp": len(objects) - tp - len(grouped),
        "fn": fn,
        "fp_cost": fp_cost,
        "avg_pairwise": total / tp if tp else 0.0,
        "avg_spatial": float(tot_spatial / tp) if tp else 0.0,
        "avg_label": float(tot_label / tp) if tp else 0.0,
        "pairs": pairs,
    }


def _in_groups(objects, gt, matched: set[int], cs, rs, costs) -> set[int]:
    """The unassigned objects BenchBot's `isgroup` rule keeps from being false positives: the
    ground-truth object of best positive quality (the first of equals) is a group, of the
    object's top class (background aside), and holds at least half of the object's box."""
    if not any(g.group for g in gt):
        return set()
    best: dict[int, tuple[float, int]] = {}  # object -> (lowest cost, its gt index)
    for c, r, cost in zip(
        np.asarray(cs).tolist(), np.asarray(rs).tolist(), np.asarray(costs).tolist(), strict=True
    ):
        if r not in matched and (r not in best or (cost, c) < best[r]):
            best[r] = (cost, c)
    out = set()
    for r, (_, c) in best.items():
        g, o = gt[c], objects[r]
        probs = {k: v for k, v in o.label_probs.items() if k != "background"}
        top = max(probs, key=probs.__getitem__) if probs else None
        if g.group and top == g.class_name and _inside_share(o.aabb, g.aabb) >= 0.5:
            out.add(r)
    return out


def _inside_share(box: np.ndarray, container: np.ndarray) -> float:
    """The share of `box`'s volume inside `container` (both (2, 3) min/max corners)."""
    lo = np.maximum(box[0], container[0])
    hi = np.minimum(box[1], container[1])
    inter = float(np.prod(np.clip(hi - lo, 0.0, None)))
    vol = float(np.prod(box[1] - box[0]))
    return inter / vol if vol > 0 else 0.0


def _split_difficult(
    objects: list[MapEntry], gt: list[GtEntry], matcher
) -> tuple[list[int], list[int], list[tuple[int, int]]]:
    """Indices of the objects and ground truth that stay in the evaluation, and the
    (object, difficult gt) pairs that leave it."""
    easy = [i for i, g in enumerate(gt) if not g.difficult]
    hard = [i for i, g in enumerate(gt) if g.difficult]
    if not hard:
        return list(range(len(objects))), easy, []
    used = {r for r, _ in matcher(objects, [gt[i] for i in easy])}
    rest = [r for r in range(len(objects)) if r not in used]
    ignored = [
        (rest[r], hard[c]) for r, c in matcher([objects[r] for r in rest], [gt[i] for i in hard])
    ]
    gone = {r for r, _ in ignored}
    return [r for r in range(len(objects)) if r not in gone], easy, ignored


def _class_matches(objects: list[MapEntry], gt: list[GtEntry], gate: float) -> int:
    """How many ground-truth objects a map object of their own class matches, class by class
    (centre distance within the gate): the true positives of class-aware F1. Matching within
    each class, not counting the right-class pairs of the class-blind matching, keeps a nearer
    object of another class from hiding a right one."""
    total = 0
    for name in sorted({g.class_name for g in gt}):
        mine = [o for o in objects if o.class_name == name]
        theirs = [g for g in gt if g.class_name == name]
        if mine:
            total += len(match_by_distance(mine, theirs, gate))
    return total


def evaluate(
    objects: list[MapEntry], gt: list[GtEntry], gate: float = 0.5, count_difficult: bool = False
) -> dict:
    """Every figure `objtrack eval` prints, and a row per ground-truth object and per false positive."""
    if count_difficult:
        gt = [dataclasses.replace(g, difficult=False) for g in gt]

    def by_distance(objs, gts):
        return [(r, c) for r, c, _ in match_by_distance(objs, gts, gate)]

    def by_quality(objs, gts):
        res = omq(objs, gts)
        return [(r, c) for c, (r, _) in res["pairs"].items()]

    # --- detection metrics, by centre distance
    keep, easy, ignored = _split_difficult(objects, gt, by_distance)
    objs = [objects[i] for i in keep]
    gts = [gt[i] for i in easy]
    matches = [(keep[r], easy[c], d) for r, c, d in match_by_distance(objs, gts, gate)]
    n, m, tp = len(objs), len(gts), len(matches)
    precision = tp / n if n else 0.0
    recall = tp / m if m else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    correct = sum(objects[r].class_name == gt[c].class_name for r, c, _ in matches)
    by_class = _class_matches(objs, gts, gate)
    cp = by_class / n if n else 0.0
    cr = by_class / m if m else 0.0
    matched_obj = {r for r, _, _ in matches}
    ignored_obj = {r for r, _ in ignored}
    centres, gt_centres = _centres(objects), _centres(gt)
    unmatched = [r for r in range(len(objects)) if r not in matched_obj and r not in ignored_obj]
    nearest = _nearest(centres[unmatched], gt_centres) if gt and unmatched else []
    # A false positive within the gate of a matched ground-truth object duplicates it (the
    # nearest such; ties: the first in `matches`).
    hit = [c for _, c, _ in matches]
    dup_of: dict[int, int] = {}  # false positive -> position in `hit`
    if unmatched and hit:
        near_hit, d = _within(centres[unmatched], gt_centres[hit], gate)
        for (k, h), _ in sorted(
            zip(near_hit.tolist(), d.tolist(), strict=True), key=lambda p: (p[0][0], p[1], p[0][1])
        ):
            dup_of.setdefault(k, h)  # by distance, then by position
    fps = []
    for k, r in enumerate(unmatched):
        near, dist = nearest[k] if nearest else (None, None)
        fps.append(
            {
                "object_id": objects[r].object_id,
                "class": objects[r].class_name,
                "nearest_gt": gt[near].id if near is not None else None,
                "distance": round(dist, 4) if dist is not None else None,
                "duplicate_of": gt[hit[dup_of[k]]].id if k in dup_of else None,
            }
        )
    duplicates = sum(f["duplicate_of"] is not None for f in fps)

    # --- OMQ, BenchBot's matching
    keep_q, easy_q, ignored_q = _split_difficult(objects, gt, by_quality)
    q = omq([objects[i] for i in keep_q], [gt[i] for i in easy_q])
    omq_pair = {easy_q[c]: (keep_q[r], v) for c, (r, v) in q["pairs"].items()}

    per_gt = []
    by_gt = {c: (r, d) for r, c, d in matches}
    by_gt.update({c: (r, None) for r, c in ignored})
    for c, g in enumerate(gt):
        r, d = by_gt.get(c, (None, None))
        if d is None and r is not None:
            d = float(_distances(centres[r : r + 1], gt_centres[c : c + 1])[0])
        qr, qv = omq_pair.get(c, (None, 0.0))
        per_gt.append(
            {
                "gt_id": g.id,
                "gt_class": g.class_name,
                "difficult": g.difficult,
                "object_id": objects[r].object_id if r is not None else None,
                "map_index": r,
                "map_class": objects[r].class_name if r is not None else None,
                "distance": round(d, 4) if d is not None else None,
                "iou": round(float(iou_3d(objects[r].aabb, g.aabb)), 4) if r is not None else None,
                "omq_object_id": objects[qr].object_id if qr is not None else None,
                "quality": round(qv, 4),
            }
        )
    return {
        "objects": n,
        "ground_truth": m,
        "matched": tp,
        "difficult_ground_truth": len(gt) - len(easy),
        "matched_difficult": len(ignored),
        "precision": round(precision, 4),
        "recall": round(recall, 4),
        "f1": round(f1, 4),
        "class_accuracy": round(correct / tp, 4) if tp else 0.0,
        "class_f1": round(2 * cp * cr / (cp + cr), 4) if cp + cr else 0.0,
        "duplicates": duplicates,
        "label_flips": int(sum(objects[i].flips for i in keep)),
        "omq": round(q["omq"], 4),
        "omq_detail": {
            k: round(v, 4) if isinstance(v, float) else v for k, v in q.items() if k != "pairs"
        }
        | {"ignored_as_difficult": len(ignored_q)},
        "gate_m": gate,
        "per_object": per_gt,
        "false_positives": fps,
    }


def self_duplicates(objects: list[MapEntry], gate: float) -> int:
    """Pairs of map objects within the gate of each other (what can be known without ground truth)."""
    if len(objects) < 2:
        return 0
    from scipy.spatial import cKDTree

    P = _centres(objects)
    # The tree compares squared distances with its own rounding: ask it for a slightly wider
    # radius and decide each candidate pair with the centre distance as the matching uses it.
    ij = cKDTree(P).query_pairs(gate * (1 + 1e-9), output_type="ndarray")
    if not len(ij):
        return 0
    return int((gate >= _distances(P[ij[:, 0]], P[ij[:, 1]])).sum())
