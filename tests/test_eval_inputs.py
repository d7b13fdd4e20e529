"""`objtrack eval` on awkward ground truth (yes/no flags, unusable classes), and its OMQ and
duplicate counts against brute-force references on random small maps."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import fails
from scipy.optimize import linear_sum_assignment

from objtrack_cli.core.evaluate import GtEntry, MapEntry, omq, pair_quality, self_duplicates

MAP = {"objects": [{"id": 1, "class": "cup", "position": [0.5, 0.5, 0.5], "size": [1, 1]}]}


def _eval(tmp_path, gt_objects: list[dict], the_map: dict = MAP, **extra) -> dict:
    """`objtrack eval --json` of a one-cup map against the given ground-truth objects."""
    from typer.testing import CliRunner

    from objtrack_cli.cli import app

    (tmp_path / "objects.json").write_text(json.dumps(the_map))
    (tmp_path / "gt.json").write_text(json.dumps({"objects": gt_objects, **extra}))
    res = CliRunner().invoke(
        app, ["eval", str(tmp_path), "--gt", str(tmp_path / "gt.json"), "--json"]
    )
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def _cup(**kw) -> dict:
    return {"id": "cup_1", "class": "cup", "aabb": [[0, 0, 0], [1, 1, 1]], **kw}


@pytest.mark.parametrize(
    "value, difficult",
    [
        (False, False),
        (True, True),
        (0, False),
        (1, True),
        ("no", False),
        ("No", False),
        ("false", False),
        ("FALSE", False),
        ("0", False),
        ("yes", True),
        ("True", True),
        ("1", True),
        (None, False),
        (0.0, False),  # as pandas and numpy write a 0/1 column
        (1.0, True),
    ],
)
def test_difficult_spellings(tmp_path, value, difficult):
    """`"difficult": "no"` is an ordinary object: the cup is matched and scored."""
    m = _eval(tmp_path, [_cup(difficult=value)])
    assert m["per_object"][0]["difficult"] is difficult
    assert (m["ground_truth"], m["matched"]) == ((0, 0) if difficult else (1, 1))
    assert m["matched_difficult"] == (1 if difficult else 0)


@pytest.mark.parametrize("value", ["maybe", "", 2, -1, 0.5, 2.0, [], {"a": 1}])
def test_unreadable_difficult_is_one_line(tmp_path, value):
    (tmp_path / "objects.json").write_text(json.dumps(MAP))
    (tmp_path / "gt.json").write_text(json.dumps({"objects": [_cup(difficult=value)]}))
    res = fails(["eval", tmp_path, "--gt", tmp_path / "gt.json"], 2, "cup_1", "'difficult'")
    assert repr(value) in " ".join(res.output.split())
    assert len(res.output.strip().splitlines()) == 1, res.output


@pytest.mark.parametrize(
    "obj, extra, words",
    [
        ({"class": 5}, {}, ["'class' must be a non-empty string, got 5"]),
        ({"class": ""}, {}, ["'class' must be a non-empty string, got ''"]),
        ({"label": ["cup"]}, {}, ["'label' must be a non-empty string"]),
        ({"class_id": 1}, {}, ["'class_id' 1 needs a top-level 'class_list'"]),
        ({"class_id": 3}, {"class_list": ["cup", "tv"]}, ["'class_id' 3 is outside", "0 to 1"]),
        ({"class_id": -1}, {"class_list": ["cup"]}, ["'class_id' -1 is outside"]),
        ({"class_id": 0}, {"class_list": []}, ["'class_list', which is empty"]),
        ({"class_id": "1"}, {"class_list": ["cup", "tv"]}, ["must be a whole number, got '1'"]),
        ({"class_id": True}, {"class_list": ["cup", "tv"]}, ["whole number, got True"]),
        ({"class_id": 0}, {"class_list": "cup"}, ["'class_list' must be a list, got str"]),
    ],
)
def test_unusable_class_says_what_is_wrong(tmp_path, obj, extra, words):
    gt = {"objects": [{"id": "g1", "aabb": [[0, 0, 0], [1, 1, 1]], **obj}], **extra}
    (tmp_path / "objects.json").write_text(json.dumps(MAP))
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    res = fails(["eval", tmp_path, "--gt", tmp_path / "gt.json"], 2, "g1", *words)
    assert "no class" not in res.output


def test_class_id_into_class_list_still_works(tmp_path):
    m = _eval(tmp_path, [{"class_id": 1, "aabb": [[0, 0, 0], [1, 1, 1]]}], class_list=["tv", "cup"])
    assert m["per_object"][0]["gt_class"] == "cup" and m["matched"] == 1


def test_missing_class_still_says_so(tmp_path):
    (tmp_path / "objects.json").write_text(json.dumps(MAP))
    (tmp_path / "gt.json").write_text(json.dumps({"objects": [{"aabb": [[0, 0, 0], [1, 1, 1]]}]}))
    fails(["eval", tmp_path, "--gt", tmp_path / "gt.json"], 2, "has no class")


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


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda o: o.update(label_changes="x"), "label_changes must be a number"),
        (lambda o: o.update(label_changes=None), "label_changes must be a number"),
        (lambda o: o.update(s_poc="x"), "s_poc must be a number"),
        (lambda o: o.update(class_history=["cup"]), "class_history must map classes"),
        (lambda o: o.update(class_history={"cup": "x"}), "class_history 'cup' must be"),
        (lambda o: o.update(bbox={"min": [0, 0, 0]}), "bbox has 'min' but no 'max'"),
        (lambda o: o.update(position=[1e308, 0, 0]), "lies beyond"),
    ],
)
def test_odd_fields_of_a_map_are_named_not_internal_errors(tmp_path, change, words):
    """A map's fields are checked as the ground truth's are: exit 2 naming the field (these
    were internal errors: ValueError, TypeError, AttributeError, KeyError, overflow)."""
    obj = dict(MAP["objects"][0])
    change(obj)
    (tmp_path / "objects.json").write_text(json.dumps({"objects": [obj]}))
    (tmp_path / "gt.json").write_text(json.dumps({"objects": [_cup()]}))
    fails(["eval", tmp_path, "--gt", tmp_path / "gt.json"], 2, words)


def test_odd_files_for_eval_are_named_not_internal_errors(tmp_path):
    gt = tmp_path / "gt.json"
    gt.write_text(json.dumps({"objects": [_cup(aabb=[[0, 0, 0], [1e308, 1e308, 1e308]])]}))
    (tmp_path / "objects.json").write_text(json.dumps(MAP))
    fails(["eval", tmp_path, "--gt", gt], 2, "lies beyond")
    bench = tmp_path / "bench.json"
    obj = {"label_probs": [1], "centroid": [0, 0, 0], "extent": [1, 1, 1]}
    bench.write_text(json.dumps({"class_list": 5, "objects": [obj]}))
    fails(["eval", bench, "--gt", gt], 2, "'class_list' must be a list")
    huge = tmp_path / "huge.json"  # beyond Python's 4300-digit limit for int()
    huge.write_text('{"objects": [{"id": 1, "class": "cup", "position": [1' + "0" * 5000 + "]}]}")
    fails(["eval", huge, "--gt", gt], 2, "invalid JSON")


def test_odd_config_files_are_named_not_internal_errors(tmp_path):
    from conftest import ROOT

    sample = ROOT / "sample_data" / "room_loop"
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    fails(["run", sample, "-o", tmp_path / "o", "--config", deep], 2, "invalid TOML")
    digits = tmp_path / "digits.json"
    digits.write_text('{"alpha": 1' + "0" * 5000 + "}")
    fails(["run", sample, "-o", tmp_path / "o", "--config", digits], 2, "invalid JSON")


def test_an_endless_pipe_as_a_text_file_is_refused(tmp_path, monkeypatch):
    """`--config <(yes)`, `--gt <(yes)`: refused past the size a text input may have instead of
    reading until the memory is gone (the cap is lowered here to keep the test small)."""
    import subprocess

    from objtrack_cli.io import labels

    monkeypatch.setattr(labels, "MAX_TEXT_BYTES", 1 << 20)
    yes = subprocess.Popen(["yes", "alpha = 0.5"], stdout=subprocess.PIPE)
    try:
        with pytest.raises(labels.ConfigError, match="more than 1 MiB"):
            labels.read_text(Path(f"/dev/fd/{yes.stdout.fileno()}"), "--config")
    finally:
        yes.kill()
        yes.wait()


def test_a_config_files_bad_value_is_named_with_the_file(tmp_path):
    from conftest import ROOT

    sample = ROOT / "sample_data" / "room_loop"
    for name, text, words in (
        ("up.toml", 'up = "sideways"\n', "up.toml: parameter 'up'"),
        ("table.toml", "map = 5\n", "'map' must be a table of settings"),
        ("table.json", '{"map": []}', "'map' must be a table of settings"),
        ("preset.toml", 'preset = "bogus"\n', "preset.toml: unknown preset 'bogus'"),
    ):
        (tmp_path / name).write_text(text)
        fails(["run", sample, "-o", tmp_path / "o", "--config", tmp_path / name], 2, words)


def test_a_class_name_in_another_unicode_form_is_the_same_class(tmp_path):
    """'cupé' composed in the map, decomposed (NFD, as macOS tools and some annotation
    exporters write it) in the ground truth: it printed the same and scored as a wrong class."""
    import unicodedata

    cafe = "cup\u00e9"
    the_map = {"objects": [{**MAP["objects"][0], "class": cafe}]}
    got = _eval(tmp_path, [_cup(**{"class": unicodedata.normalize("NFD", cafe)})], the_map)
    assert got["class_accuracy"] == 1.0 and got["class_f1"] == 1.0


def test_repeated_ids_are_refused_in_a_map_as_in_ground_truth(tmp_path):
    """Ten map objects with id 5 were accepted (the table named them all '#5'); ids 1 and 1.0
    (or "1") passed the ground truth's check, compared as their repr."""
    cup = {"class": "cup", "position": [0.5, 0.5, 0.5], "size": [1, 1]}
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "objects.json").write_text(json.dumps({"objects": [{**cup, "id": 5}] * 3}))
    (tmp_path / "gt.json").write_text(json.dumps({"objects": [_cup()]}))
    fails(["eval", tmp_path / "m", "--gt", tmp_path / "gt.json"], 2, "appear more than once", "(5)")
    (tmp_path / "gt2.json").write_text(json.dumps({"objects": [_cup(id=1), _cup(id=1.0)]}))
    (tmp_path / "m" / "objects.json").write_text(json.dumps(MAP))
    fails(
        ["eval", tmp_path / "m", "--gt", tmp_path / "gt2.json"], 2, "appear more than once", "(1)"
    )


def test_boxes_without_volume_are_said_to_score_no_omq(tmp_path):
    """Point annotations as boxes: OMQ 0 with no word, though F1 was 1."""
    got = _eval(tmp_path, [_cup(aabb=[[0.5, 0.5, 0.5], [0.5, 0.5, 0.5]])])
    assert got["f1"] == 1.0 and got["omq"] == 0.0 and "no volume" in got["note"]


def test_a_json_without_objects_is_no_map(tmp_path):
    """run.json given as the map scored as an empty map: F1 0, exit 0."""
    (tmp_path / "run.json").write_text(json.dumps({"summary": {}, "parameters": {}}))
    (tmp_path / "gt.json").write_text(json.dumps({"objects": [_cup()]}))
    fails(["eval", tmp_path / "run.json", "--gt", tmp_path / "gt.json"], 2, "no 'objects' list")
