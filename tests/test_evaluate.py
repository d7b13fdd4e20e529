"""`objtrack eval`'s figures on hand-built maps whose answers are worked out by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SHARED, fails, need

from objtrack_cli.core.evaluate import GtEntry, MapEntry, evaluate, omq
from objtrack_cli.evaluation import load_gt, load_map

UNIT = np.array([[0.0, 0, 0], [1.0, 1, 1]])


def _entry(lo, hi, probs, oid=None):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    label = max(probs, key=probs.get)
    return MapEntry((lo + hi) / 2, label, np.stack([lo, hi]), probs, object_id=oid)


def test_omq_pairs_by_quality_as_benchbot_does():
    """A chair; object 1 sits at its centre but is tiny (3D IoU 0.008), object 2 is half
    shifted (IoU 1/3) with p(chair) 0.75. Centre distance pairs the chair with object 1;
    BenchBot's Hungarian on 1 - sqrt(IoU * p) pairs it with object 2:
    q = sqrt(1/3 * 0.75) = 0.5, object 1 is a false positive costing 1.0, so
    OMQ = 0.5 / (1 TP + 0 FN + 1.0) = 0.25 (pairing by distance would give 0.051)."""
    gt = [GtEntry("chair_1", "chair", UNIT.copy())]
    m1 = _entry([0.4] * 3, [0.6] * 3, {"chair": 1.0}, 1)
    m2 = _entry([0.5, 0, 0], [1.5, 1, 1], {"chair": 0.75, "couch": 0.2}, 2)
    res = omq([m1, m2], gt)
    assert res["omq"] == pytest.approx(0.25, abs=1e-6)
    assert (res["tp"], res["fp"], res["fn"]) == (1, 1, 0)
    assert res["fp_cost"] == pytest.approx(1.0)
    m = evaluate([m1, m2], gt)
    assert m["omq"] == pytest.approx(0.25, abs=1e-4)
    row = m["per_object"][0]
    assert row["object_id"] == 1 and row["omq_object_id"] == 2 and row["quality"] == 0.5
    # detection metrics pair by centre distance: object 2 is a duplicate of the chair
    assert m["matched"] == 1 and m["duplicates"] == 1 and m["precision"] == 0.5
    assert m["false_positives"] == [
        {
            "object_id": 2,
            "class": "chair",
            "nearest_gt": "chair_1",
            "distance": 0.5,
            "duplicate_of": "chair_1",
        }
    ]


def test_omq_background_is_not_a_false_positive_cost():
    """BenchBot ignores the trailing background class when costing a false positive."""
    gt = [GtEntry(1, "tv", UNIT + 5)]
    fp = _entry([0, 0, 0], [1, 1, 1], {"cup": 0.3, "background": 0.7})
    res = omq([fp], gt)
    assert res["fp_cost"] == pytest.approx(0.3) and res["omq"] == 0.0 and res["fn"] == 1


SHELF = np.array([[-0.5, -0.15, 0.35], [0.5, 0.15, 0.65]])  # a 1 m shelf of books


@pytest.mark.parametrize(
    "group, probs, box, counts",
    [
        # BenchBot's isgroup rule: the second book inside the group is no false positive
        (True, {"book": 0.9}, ([0.02, -0.15, 0.35], [0.47, 0.15, 0.65]), (1, 0, 0.0)),
        (False, {"book": 0.9}, ([0.02, -0.15, 0.35], [0.47, 0.15, 0.65]), (1, 1, 0.9)),
        # its top class is not the group's (background aside)
        (True, {"cup": 0.5, "book": 0.4}, ([0.02, -0.15, 0.35], [0.47, 0.15, 0.65]), (1, 1, 0.5)),
        # less than half of it inside the group's box
        (True, {"book": 0.9}, ([0.3, -0.15, 0.35], [1.1, 0.15, 0.65]), (1, 1, 0.9)),
    ],
)
def test_omq_group_rule_as_benchbot(group, probs, box, counts):
    """Two books on a shelf annotated as one `isgroup` object: one pairs with it, the other
    is forgiven only when it is of the group's class and at least half inside it."""
    gt = [GtEntry("books", "book", SHELF.copy(), group=group)]
    first = _entry([-0.47, -0.15, 0.35], [-0.02, 0.15, 0.65], {"book": 0.9}, 1)
    second = _entry(*box, probs, 2)
    res = omq([first, second], gt)
    assert (res["tp"], res["fp"], res["fp_cost"]) == pytest.approx(counts)
    if counts[1] == 0:
        assert res["omq"] == pytest.approx(np.sqrt(0.45 * 0.9), abs=1e-6)


def test_eval_reads_isgroup_and_says_when_classes_are_of_another_label_set(tmp_path):
    """BenchBot ground truth with `isgroup` read from the file; matched COCO names that the
    ground truth never uses ('dining table' against 'table') are noted."""
    from typer.testing import CliRunner

    from objtrack_cli.cli import app

    gt = {
        "class_list": ["table", "book", "background"],
        "objects": [
            {"class_id": 1, "centroid": [0, 0, 0.5], "extent": [1, 0.3, 0.3], "isgroup": True},
            {"class_id": 0, "centroid": [3, 0, 0.4], "extent": [1.5, 0.8, 0.8]},
        ],
    }
    ours = {
        "class_list": ["book", "dining table", "background"],
        "objects": [
            {"centroid": [-0.25, 0, 0.5], "extent": [0.45, 0.3, 0.3], "label_probs": [0.9, 0, 0.1]},
            {"centroid": [0.25, 0, 0.5], "extent": [0.45, 0.3, 0.3], "label_probs": [0.9, 0, 0.1]},
            {"centroid": [3, 0, 0.4], "extent": [1.5, 0.8, 0.8], "label_probs": [0, 0.8, 0.2]},
        ],
    }
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "map.json").write_text(json.dumps(ours))
    res = CliRunner().invoke(
        app, ["eval", str(tmp_path / "map.json"), "--gt", str(tmp_path / "gt.json"), "--json"]
    )
    assert res.exit_code == 0, res.output
    m = json.loads(res.stdout)
    # the second book is forgiven; the dining table, of a class the table is not, is the FP
    assert m["omq_detail"]["fp"] == 1 and m["omq_detail"]["fp_cost"] == pytest.approx(0.8)
    assert "'dining table' (1)" in m["note"] and "label sets" in m["note"]


def test_difficult_objects_are_dont_care():
    """A map object on a difficult object is neither a hit nor a false positive; a difficult
    object left unmatched is not a miss. With count_difficult they count like the others."""
    gt = [
        GtEntry("a", "chair", UNIT.copy()),
        GtEntry("b", "tv", UNIT + 3, difficult=True),
        GtEntry("c", "cup", UNIT + 6, difficult=True),
    ]
    objs = [_entry(*UNIT, {"chair": 1.0}, 1), _entry(*(UNIT + 3), {"tv": 1.0}, 2)]
    m = evaluate(objs, gt)
    assert (m["objects"], m["ground_truth"], m["matched"], m["matched_difficult"]) == (1, 1, 1, 1)
    assert m["precision"] == 1 and m["recall"] == 1 and m["omq"] == pytest.approx(1)
    assert m["false_positives"] == []
    m = evaluate(objs, gt, count_difficult=True)
    assert (m["objects"], m["ground_truth"], m["matched"]) == (2, 3, 2)
    assert m["recall"] == pytest.approx(2 / 3, abs=1e-4)
    assert m["omq"] == pytest.approx(2 / 3, abs=1e-4)


def test_gt_spellings_and_string_ids(tmp_path):
    """BenchBot-style ground truth: `center` or `centroid`, string ids, class_id into class_list."""
    p = tmp_path / "gt.json"
    p.write_text(
        json.dumps(
            {
                "class_list": ["chair", "tv"],
                "objects": [
                    {"id": "chair_1", "class": "chair", "center": [0.5] * 3, "extent": [1, 1, 1]},
                    {"id": "tv_1", "class_id": 1, "centroid": [3.5] * 3, "extent": [1, 1, 1]},
                    {"class": "cup", "aabb": [[6, 6, 6], [7, 7, 7]], "difficult": True},
                ],
            }
        )
    )
    gt = load_gt(p)
    assert [(g.id, g.class_name, g.difficult) for g in gt] == [
        ("chair_1", "chair", False),
        ("tv_1", "tv", False),
        (3, "cup", True),
    ]
    assert np.allclose(gt[1].aabb, [[3, 3, 3], [4, 4, 4]])


@pytest.mark.parametrize(
    "content, words",
    [
        ("[1, 2]", "'objects'"),
        ('{"objects": [{"id": 1, "class": "chair"}]}', "centroid"),
        ('{"objects": [{"id": 1, "center": [0, 0, 0], "extent": [1, 1, 1]}]}', "no class"),
        ('{"objects": [{"class": "x", "center": [0, 0], "extent": [1, 1, 1]}]}', "3 finite"),
        ('{"objects": [{"class": "x", "center": [0, 0, "a"], "extent": [1, 1, 1]}]}', "numbers"),
        ('{"objects": [{"class": "x", "center": [0, 0, 0], "extent": [1, -1, 1]}]}', "negative"),
        ('{"objects": []}', "no objects"),
        ("{", "invalid JSON"),
    ],
)
def test_bad_gt_is_one_line(tmp_path, content, words):
    gt = tmp_path / "gt.json"
    gt.write_text(content)
    objects = tmp_path / "objects.json"
    objects.write_text('{"objects": []}')
    fails(["eval", objects, "--gt", gt], 2, words)


def test_legacy_objects_json_still_loads(tmp_path):
    """objects.json of an objtrack before 3D boxes: a w x w x h box at the position."""
    p = tmp_path / "objects.json"
    p.write_text(
        json.dumps(
            {
                "objects": [
                    {
                        "id": 4,
                        "class": "cup",
                        "position": [1, 2, 3],
                        "size": [0.2, 0.4],
                        "class_history": {"cup": 3, "bowl": 1},
                        "s_poc": 0.9,
                    }
                ]
            }
        )
    )
    (e,) = load_map(p)
    assert np.allclose(e.aabb, [[0.9, 1.9, 2.8], [1.1, 2.1, 3.2]])
    assert e.label_probs == {"cup": 0.9, "bowl": 0.25} and e.object_id == 4


def test_real_gt_file_loads():
    gt = load_gt(need(SHARED / "data" / "tum_fr1_rpy" / "gt_objects.json"))
    assert len(gt) == 16 and sum(g.difficult for g in gt) == 6
    assert gt[0].id == "tv_1" and np.allclose(gt[0].center, [0.492, 0.891, 1.085])


def test_eval_notes_a_map_and_ground_truth_in_frames_of_other_names(tmp_path):
    from typer.testing import CliRunner

    from objtrack_cli.cli import app

    gt = {"world_frame": "map", "objects": [{"class": "cup", "aabb": [[0, 0, 0], [1, 1, 1]]}]}
    ours = {
        "world_frame": "odom",
        "objects": [{"id": 1, "class": "cup", "position": [0.5, 0.5, 0.5], "size": [1, 1]}],
    }
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "objects.json").write_text(json.dumps(ours))
    res = CliRunner().invoke(app, ["eval", str(tmp_path), "--gt", str(tmp_path / "gt.json")])
    assert res.exit_code == 0, res.output
    assert "frame 'odom', the ground truth in 'map'" in " ".join(res.output.split())


def _dense_matching(objects, gt, gate):
    """The reference: one Hungarian assignment on the full table of centre distances."""
    from scipy.optimize import linear_sum_assignment

    a = np.array([o.center for o in objects])
    b = np.array([g.center for g in gt])
    C = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(np.where(gate >= C, C, 1e6))
    return [
        (int(r), int(c), float(C[r, c])) for r, c in zip(rows, cols, strict=True) if C[r, c] <= gate
    ]


@pytest.mark.parametrize("layout", ["uniform", "lattice"])
@pytest.mark.parametrize("seed", range(30))
def test_matching_is_the_full_tables_hungarian(monkeypatch, seed, layout):
    """The centre-distance matching, the false positives' nearest ground truth and their
    duplicates agree with one Hungarian assignment on the full table of distances and with
    that table's argmin, ties included (lattice points, objects at the same place). Above
    DENSE_CELLS the matching solves each group linked by pairs within the gate on its own:
    on points in general position (no ties) that gives the same pairs (forced here)."""
    from objtrack_cli.core import evaluate as ev

    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 60)), int(rng.integers(1, 60))
    side = float(rng.uniform(0.5, 6.0))  # from everything linked to mostly isolated pairs

    def points(k):
        if layout == "uniform":
            return rng.uniform(0, side, (k, 3))
        return rng.integers(0, 4, (k, 3)) * 0.25  # a lattice: many equal distances

    def box(c):
        return np.stack([c - 0.1, c + 0.1])

    gt = [GtEntry(i, "cup", box(c)) for i, c in enumerate(points(m))]
    objects = [MapEntry(c, "cup", box(c), {"cup": 0.9}) for c in points(n)]
    reference = _dense_matching(objects, gt, 0.5)
    assert ev.match_by_distance(objects, gt, 0.5) == reference
    if layout == "uniform":
        monkeypatch.setattr(ev, "DENSE_CELLS", 0)
        assert ev.match_by_distance(objects, gt, 0.5) == reference
        monkeypatch.undo()
    res = evaluate(objects, gt, 0.5)
    a = np.array([o.center for o in objects])
    b = np.array([g.center for g in gt])
    D = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    matched = [c for _, c, _ in reference]
    fps = [r for r in range(n) if r not in {r for r, _, _ in reference}]
    assert [f["nearest_gt"] for f in res["false_positives"]] == [int(np.argmin(D[r])) for r in fps]
    assert [f["distance"] for f in res["false_positives"]] == [
        round(float(D[r].min()), 4) for r in fps
    ]
    dups = []
    for r in fps:
        near = [c for c in matched if D[r, c] <= 0.5]
        dups.append(min(near, key=lambda c: D[r, c]) if near else None)
    assert [f["duplicate_of"] for f in res["false_positives"]] == dups


def test_class_aware_f1_matches_within_each_class():
    """One chair; a chair 0.30 m from it and a table 0.05 m from it. The class-blind matching
    pairs the chair with the nearer table (class accuracy 0); class-aware F1 matches the chair
    with the chair (1 of 2 objects, 1 of 1 ground truth: 2/3), where counting the right-class
    pairs of the class-blind matching gave 0."""
    gt = [GtEntry("chair_1", "chair", UNIT.copy())]
    chair = _entry([0.3, 0, 0], [1.3, 1, 1], {"chair": 0.9}, 1)
    table = _entry([0.05, 0, 0], [1.05, 1, 1], {"dining table": 0.9}, 2)
    m = evaluate([chair, table], gt)
    assert m["per_object"][0]["object_id"] == 2 and m["class_accuracy"] == 0.0
    assert m["class_f1"] == pytest.approx(2 / 3, abs=1e-4)
    assert evaluate([chair], gt)["class_f1"] == 1.0


def test_a_map_or_a_doubled_list_as_ground_truth_is_refused(tmp_path):
    """`eval OUT --gt OUT/objects.json` scored 1.000 everywhere, and ground truth with every
    object listed twice (a file concatenated to itself) halved recall without a word."""
    from conftest import ROOT, fails

    out = tmp_path / "out"
    sample = ROOT / "sample_data" / "room_loop"
    fails(["run", sample, "-o", out, "-q", "--no-plot"], 0)
    fails(["eval", out, "--gt", out / "objects.json"], 2, "objtrack map", "not ground truth")
    one = {"id": "cup_1", "class": "cup", "aabb": [[0, 0, 0], [1, 1, 1]]}
    (tmp_path / "gt.json").write_text(json.dumps({"objects": [one, one]}))
    fails(["eval", out, "--gt", tmp_path / "gt.json"], 2, "appear more than once", "cup_1")


def test_ground_truth_where_only_some_objects_have_an_id_loads(tmp_path):
    """An object without an id is numbered by its place; that number meeting another object's
    explicit id is no duplicate (the file was refused)."""
    gt = {
        "objects": [
            {"id": 2, "class": "chair", "aabb": [[0, 0, 0], [1, 1, 1]]},
            {"class": "table", "aabb": [[3, 0, 0], [4, 1, 1]]},
        ]
    }
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    assert [g.class_name for g in load_gt(tmp_path / "gt.json")] == ["chair", "table"]
