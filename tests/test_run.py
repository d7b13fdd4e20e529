"""`objtrack run` end to end: outputs, their agreement, determinism, the MCAP, failures, the Quick start."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import threading
import time

import pytest
from conftest import ROOT, YOLOX, need, objtrack, objtrack_command, write_tum_bag
from typer.testing import CliRunner

from objtrack_cli.cli import app
from objtrack_cli.pipeline import read_ahead

SAMPLE = ROOT / "sample_data" / "room_loop"
runner = CliRunner()


def run_cli(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_sample_run_outputs_agree_and_are_deterministic(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        res = run_cli("run", SAMPLE, "-o", out, "--quiet", "--format", "benchbot")
        assert res.exit_code == 0, res.output
    for name in ("objects.json", "decisions.jsonl", "benchbot.json", "objtrack.mcap", "map.png"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    objects = json.loads((a / "objects.json").read_text())["objects"]
    rows = [json.loads(line) for line in (a / "decisions.jsonl").read_text().splitlines()]
    ids = {r["object_id"] for r in rows if r.get("object_id")}
    assert objects and {o["id"] for o in objects} <= ids
    run = json.loads((a / "run.json").read_text())
    assert run["parameters"]["preset"] == "robust" and run["summary"]["frames"] > 50
    assert run["inputs"][0]["sha256"] and run["versions"]["rosbags"]
    assert sum(1 for r in rows if r["detection_index"] >= 0) == run["summary"]["detections"]
    bb = json.loads((a / "benchbot.json").read_text())
    assert len(bb["objects"]) == len(objects) and all(
        len(o["label_probs"]) == len(bb["class_list"]) for o in bb["objects"]
    )
    assert (a / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_info_prints_a_note_shared_by_topics_once(tmp_path):
    out = tmp_path / "m"
    assert run_cli("run", SAMPLE, "-o", out, "-q", "--no-plot").exit_code == 0
    res = runner.invoke(app, ["info", str(out / "objtrack.mcap")], terminal_width=200)
    note = "protobuf encoding is not decoded by objtrack"
    assert res.output.count(note) == 1, res.output  # under the table, pointed to by (1)
    assert res.output.count("(1)") >= 3


def test_mcap_has_foxglove_channels(tmp_path):
    from mcap.reader import make_reader

    out = tmp_path / "m"
    assert run_cli("run", SAMPLE, "-o", out, "-q", "--with-images", "--no-plot").exit_code == 0
    with (out / "objtrack.mcap").open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {summary.schemas[c.schema_id].name for c in summary.channels.values()}
        topics = {c.topic: c.message_encoding for c in summary.channels.values()}
        decisions = [
            json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/objtrack/decisions"])
        ]
        times = [m.log_time for _, _, m in reader.iter_messages(topics=["/objtrack/objects"])]
        about = {m.name: m.metadata for m in reader.iter_metadata()}["objtrack"]
        tf_times = [m.log_time for _, _, m in reader.iter_messages(topics=["/objtrack/tf"])]
        (path,) = [
            (m.log_time, _protobuf_class(sc).FromString(m.data))
            for sc, _, m in reader.iter_messages(topics=["/objtrack/camera_path"])
        ]
    assert {
        "foxglove.SceneUpdate",
        "foxglove.ImageAnnotations",
        "foxglove.FrameTransforms",
        "foxglove.CompressedImage",
    } <= schemas and "/objtrack/camera_path" in topics
    assert topics["/objtrack/decisions"] == "json" and decisions[0]["action"] == "inserted"
    assert times == sorted(times) and times[0] > 1_600_000_000 * 10**9  # bag time, not wall time
    assert not (out / "map.png").exists()
    # The camera path: one line through every frame's camera position, shown from the start.
    assert path[0] == tf_times[0] and len(path[1].entities[0].lines[0].points) == len(tf_times)
    assert about["bag"] == str(SAMPLE) and about["preset"] == "robust"
    assert (
        json.loads(about["parameters"])["map"]["alpha"]
        == json.loads((out / "run.json").read_text())["parameters"]["map"]["alpha"]
    )
    # Each frame's annotations: a box per detection, and a thinner one per stored object it
    # was compared with, drawn where decisions.jsonl says it was re-projected.
    with (out / "objtrack.mcap").open("rb") as f:
        reader = make_reader(f)
        drawn = {}
        for schema, _, m in reader.iter_messages(topics=["/objtrack/annotations"]):
            msg = _protobuf_class(schema).FromString(m.data)
            drawn[m.log_time] = sorted(
                (p.thickness, [round(v, 3) for q in p.points[::2] for v in (q.x, q.y)])
                for p in msg.points
            )
    by_frame = {}
    for d in decisions:
        by_frame.setdefault(d["stamp_ns"], []).append(d)
    assert set(by_frame) <= set(drawn) and all(not drawn[t] for t in set(drawn) - set(by_frame))
    for stamp, rows in by_frame.items():
        stored = {c["id"]: c["box"] for r in rows for c in r.get("candidates", []) if c["box"]}
        want = sorted(
            [(3.0, [round(v, 3) for v in r["detection"]["box"]]) for r in rows]
            + [(1.5, [round(v, 3) for v in box]) for box in stored.values()]
        )
        assert drawn[stamp] == want


def _mcap_messages(path, topic):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [
            (m.log_time, _protobuf_class(sc).FromString(m.data))
            for sc, _, m in make_reader(f).iter_messages(topics=[topic])
        ]


def test_mcap_explains_itself_in_foxglove(tmp_path):
    """What a Foxglove user clicks or filters on: every decision row fits the channel's JSON
    schema (its fields are offered in message paths), a cube carries what objects.json says of
    the object, stored boxes are labelled with their ids, an object not reported yet is called
    tentative, and map.png draws each class in its cube's colour."""
    import cv2
    import jsonschema

    from objtrack_cli.io.writers import DECISION_SCHEMA

    out = tmp_path / "m"
    assert run_cli("run", SAMPLE, "-o", out, "-q").exit_code == 0
    rows = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    for row in rows:
        jsonschema.validate(row, DECISION_SCHEMA)
    objects = {o["id"]: o for o in json.loads((out / "objects.json").read_text())["objects"]}
    _, last = _mcap_messages(out / "objtrack.mcap", "/objtrack/objects")[-1]
    assert {e.id for e in last.entities} == {f"object-{i}" for i in objects}
    colours = {}
    for e in last.entities:
        about = {kv.key: kv.value for kv in e.metadata}
        o = objects[int(about["id"])]
        assert about["class"] == o["class"] and int(about["observations"]) == o["observations"]
        assert float(about["s_obj"]) == pytest.approx(o["s_obj"], abs=1e-3)
        c = e.cubes[0].color
        colours[o["class"]] = tuple(round(v * 255) for v in (c.r, c.g, c.b))
    texts = [
        t.text
        for _, a in _mcap_messages(out / "objtrack.mcap", "/objtrack/annotations")
        for t in a.texts
    ]
    compared = {c["id"] for r in rows for c in r["candidates"] if c["box"]}
    assert {f"#{i}" for i in compared} <= set(texts)
    assert any(t.endswith("(tentative)") for t in texts)  # the first sight of an object
    pixels = {tuple(p) for p in cv2.imread(str(out / "map.png"))[:, :, ::-1].reshape(-1, 3)}
    assert len(set(colours.values())) == len(colours) and all(c in pixels for c in colours.values())


def _protobuf_class(schema):
    """The message class of a protobuf MCAP schema (its data is a FileDescriptorSet)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def test_several_bags_in_parallel_and_json_summary(tmp_path):
    res = run_cli(
        "run", SAMPLE, SAMPLE, "-o", tmp_path / "many", "--jobs", "2", "--json", "--preset", "paper"
    )
    assert res.exit_code == 0, res.output
    lines = [json.loads(line) for line in res.stdout.splitlines() if line.startswith("{")]
    assert len(lines) == 2 and all(s["objects"] > 0 for s in lines)
    assert sorted(p.name for p in (tmp_path / "many").iterdir()) == ["00_room_loop", "01_room_loop"]


def test_failing_runs_leave_no_output_and_one_line(tmp_path):
    out = tmp_path / "o"
    res = run_cli("run", tmp_path / "missing.mcap", "-o", out)
    assert res.exit_code == 3 and "no such file" in res.output and "Traceback" not in res.output
    res = run_cli("run", SAMPLE, "-o", out, "--alpha", "2")
    assert res.exit_code == 2 and "alpha" in res.output
    res = run_cli("run", SAMPLE, "-o", out, "--detections-topic", "/nope")
    assert res.exit_code == 5 and "no topic" in res.output  # a detections topic not there
    res = run_cli("run", SAMPLE, "-o", out, "--rgb-topic", "/nope")
    assert res.exit_code == 4 and "no topic" in res.output  # a stream asked for, not there
    assert not out.exists() and not list(tmp_path.glob(".o.partial-*"))
    out.mkdir()
    (out / "notes.txt").write_text("mine")  # an empty folder would be taken as the output
    res = run_cli("run", SAMPLE, "-o", out)
    assert res.exit_code == 6 and "--force" in res.output
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_config_file_and_flag_precedence(tmp_path):
    cfg = tmp_path / "p.toml"
    cfg.write_text('preset = "paper"\nalpha = 0.7\n[streams]\nsync_tolerance_ms = 40\n')
    out = tmp_path / "c"
    assert (
        run_cli(
            "run", SAMPLE, "-o", out, "-q", "--no-plot", "--config", cfg, "--alpha", "0.2"
        ).exit_code
        == 0
    )
    params = json.loads((out / "run.json").read_text())["parameters"]
    assert (
        params["preset"] == "paper"
        and params["map"]["alpha"] == 0.2
        and params["streams"]["sync_tolerance_ms"] == 40
    )
    cfg.write_text("alpah = 0.7\n")
    res = run_cli("run", SAMPLE, "-o", tmp_path / "d", "--config", cfg)
    assert res.exit_code == 2 and "alpah" in res.output


def test_no_detection_source_says_what_to_pass(tmp_path):
    bag = write_tum_bag(tmp_path / "t", "ros2-mcap", limit=3)
    res = run_cli("run", bag, "-o", tmp_path / "o")
    assert res.exit_code == 5 and "--model" in res.output and "--detections" in res.output


def test_real_cabinet_is_one_object_with_robust_preset(tmp_path, tum_bag):
    """The real TUM cabinet, real YOLOX detections, real poses: the acceptance case of the core issue."""
    dets = tmp_path / "dets.jsonl"
    assert run_cli("detect", tum_bag, "-m", need(YOLOX), "-o", dets, "-q").exit_code == 0
    counts = {}
    for preset in ("paper", "robust"):
        out = tmp_path / preset
        assert (
            run_cli(
                "run",
                tum_bag,
                "--detections",
                dets,
                "-o",
                out,
                "-q",
                "--preset",
                preset,
                "--no-plot",
            ).exit_code
            == 0
        )
        objs = json.loads((out / "objects.json").read_text())["objects"]
        counts[preset] = [o for o in objs if o["observations"] >= 3]
    assert len(counts["robust"]) == 1  # one physical cabinet, one map object
    assert len(counts["paper"]) > len(counts["robust"])


def test_quick_start_command_from_readme(tmp_path):
    """The README's first Quick start command, with the install step skipped (it is installed here)."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Quick start.*?```(?:bash|sh)?\n(.*?)```", text, re.S).group(1)
    lines = [
        line.strip() for line in block.splitlines() if line.strip() and not line.startswith("#")
    ]
    assert len(lines) == 2
    run_part = lines[0].split("&&")[-1].strip()
    assert run_part.startswith("objtrack run sample_data/")
    args = run_part.split()[1:]
    # The installed command, from the checkout (where the README's path is relative to).
    res = subprocess.run(
        [*objtrack_command(), *args, "-o", str(tmp_path / "qs")],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "qs" / "objects.json").exists()


def test_read_ahead_keeps_order_raises_in_place_and_stops_its_thread():
    assert list(read_ahead(iter(range(50)))) == list(range(50))

    def broken():
        yield from range(3)
        raise ValueError("bad chunk")

    got = []
    with pytest.raises(ValueError, match="bad chunk"):
        for x in read_ahead(broken()):
            got.append(x)
    assert got == [0, 1, 2]

    pulled = []

    def counted():
        for i in range(1000):
            pulled.append(i)
            yield i

    frames = read_ahead(counted(), depth=2)
    assert next(frames) == 0
    time.sleep(0.3)  # the reader fills the queue, then waits
    assert len(pulled) <= 4  # the one handed out, two queued, one waiting to be queued
    frames.close()
    assert not [t for t in threading.enumerate() if t.name == "objtrack-read-ahead"]


def _stages_alive() -> int:
    return sum(t.name == "objtrack-read-ahead" for t in threading.enumerate())


def test_chained_read_ahead_stages_stop_together_and_raise_in_place():
    """`run` with a model chains two stages, reading and then the network, each a thread: an
    error of the first reaches the consumer after the items before it, and closing the
    consumer's end stops both threads."""
    from contextlib import closing

    def doubled(items):  # a second stage, as the network's is (pipeline._detected)
        with closing(items):
            for x in items:
                yield 2 * x

    def broken():
        yield from range(3)
        raise ValueError("bad chunk")

    got = []
    with pytest.raises(ValueError, match="bad chunk"):
        for x in read_ahead(doubled(read_ahead(broken()))):
            got.append(x)
    assert got == [0, 2, 4] and _stages_alive() == 0

    chained = read_ahead(doubled(read_ahead(iter(range(1000)))))
    assert [next(chained) for _ in range(3)] == [0, 2, 4]
    assert _stages_alive() == 2
    chained.close()
    assert _stages_alive() == 0


def test_a_stopped_run_waits_for_the_networks_call_under_way(monkeypatch):
    """After a Ctrl-C the network's stage is waited for (at most its linger), so no thread is
    left inside onnxruntime when the session goes (that aborted the process, exit 134); the
    reading stage, which may be stuck on a lock the signal left, is not."""
    from objtrack_cli import interrupts

    under_way = threading.Event()

    def network():  # the second call is under way when the stop comes
        yield 0
        under_way.set()
        time.sleep(0.5)
        yield 1

    for linger, alive in ((5.0, 0), (0.0, 1)):
        under_way.clear()
        monkeypatch.setattr(interrupts, "requested", False)
        stage = read_ahead(network(), linger_s=linger)
        assert next(stage) == 0 and under_way.wait(5)
        monkeypatch.setattr(interrupts, "requested", True)
        stage.close()
        assert _stages_alive() == alive
    time.sleep(0.6)  # the lingering-free thread ends on its own
    assert _stages_alive() == 0


def test_model_in_the_run_decides_as_its_recorded_detections(tmp_path):
    """The model run inside `run` (preprocessing in the read-ahead thread, the network in a
    thread of its own, model loaded while the bag opens) decides exactly as `detect` followed
    by `run --detections` does, and leaves no thread running."""
    bag = write_tum_bag(tmp_path / "t", "ros2-mcap", limit=40)
    dets = tmp_path / "dets.jsonl"
    assert run_cli("detect", bag, "-m", need(YOLOX), "-o", dets, "-q").exit_code == 0
    for name, source in (("model", ["-m", YOLOX]), ("replay", ["--detections", dets])):
        res = run_cli("run", bag, *source, "-o", tmp_path / name, "-q", "--no-plot")
        assert res.exit_code == 0, res.output

    def decided(name):
        rows = [json.loads(x) for x in (tmp_path / name / "decisions.jsonl").open()]
        return [
            (r["frame"], r["detection"]["class"], r["action"], r.get("object_id")) for r in rows
        ]

    assert decided("model") == decided("replay") and len(decided("model")) >= 20
    assert _stages_alive() == 0
    run = json.loads((tmp_path / "model" / "run.json").read_text())
    assert run["detector_timing_s"]["frames"] == run["summary"]["frames"]


def test_progress_bar_shows_frames_of_the_planned_total(monkeypatch):
    """On a terminal: frames done of those the sync planned (known once pass 1 is over), and
    the objects reported so far."""
    from objtrack_cli.cli.progress import ProgressBar

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    bar = ProgressBar(False, "run room_loop", "objects")
    with bar as tick:
        tick(0, 119, 0)
        tick(40, 119, 3)
        task = bar.bar.tasks[0]
        assert (task.completed, task.total, task.fields["extra"]) == (40, 119, "3 objects")
    with ProgressBar(True, "run", "objects") as tick:  # --quiet: nothing drawn
        tick(1, 2, 0)


def test_summary_puts_each_warning_on_its_own_line():
    """What was done stays first (a script can take it); each warning follows on its own
    line, wrapped within 80 columns, instead of one run-on paragraph."""
    from objtrack_cli.pipeline import summary_line

    summary = {
        "decisions": {"inserted": 3, "kept": 40},
        "frames_dropped": 2,
        "tentative_objects": 0,
        "frames_per_second": 50.0,
        "bag": "/data/room.mcap",
        "frames": 100,
        "detections": 43,
        "objects": 3,
        "seconds": 2.0,
        "out": "/tmp/out",
        "detection_problems": {"NaN score": 3},
        "warnings": ["colour and depth stamps more than 20 ms apart on 12 frames, dropped " * 2],
    }
    lines = summary_line(summary).splitlines()
    assert lines[0].startswith("room.mcap: 100 frames (2 dropped)") and all(
        len(line) <= 80 for line in lines
    )
    starts = [i for i, line in enumerate(lines) if line.startswith("  warning: ")]
    assert len(starts) == 2 and lines[starts[0]] == "  warning: 3 x NaN score"
    assert lines[starts[1] + 1].startswith("    ")  # a long warning's continuation


def test_a_bag_file_the_digest_cannot_read_is_said_not_fatal(tmp_path, monkeypatch):
    """run.json's digest reads every file of a ROS 2 folder, some of which the bag's reader
    never needs: one it cannot read (permission denied, gone meanwhile) leaves the digest out
    and says why, instead of discarding the finished run at its very end."""
    from pathlib import Path

    from objtrack_cli.pipeline import file_digest

    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "a.mcap").write_bytes(b"x" * 10)
    (tmp_path / "bag" / "notes.txt").write_text("mine")
    real_open = Path.open

    def refusing(self, *args, **kwargs):
        if self.name == "notes.txt":
            raise PermissionError(13, "Permission denied", str(self))
        return real_open(self, *args, **kwargs)

    monkeypatch.setattr(Path, "open", refusing)
    got = file_digest(tmp_path / "bag")
    assert got["sha256"] is None and got["digest_error"].endswith("notes.txt: Permission denied")
    monkeypatch.setattr(Path, "open", real_open)
    assert len(file_digest(tmp_path / "bag")["sha256"]) == 64


def test_batch_names_differing_in_case_only_are_numbered():
    """On a case-insensitive file system `Hall.bag` and `hall.bag` would share a folder."""
    from objtrack_cli.cli.run import out_dirs

    got = out_dirs(["a/Hall.bag", "b/hall.bag", "c/Caf\u00e9.bag"], "out")
    assert [p.name for p in got] == ["00_Hall", "01_hall", "02_Caf\u00e9"]
    nfd = "Cafe\u0301"  # the same name as macOS stores it (decomposed)
    got = out_dirs(["x/Caf\u00e9.bag", f"y/{nfd}.bag"], "out")
    assert [p.name for p in got] == ["00_Caf\u00e9", f"01_{nfd}"]
    assert [p.name for p in out_dirs(["a/one.bag", "b/two.bag"], "out")] == ["one", "two"]


def _write_sample_detections(path) -> list[dict]:
    """The sample bag's recorded detections as a JSON Lines file, as `objtrack detect` writes
    it; its lines."""
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.recorded import detection_to_json, from_topic

    with Bag(SAMPLE) as bag:
        rec = from_topic(bag, "/detections/sim")
        lines = [
            {
                "stamp_ns": int(s),
                "detections": [detection_to_json(d) for d in rec.for_stamp(int(s))],
            }
            for s in sorted(set(rec._stamps.tolist()))
        ]
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))
    return lines


def test_run_json_reused_from_another_folder_reads_the_same_detections(tmp_path, monkeypatch):
    """run.json keeps the detections file's absolute path: `--config OUT/run.json` from another
    folder read `det.jsonl` there (another file of that name, or none), as typed relative."""
    lines = _write_sample_detections(tmp_path / "det.jsonl")
    monkeypatch.chdir(tmp_path)
    assert run_cli("run", SAMPLE, "--detections", "det.jsonl", "-o", "a", "-q").exit_code == 0
    params = json.loads((tmp_path / "a" / "run.json").read_text())["parameters"]
    assert params["detection"]["detections"] == str(tmp_path / "det.jsonl")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "det.jsonl").write_text(json.dumps(lines[0]) + "\n")  # another file, same name
    monkeypatch.chdir(elsewhere)
    res = run_cli("run", SAMPLE, "-c", tmp_path / "a" / "run.json", "-o", tmp_path / "b", "-q")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "b" / "objects.json").read_bytes() == (
        tmp_path / "a" / "objects.json"
    ).read_bytes()


def test_a_batch_whose_every_bag_fails_leaves_no_empty_output_folder(tmp_path):
    """`run a b -o many` with every bag failing (missing, a full disk) left an empty many/;
    a folder that was there before stays."""
    res = run_cli("run", tmp_path / "x.mcap", tmp_path / "y.mcap", "-o", tmp_path / "many")
    assert res.exit_code == 3 and not (tmp_path / "many").exists(), res.output
    (tmp_path / "mine").mkdir()
    res = run_cli("run", tmp_path / "x.mcap", tmp_path / "y.mcap", "-o", tmp_path / "mine")
    assert res.exit_code == 3 and (tmp_path / "mine").is_dir()


def test_a_bag_given_as_dot_takes_its_folders_name_in_a_batch(tmp_path):
    """`run . OTHER -o OUT` from inside a bag folder: `.` had the empty name, so its results
    went into OUT itself and the other bag's folder inside them."""
    import shutil

    here = tmp_path / "mybag"
    shutil.copytree(SAMPLE, here)
    res = objtrack("run", ".", SAMPLE, "-o", tmp_path / "out", "-q", "--no-plot", cwd=here)
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["mybag", "room_loop"]


def test_strict_names_the_bags_whose_drops_make_exit_10(tmp_path):
    """--strict with dropped frames: every JSON line said exit_code 0 and the tally "0
    failed", so a script keeping per-bag codes found no bag that caused the 10."""
    res = objtrack(
        "run", SAMPLE, SAMPLE, "-o", tmp_path / "o", "--strict", "--json", "--no-plot",
        "--sync-tolerance-ms", "3", cwd=tmp_path,
    )  # fmt: skip
    assert res.returncode == 10, res.stderr
    lines = [json.loads(line) for line in res.stdout.splitlines()]
    assert [(r["ok"], r["exit_code"]) for r in lines] == [(True, 10), (True, 10)]
    assert all(r["frames_dropped"] > 0 for r in lines)
    assert "--strict:" in res.stderr and "frames dropped in 2 of 2 bags (exit 10)" in res.stderr


def test_a_json_reader_that_goes_away_does_not_stop_the_batch(tmp_path):
    """`run A B C --json | head -1`: the pipe closed after the first line, and the bags still
    to run never ran (exit 1, 'Broken pipe'). Their lines go nowhere; their results are
    written."""
    proc = subprocess.Popen(
        [*objtrack_command(), "run", str(SAMPLE), str(SAMPLE), str(SAMPLE), "-o", str(tmp_path / "o"),
         "--json", "--no-plot", "-j", "1", "--sync-tolerance-ms", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path,
    )  # fmt: skip
    first = proc.stdout.readline()
    proc.stdout.close()
    _, err = proc.communicate(timeout=300)
    assert json.loads(first)["ok"] and proc.returncode == 0, err
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == [
        "00_room_loop",
        "01_room_loop",
        "02_room_loop",
    ]
    assert all(
        (tmp_path / "o" / d / "objects.json").exists() for d in ("01_room_loop", "02_room_loop")
    )


def test_json_mode_still_says_a_bags_warnings_on_stderr(tmp_path):
    """--json moves the summaries to stdout, but a bag's warnings (here: an MCAP cut short,
    the rest lost) are what a cluster's log must show: they reach stderr too."""
    src = SAMPLE / "room_loop.mcap"
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[: int(src.stat().st_size * 0.8)])
    res = objtrack("run", cut, "-o", tmp_path / "o", "--json", "--no-plot", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    (line,) = [json.loads(x) for x in res.stdout.splitlines()]
    assert line["warnings"] and "warning: " in res.stderr
    assert line["warnings"][0][:40] in " ".join(res.stderr.split())


def test_run_dot_with_a_plot_from_inside_the_bag(tmp_path):
    """`run . -o ../out` inside a bag folder looked for ground truth beside '.': internal error
    (PosixPath('.') has an empty name)."""
    import shutil

    here = tmp_path / "mybag"
    shutil.copytree(SAMPLE, here)
    res = objtrack("run", ".", "-o", tmp_path / "out", "-q", cwd=here)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "out" / "map.png").exists()


def test_a_batch_into_one_runs_output_is_refused(tmp_path):
    """`run c -o Y; run a b -o Y`: the bags' folders went beside c's files, and `run c -o Y
    --force` then said Y held what objtrack did not write (the folders it wrote)."""
    out = tmp_path / "Y"
    assert run_cli("run", SAMPLE, "-o", out, "-q", "--no-plot").exit_code == 0
    res = run_cli("run", SAMPLE, SAMPLE, "-o", out, "-q", "--no-plot")
    assert res.exit_code == 6 and "is the output of one objtrack run" in res.output
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == sorted(
        ["decisions.jsonl", "objects.json", "objtrack.mcap", "run.json"]
    )


def test_recorded_detections_of_a_batch_come_from_the_folder_detect_wrote(tmp_path):
    """`detect A B -o DIR` writes DIR/<bag>.jsonl, which `run A B --detections DIR` could not
    take ('a folder'), while one file for both bags gave the second bag the first one's boxes
    without a word (simulated and sim-time bags share their stamps)."""
    a, b = tmp_path / "a", tmp_path / "b"
    for bag in (a, b):
        shutil.copytree(SAMPLE, bag)
    dets = tmp_path / "dets"
    dets.mkdir()
    for name in ("a", "b"):
        _write_sample_detections(dets / f"{name}.jsonl")
    res = run_cli("run", a, b, "-o", tmp_path / "o", "-q", "--no-plot", "--detections", dets)
    assert res.exit_code == 0, res.output
    for name in ("a", "b"):
        run = json.loads((tmp_path / "o" / name / "run.json").read_text())
        assert run["parameters"]["detection"]["detections"] == str(dets / f"{name}.jsonl")
    res = run_cli("run", a, b, "-o", tmp_path / "o2", "--detections", dets / "a.jsonl")
    assert res.exit_code == 2 and "one detections file for 2 bags" in res.output


def test_no_bag_of_a_batch_writes_inside_another_bag(tmp_path):
    """`run a c -o a/maps`: a's own output was refused, c's written inside bag folder a (whose
    size and sha256 then changed in every later run.json). Refused before any bag runs."""
    a, c = tmp_path / "a", tmp_path / "c"
    shutil.copytree(SAMPLE, a)
    shutil.copytree(SAMPLE, c)
    before = sorted(p.name for p in a.rglob("*"))
    res = run_cli("run", a, c, "-o", a / "maps", "-q", "--no-plot")
    assert res.exit_code == 6 and "lies inside the input" in res.output
    assert sorted(p.name for p in a.rglob("*")) == before
