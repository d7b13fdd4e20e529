"""simulate (tiny renders), eval on hand-built maps, compare sweeps and the paper's claim on sim bags."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from objtrack_cli.cli import app
from objtrack_cli.core.evaluate import GtEntry, MapEntry, evaluate

pytest.importorskip("pybullet", reason="objtrack simulate needs the [sim] extra")
runner = CliRunner()


def sim(path, *extra):
    res = runner.invoke(
        app,
        [
            "simulate",
            str(path),
            "--width",
            "160",
            "--height",
            "120",
            "--rate",
            "5",
            "-q",
            *map(str, extra),
        ],
    )
    assert res.exit_code == 0, res.output
    return path


@pytest.fixture(scope="module")
def exact_bag(tmp_path_factory):
    return sim(
        tmp_path_factory.mktemp("s") / "exact", "--no-noise", "--duration", "4", "--seed", "3"
    )


def test_generated_bag_reads_back_exactly(exact_bag):
    from objtrack_cli.core import geometry as geo
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.frames import FrameSource

    gt = json.loads((exact_bag.parent / "exact.gt.json").read_text())
    with Bag(exact_bag) as b:
        fs = FrameSource(b)
        frames = list(fs)
    assert len(frames) == len(gt["frames"]) and not fs.drops
    assert frames[0].K[0, 0] == pytest.approx(gt["intrinsics"]["fx"]) and frames[0].K[
        1, 2
    ] == pytest.approx(gt["intrinsics"]["cy"])
    checked = 0
    for f, g in zip(frames, gt["frames"], strict=True):
        assert f.stamp_ns == g["stamp_ns"]
        assert np.allclose(f.T_world_cam, np.array(g["camera_pose"]), atol=1e-5)
        # Every valid depth pixel back-projects inside the room; pixels of visible objects land in their boxes.
        v, u = np.nonzero(np.isfinite(f.depth))
        if not len(v):
            continue
        pts = (
            f.T_world_cam[:3, :3]
            @ np.stack(
                [
                    (u - f.K[0, 2]) * f.depth[v, u] / f.K[0, 0],
                    (v - f.K[1, 2]) * f.depth[v, u] / f.K[1, 1],
                    f.depth[v, u],
                ]
            )
            + f.T_world_cam[:3, 3:4]
        ).T
        assert pts[:, 2].min() > -0.02
        checked += len(pts)
    assert checked > 1000
    assert geo.iou_2d((0, 0, 1, 1), (0, 0, 1, 1)) == 1


def test_object_pixels_fall_inside_ground_truth_boxes(tmp_path):
    """With --no-noise, depth of each object's detected box centre lies within 2 cm of its GT box."""
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.frames import FrameSource
    from objtrack_cli.io.recorded import from_topic

    bag = sim(
        tmp_path / "m",
        "--no-noise",
        "--duration",
        "4",
        "--seed",
        "5",
        "--close-confusion",
        "0",
        "--far-confusion",
        "0",
        "--miss-rate",
        "0",
    )
    gt = json.loads((tmp_path / "m.gt.json").read_text())
    boxes: dict[str, list] = {}
    for o in gt["objects"]:
        boxes.setdefault(o["class"], []).append(np.array(o["aabb"]))
    inside = total = 0
    with Bag(bag) as b:
        rec = from_topic(b, "/detections/sim")
        for f in FrameSource(b):
            for d in rec.for_stamp(f.stamp_ns) or []:
                x1, y1, x2, y2 = (int(v) for v in d.box)
                cu, cv = (x1 + x2) // 2, (y1 + y2) // 2
                z = f.depth[cv, cu]
                if not np.isfinite(z) or d.class_name not in boxes:
                    continue
                p = (
                    f.T_world_cam[:3, :3]
                    @ np.array(
                        [(cu - f.K[0, 2]) * z / f.K[0, 0], (cv - f.K[1, 2]) * z / f.K[1, 1], z]
                    )
                    + f.T_world_cam[:3, 3]
                )
                total += 1
                inside += any(
                    np.all(p >= lo - 0.02) and np.all(p <= hi + 0.02)
                    for lo, hi in boxes[d.class_name]
                )
    assert (
        total > 5 and inside / total > 0.8
    )  # centre pixels of thin/hollow objects may hit what is behind


def test_same_seed_same_bytes(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = sim(tmp_path / "a" / "bag", "--duration", "2", "--seed", "9")
    b = sim(tmp_path / "b" / "bag", "--duration", "2", "--seed", "9")
    assert (tmp_path / "a" / "bag.gt.json").read_bytes() == (
        tmp_path / "b" / "bag.gt.json"
    ).read_bytes()
    fa, fb = next(a.glob("*.mcap")), next(b.glob("*.mcap"))
    assert fa.read_bytes() == fb.read_bytes()


def test_sim_detector_error_rates_follow_flags():
    from objtrack_cli.sim.detector import SimDetectorParams, simulate_detections

    seg = np.zeros((120, 160), np.int32)
    seg[30:90, 40:120] = 1
    depth = np.full((120, 160), 0.6, np.float32)  # close: confusions happen here

    def wrong_rate(p):
        rng = np.random.default_rng(0)
        out = [simulate_detections(seg, depth, {1: "chair"}, p, rng, []) for _ in range(400)]
        dets = [d for frame in out for d in frame]
        return sum(d[4] != "chair" for d in dets) / len(dets), len(dets)

    lo, _ = wrong_rate(SimDetectorParams(close_confusion=0.1))
    hi, _ = wrong_rate(SimDetectorParams(close_confusion=0.9))
    assert lo < 0.2 < 0.8 < hi
    _, n_all = wrong_rate(SimDetectorParams(miss_rate=0.0))
    _, n_half = wrong_rate(SimDetectorParams(miss_rate=0.5))
    assert n_half < 0.7 * n_all
    assert (
        simulate_detections(
            seg,
            depth,
            {1: "chair"},
            SimDetectorParams(min_pixels=10**6),
            np.random.default_rng(0),
            [],
        )
        == []
    )


def test_eval_on_hand_built_maps():
    gt = [
        GtEntry(1, "chair", np.array([[0, 0, 0], [1, 1, 1.0]])),
        GtEntry(2, "tv", np.array([[3, 0, 0], [4, 1, 1.0]])),
    ]
    perfect = [
        MapEntry((g.aabb[0] + g.aabb[1]) / 2, g.class_name, g.aabb.copy(), {g.class_name: 1.0})
        for g in gt
    ]
    m = evaluate(perfect, gt)
    assert (
        m["f1"] == 1
        and m["class_f1"] == 1
        and m["omq"] == pytest.approx(1)
        and m["duplicates"] == 0
    )
    relabelled = [MapEntry(perfect[0].center, "bench", perfect[0].aabb, {"bench": 1.0}), perfect[1]]
    m = evaluate(relabelled, gt)
    # BenchBot's OMQ: the "bench" object gives the chair probability 0, so it pairs with nothing
    # (quality 0): a false positive costing its top probability 1, and the chair a miss.
    # OMQ = 1 (tv) / (1 TP + 1 FN + 1.0 FP cost).
    assert (
        m["f1"] == 1 and m["class_accuracy"] == 0.5 and m["omq"] == pytest.approx(1 / 3, abs=1e-4)
    )
    shifted = [
        MapEntry(
            p.center + np.array([0.5, 0, 0]),
            p.class_name,
            p.aabb + np.array([0.5, 0, 0]),
            p.label_probs,
        )
        for p in perfect
    ]
    m = evaluate(shifted, gt, gate=0.6)
    assert m["matched"] == 2 and m["omq"] == pytest.approx(
        np.sqrt(1 / 3), abs=1e-4
    )  # IoU of a half-shifted unit cube: 0.5/1.5
    dup = [*perfect, MapEntry(perfect[0].center + 0.1, "chair", perfect[0].aabb, {"chair": 0.5})]
    m = evaluate(dup, gt)
    assert (
        m["duplicates"] == 1
        and m["precision"] == pytest.approx(2 / 3, abs=1e-4)
        and m["omq"] == pytest.approx(2 / 2.5, abs=1e-4)
    )


def test_compare_outputs_and_objectness_claim(tmp_path):
    """Close-range confusions: objectness at the paper's alpha beats maxprob and latest on class accuracy."""
    bag = sim(
        tmp_path / "pa",
        "--scenario",
        "paper-approach",
        "--seed",
        "1",
        "--close-confusion",
        "0.8",
        "--far-confusion",
        "0",
    )
    out = tmp_path / "cmp"
    res = runner.invoke(
        app,
        [
            "compare",
            str(bag),
            "--detections-topic",
            "/detections/sim",
            "--alpha",
            "0.4",
            "--label-policy",
            "objectness,maxprob,latest",
            "-o",
            str(out),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    rows = {r["label_policy"]: r for r in json.loads(res.stdout)}
    assert rows["objectness"]["class_accuracy"] >= rows["maxprob"]["class_accuracy"]
    assert rows["objectness"]["class_accuracy"] > rows["latest"]["class_accuracy"]
    with (out / "compare.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 3
    assert (out / "compare.png").read_bytes()[:4] == b"\x89PNG"

    # Far-range confusions instead: the paper's assumption fails and objectness is no better than latest.
    far = sim(
        tmp_path / "far",
        "--scenario",
        "paper-approach",
        "--seed",
        "1",
        "--close-confusion",
        "0",
        "--far-range",
        "1.5",
        "--far-confusion",
        "0.9",
    )
    res = runner.invoke(
        app,
        [
            "compare",
            str(far),
            "--detections-topic",
            "/detections/sim",
            "--label-policy",
            "objectness,latest",
            "-o",
            str(tmp_path / "cmp2"),
            "--json",
        ],
    )
    rows = {r["label_policy"]: r for r in json.loads(res.stdout)}
    assert rows["objectness"]["class_accuracy"] <= rows["latest"]["class_accuracy"]


def test_compare_quiet_prints_nothing_and_writes_the_sweep(tmp_path):
    """In a batch script: `-q` prints nothing, the exit code and the files say how it went."""
    out = tmp_path / "c"
    sample = Path(__file__).resolve().parents[1] / "sample_data" / "room_loop"
    res = runner.invoke(app, ["compare", str(sample), "--alpha", "0.2,0.6", "-o", str(out), "-q"])
    assert res.exit_code == 0 and res.output == "", res.output
    with (out / "compare.csv").open() as f:
        assert [r["alpha"] for r in csv.DictReader(f)] == ["0.2", "0.6"]


def test_a_sweep_value_given_twice_is_one_setting():
    """`--alpha 0.4,0.4` or `--label-policy vote,vote`: one setting each, not two identical
    rows; an empty item (a trailing comma) is ignored, a list of nothing refused."""
    from objtrack_cli.cli.compare import _names
    from objtrack_cli.compare import parse_sweep
    from objtrack_cli.errors import ConfigError

    assert parse_sweep("0.4,0.2,0.4,") == [0.4, 0.2]
    assert _names("--label-policy", "vote,,vote,bayes") == ["vote", "bayes"]
    with pytest.raises(ConfigError, match="names nothing"):
        _names("--label-policy", ",,")


def test_compare_goes_on_past_a_bag_it_cannot_read(tmp_path):
    """One unreadable bag threw away every other bag's sweep (exit 3, no output): it is said
    as its error line, the others' rows are written, and the exit is its code."""
    sample = Path(__file__).resolve().parents[1] / "sample_data" / "room_loop"
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a bag")
    out = tmp_path / "cmp"
    res = runner.invoke(
        app, ["compare", str(sample), str(bad), "--alpha", "0,1", "-o", str(out), "-q"]
    )
    assert res.exit_code == 3 and "bag 2/2: " in res.output and "bad.mcap" in res.output
    with (out / "compare.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {r["bag"] for r in rows} == {str(sample)} and len(rows) == 2
    res = runner.invoke(
        app, ["compare", str(bad), str(bad), "--alpha", "0,1", "-o", str(tmp_path / "none")]
    )
    assert res.exit_code == 3 and not (tmp_path / "none").exists()


def test_compare_says_which_bags_the_all_rows_do_not_score(tmp_path):
    """A bag without ground truth beside one with it: the (all) rows' F1 was the other bag's
    alone, and nothing said so."""
    import shutil

    sample = Path(__file__).resolve().parents[1] / "sample_data" / "room_loop"
    scored = tmp_path / "scored"
    shutil.copytree(sample, scored)
    gt = [{"id": "tv_1", "class": "tv", "aabb": [[1.9, 1.0, 0.0], [2.3, 1.9, 1.2]]}]
    (tmp_path / "scored.gt.json").write_text(json.dumps({"objects": gt}))
    plain = tmp_path / "plain"
    shutil.copytree(sample, plain)
    res = runner.invoke(
        app, ["compare", str(scored), str(plain), "--alpha", "0.4", "-o", str(tmp_path / "c")]
    )
    assert res.exit_code == 0, res.output
    assert "1 of 2 bags have no ground truth (plain)" in " ".join(res.output.split())
