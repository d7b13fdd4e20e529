"""objtrack as a user meets it: the installed package and command, its help, errors and batches.

Every test here runs the installed `objtrack` console script in a subprocess, from a folder
outside the checkout, or checks what the installed distribution holds.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import pytest
from conftest import ROOT, YOLOX, objtrack, objtrack_command

SAMPLE = ROOT / "sample_data" / "room_loop"
COMMANDS = ("info", "detect", "run", "compare", "eval", "simulate")


# ---------------------------------------------------------------- the package itself
def _editable() -> bool:
    direct = metadata.distribution("objtrack").read_text("direct_url.json")
    return bool(direct and json.loads(direct).get("dir_info", {}).get("editable"))


def test_the_suite_tests_the_installed_package():
    """CI installs the wheel (not editable): the tests must import it, not the checkout."""
    import objtrack_cli

    where = Path(objtrack_cli.__file__).resolve()
    inside = where.parent == ROOT / "objtrack_cli"  # (the venv may live inside the checkout)
    if os.environ.get("CI") or not _editable():
        assert not _editable(), "CI must install objtrack from its wheel, not editable"
        assert not inside, f"the tests imported the checkout ({where}), not the installed wheel"
        files = {str(f) for f in metadata.files("objtrack") or []}
        assert "objtrack_cli/__init__.py" in files
    else:  # a developer's editable install: the checkout is the package
        assert inside


def _packaged_files() -> set[str]:
    """The package's files as installed: the installed distribution's own record (CI, and any
    install from the wheel), or, for an editable install, the files pyproject.toml's
    package-data patterns select in the checkout (what the wheel will carry)."""
    if not _editable():
        return {str(f) for f in metadata.files("objtrack") or []}
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    out = {str(p.relative_to(ROOT)) for p in (ROOT / "objtrack_cli").rglob("*.py")}
    for package, patterns in config["package-data"].items():
        base = ROOT / package.replace(".", "/")
        for pattern in patterns:
            out |= {str(p.relative_to(ROOT)) for p in base.glob(pattern)}
    return out


def test_every_msgdefs_file_is_in_the_wheel():
    shipped = _packaged_files()
    msgdefs = sorted((ROOT / "objtrack_cli" / "io" / "msgdefs").rglob("*.msg"))
    assert len(msgdefs) >= 10
    missing = [p for p in msgdefs if str(p.relative_to(ROOT)) not in shipped]
    assert not missing, f"not in the wheel: {missing}"
    assert "objtrack_cli/py.typed" in shipped
    package = sorted((ROOT / "objtrack_cli").rglob("*.py"))
    assert [p for p in package if str(p.relative_to(ROOT)) not in shipped] == []


def _imported(tmp_path: Path, *args: str) -> set[str]:
    """Top-level modules the installed command imports for `args` (python -X importtime)."""
    res = subprocess.run(
        [sys.executable, "-X", "importtime", *objtrack_command(), *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert "Traceback" not in res.stderr, res.stderr
    return {
        line.rsplit("|", 1)[1].strip().split(".")[0]
        for line in res.stderr.splitlines()
        if line.startswith("import time:") and "|" in line
    }


def test_help_and_info_stay_light(tmp_path):
    heavy = {"matplotlib", "onnxruntime", "foxglove", "pybullet"}
    for args in (["--help"], ["run", "--help"], ["info", str(SAMPLE)]):
        mods = _imported(tmp_path, *args)
        assert "typer" in mods  # the measurement sees imports at all
        assert not heavy & mods, f"objtrack {' '.join(args)} imported {sorted(heavy & mods)}"


def test_version_and_shell_completion(tmp_path):
    from objtrack_cli import __version__

    res = objtrack("--version", cwd=tmp_path)
    assert res.returncode == 0 and res.stdout.strip() == f"objtrack {__version__}"
    assert res.stdout.strip() == f"objtrack {metadata.version('objtrack')}"
    env = {"_OBJTRACK_COMPLETE": "complete_bash", "COMP_WORDS": "objtrack ru", "COMP_CWORD": "1"}
    res = objtrack(cwd=tmp_path, env=env)
    assert res.returncode == 0 and "run" in res.stdout.split(), res.stdout + res.stderr
    env["COMP_WORDS"], env["COMP_CWORD"] = "objtrack run --with", "2"
    assert "--with-images" in objtrack(cwd=tmp_path, env=env).stdout.split()
    # Typer finds the shell from the parent processes, as from a prompt: run it under bash
    # (`; true` keeps bash from exec'ing it), not under pytest, which may have no shell above
    # it at all (a detached job: "Shell  not supported").
    script = shlex.join(objtrack_command())
    show = subprocess.run(
        ["bash", "-c", f"{script} --show-completion; true"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "_OBJTRACK_COMPLETE" in show.stdout, show.stderr


@pytest.mark.parametrize("cmd", ["", *COMMANDS])
def test_help_reads_well_at_80_columns(tmp_path, cmd):
    res = objtrack(*([cmd] if cmd else []), "--help", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    text = res.stdout
    assert max(len(line) for line in text.splitlines()) <= 80
    for placeholder in ("<bool>", "<int>", "<float>", "<str>", "<path>", "<list[", "{bags}"):
        assert placeholder not in text, f"{cmd} --help shows {placeholder}"
    assert "…" not in text, f"{cmd} --help cuts a word"
    assert "--debug" in text
    for line in text.splitlines():  # every option has its help (-q included)
        if line.startswith("│ -"):
            cells = line.strip("│ ").split()
            assert len(cells) > 1, f"{cmd}: an option without help: {line}"


def test_help_choices_are_the_registries():
    from objtrack_cli import config
    from objtrack_cli.cli import options, simulate
    from objtrack_cli.io import bagwriter, detectors
    from objtrack_cli.sim import simulate as sim

    assert options.MODEL_FORMATS == detectors.FORMATS == config.MODEL_FORMATS
    assert simulate.FORMATS == bagwriter.FORMATS and simulate.SCENARIOS == sim.SCENARIOS


# ---------------------------------------------------------------- simulate
SMALL = ["--width", "160", "--height", "120", "--rate", "5", "--duration", "4", "-q"]


def _partials(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if ".partial-" in p.name or ".old-" in p.name]


def _decided(out: Path) -> list[tuple]:
    rows = [json.loads(line) for line in (out / "decisions.jsonl").open()]
    return [(r["frame"], (r["detection"] or {}).get("class"), r["action"]) for r in rows]


def test_simulate_writes_every_format_once_and_force_replaces_it(tmp_path):
    """The same scene in each format decodes to the same detections (ROS1 carries class ids,
    ROS 2 names); an existing output is refused without --force and replaced with it."""
    pytest.importorskip("pybullet", reason="objtrack simulate needs the [sim] extra")
    decided = {}
    for fmt, name in (("ros2-mcap", "m"), ("ros2-db3", "d"), ("ros1", "r.bag")):
        res = objtrack("simulate", name, "--format", fmt, *SMALL, cwd=tmp_path)
        assert res.returncode == 0 and not res.stderr, res.stderr
        bag, gt = tmp_path / name, tmp_path / f"{name}.gt.json"
        assert bag.exists() and gt.exists()
        info = objtrack("info", name, "--json", cwd=tmp_path)
        assert info.returncode == 0, info.stdout + info.stderr
        assert json.loads(info.stdout)["objtrack"]["detection_topics"] == ["/detections/sim"]
        run = objtrack("run", name, "-o", f"out-{fmt}", "-q", "--no-plot", cwd=tmp_path)
        assert run.returncode == 0, run.stderr
        decided[fmt] = _decided(tmp_path / f"out-{fmt}")
        again = objtrack("simulate", name, "--format", fmt, *SMALL, cwd=tmp_path)
        assert again.returncode == 6 and "--force" in again.stderr
        assert "Traceback" not in again.stderr
        before = gt.stat().st_mtime_ns
        forced = objtrack("simulate", name, "--format", fmt, "--force", *SMALL, cwd=tmp_path)
        assert forced.returncode == 0, forced.stderr
        assert gt.stat().st_mtime_ns != before and not _partials(tmp_path)
    assert len(decided["ros2-mcap"]) > 20
    assert decided["ros1"] == decided["ros2-mcap"] == decided["ros2-db3"]


def test_simulate_that_fails_or_is_interrupted_leaves_nothing(tmp_path):
    pytest.importorskip("pybullet", reason="objtrack simulate needs the [sim] extra")
    not_a_model = tmp_path / "model.onnx"
    not_a_model.write_text("not a model")
    res = objtrack("simulate", "bad", "--model", not_a_model, *SMALL, cwd=tmp_path)
    assert res.returncode == 5 and "Traceback" not in res.stderr, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.onnx"]
    # Interrupted while rendering: neither the bag nor its ground truth, nor temporaries.
    proc = subprocess.Popen(
        [*objtrack_command(), "simulate", "long", "--duration", "60", "--rate", "10"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list(tmp_path.glob(".long.partial-*/long/*")):
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.onnx"]


@pytest.mark.skipif(not YOLOX.exists(), reason=f"needs the real detector {YOLOX}")
@pytest.mark.parametrize("delay", [0.1, 0.3, 0.8, 1.5])
def test_ctrl_c_at_any_moment_is_exit_130_without_a_traceback(tmp_path, delay):
    """While importing, while the detector loads in its thread, or while frames run: exit 130,
    one line, the previous output as it was, no temporary left, and the process gone at once
    (a thread loading the model once kept an interrupted run alive on the import lock)."""
    out = tmp_path / "out"
    done = objtrack("run", SAMPLE, "-o", out, "-q", "--no-plot", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    proc = subprocess.Popen(
        [*objtrack_command(), "run", str(SAMPLE), "-m", str(YOLOX), "-o", str(out), "--force"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:  # finished before the signal came (a fast machine)
        pytest.skip(f"the run ended before the signal at {delay} s")
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err and len(err.splitlines()) <= 2, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


# ---------------------------------------------------------------- bags without definitions
def _without_vision_definitions(src: Path, dst: Path, data=None) -> Path:
    """The sample bag as a ROS 2 recorder before Iron wrote it: no stored definition for the
    vision_msgs types (their MCAP schemas empty); `data` rewrites their messages."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    dst.mkdir()
    shutil.copy(src / "metadata.yaml", dst / "metadata.yaml")
    with (src / f"{src.name}.mcap").open("rb") as f, (dst / f"{src.name}.mcap").open("wb") as g:
        reader, writer = make_reader(f), Writer(g)
        writer.start(profile="ros2", library="objtrack tests")
        summary = reader.get_summary()
        schemas, channels = {}, {}
        for sid, sc in sorted(summary.schemas.items()):
            vision = sc.name.startswith("vision_msgs/")
            encoding, text = ("", b"") if vision else (sc.encoding, sc.data)
            schemas[sid] = writer.register_schema(sc.name, encoding, text)
        for cid, ch in sorted(summary.channels.items()):
            channels[cid] = writer.register_channel(
                ch.topic, ch.message_encoding, schemas[ch.schema_id], ch.metadata
            )
        for sc, ch, m in reader.iter_messages(log_time_order=True):
            body = data(m.data) if data and sc.name.startswith("vision_msgs/") else m.data
            writer.add_message(channels[ch.id], m.log_time, body, m.publish_time, m.sequence)
        writer.finish()
    return dst


def test_rosbag2_without_stored_vision_msgs_definitions(tmp_path):
    bag = _without_vision_definitions(SAMPLE, tmp_path / "humble")
    info = objtrack("info", bag, "--json", cwd=tmp_path)
    assert info.returncode == 0, info.stdout
    report = json.loads(info.stdout)
    assert report["objtrack"]["detection_topics"] == [
        "/detections/sim",
        "/detections/yolox_nano_416_coco",
    ]
    assert any("objtrack's definition" in t["note"] for t in report["topics"])
    for name, bag_in in (("out-humble", bag), ("out-iron", SAMPLE)):
        res = objtrack("run", bag_in, "-o", name, "-q", "--no-plot", cwd=tmp_path)
        assert res.returncode == 0, res.stderr
    # Decoded with objtrack's definitions, the detections decide exactly as with the bag's own.
    assert (tmp_path / "out-humble" / "decisions.jsonl").read_bytes() == (
        tmp_path / "out-iron" / "decisions.jsonl"
    ).read_bytes()
    assert json.loads((tmp_path / "out-humble" / "objects.json").read_text())["objects"]


def test_detections_topic_that_never_decodes_is_an_error(tmp_path):
    bag = _without_vision_definitions(SAMPLE, tmp_path / "cut", data=lambda d: d[:12])
    res = objtrack("run", bag, "-o", "o", "--detections-topic", "/detections/sim", cwd=tmp_path)
    assert res.returncode == 5, res.stderr
    assert "none of its 119 messages decodes" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- run: batches
def _lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_batch_runs_every_bag_and_exits_with_the_worst_code(tmp_path, jobs):
    shutil.copytree(SAMPLE, tmp_path / "a")
    shutil.copytree(SAMPLE, tmp_path / "c")
    (tmp_path / "bad.mcap").write_bytes(b"not a bag at all")
    given = ["a", "./bad.mcap", "c/"]
    res = objtrack("run", *given, "-o", "out", "-j", jobs, "--json", "--no-plot", cwd=tmp_path)
    assert res.returncode == 3, res.stderr
    lines = _lines(res.stdout)
    assert len(lines) == 3 == len(res.stdout.splitlines())
    by_bag = {line["bag"]: line for line in lines}
    assert set(by_bag) == set(given)  # the path as given, success or failure
    assert [by_bag[g]["ok"] for g in given] == [True, False, True]
    assert [by_bag[g]["exit_code"] for g in given] == [0, 3, 0]
    assert by_bag["a"]["error"] is None and "not a ROS1 bag" in by_bag["./bad.mcap"]["error"]
    if jobs == "1":
        assert [line["bag"] for line in lines] == given  # in order of completion
    assert (tmp_path / "out" / "a" / "objects.json").exists()
    assert (tmp_path / "out" / "c" / "objects.json").exists()
    assert not (tmp_path / "out" / "bad").exists()
    assert "3 bags: 2 done, 1 failed" in res.stderr
    assert "objtrack: error: bag 2/3: " in res.stderr and "Traceback" not in res.stderr
    # Without --json: a summary per bag, numbered, and the tally.
    res = objtrack("run", *given, "-o", "out2", "-j", jobs, "--no-plot", cwd=tmp_path)
    assert res.returncode == 3
    assert "bag 1/3: a:" in res.stderr and "bag 3/3: c:" in res.stderr
    assert res.stderr.rstrip().splitlines()[-1].startswith("3 bags: 2 done, 1 failed")


def test_jobs_are_capped_and_absurd_values_refused(tmp_path):
    for bad in ("0", "-3", "100000"):
        res = objtrack("run", SAMPLE, "-o", "o", "-j", bad, cwd=tmp_path)
        assert res.returncode == 2 and "--jobs" in res.stderr, res.stderr
    res = objtrack("run", SAMPLE, "-o", "o", "-j", "64", "-q", "--no-plot", cwd=tmp_path)
    assert res.returncode == 0, res.stderr  # one bag: one process, whatever -j says


def test_summary_fits_80_columns_and_names_the_bag(tmp_path):
    res = objtrack("run", SAMPLE, "-o", "objtrack-out/room_loop", "--no-plot", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    lines = res.stderr.splitlines()
    assert 1 < len(lines) <= 3 and all(len(line) <= 80 for line in lines), lines
    assert lines[0].startswith("room_loop: 119 frames") and lines[1].startswith("  ")
    assert lines[-1].endswith("-> objtrack-out/room_loop")


# ---------------------------------------------------------------- errors and --debug
def test_debug_after_the_command_and_errors_in_one_line(tmp_path):
    plain = objtrack("run", "missing.mcap", "-o", "o", cwd=tmp_path)
    assert plain.returncode == 3 and "Traceback" not in plain.stderr
    assert plain.stderr.strip().splitlines()[-1].startswith("objtrack: error: ")
    for args in (["run", "missing.mcap", "--debug"], ["--debug", "run", "missing.mcap"]):
        res = objtrack(*args, "-o", "o", cwd=tmp_path)
        assert res.returncode == 3 and "Traceback" in res.stderr and "BagError" in res.stderr


def test_an_internal_error_says_so_in_one_line():
    """A bug (an exception objtrack did not expect) meets the same edge as every command."""
    import typer
    from typer.testing import CliRunner

    from objtrack_cli.cli.app import ObjtrackGroup, command

    app = typer.Typer(cls=ObjtrackGroup)

    @command("boom", on=app)
    def boom() -> None:
        {}["missing"]

    @command("other", on=app)
    def other() -> None:  # a second command, so that Typer keeps the command names
        pass

    res = CliRunner().invoke(app, ["boom"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert res.output.startswith("objtrack: internal error (KeyError: 'missing'), please report")
    assert "rerun with --debug" in res.output and len(res.output.strip().splitlines()) == 1
    res = CliRunner().invoke(app, ["boom", "--debug"])
    assert res.exit_code == 1 and "Traceback" in res.output and "KeyError" in res.output


def test_no_broad_except_hides_bugs():
    """Only the error edge (and a batch keeping one bag's failure from stopping the others)
    catches every Exception; everywhere else catches what the libraries raise."""
    import ast

    allowed = {
        ("cli/app.py", "guarded"),
        ("cli/run.py", "run_one"),
        ("cli/detect.py", "detect_one"),
    }
    found = []
    for path in sorted((ROOT / "objtrack_cli").rglob("*.py")):
        tree = ast.parse(path.read_text())
        inside = {}  # node -> the innermost function holding it
        for fn in ast.walk(tree):
            if isinstance(fn, ast.FunctionDef):
                for node in ast.walk(fn):
                    inside[node] = fn.name  # inner functions come later and win
        for node in ast.walk(tree):
            broad = (
                isinstance(node, ast.ExceptHandler)
                and (node.type is None or ast.unparse(node.type) in ("Exception", "BaseException"))
            ) or (
                isinstance(node, ast.Call)
                and ast.unparse(node.func).endswith("suppress")
                and "Exception" in [ast.unparse(a) for a in node.args]
            )
            if broad:
                found.append((str(path.relative_to(ROOT / "objtrack_cli")), inside.get(node)))
    # atomic_output removes its temporary whatever stops the command, then re-raises;
    # read_ahead hands any error of its thread to the consumer, who raises it.
    allowed |= {("io/outdir.py", "atomic_output"), ("pipeline.py", "produce")}
    # ray.init raises a bare Exception when its node cannot start (a full RAY_TMPDIR)
    allowed |= {("executors.py", "__init__")}
    # clean up, then re-raise: the staged copy into a mount point, and deferred's note that
    # the body failed (its own error stands)
    allowed |= {("io/outdir.py", "_copied_into"), ("interrupts.py", "deferred")}
    assert sorted(set(found) - allowed) == []


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX permissions")
def test_a_folder_one_may_not_write_is_exit_6_not_3(tmp_path):
    """Permission denied while writing is an output error (6); while reading, the bag's (3)."""
    if os.geteuid() == 0:
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            pytest.skip("running as root without setpriv: cannot test a permission error")
        prefix = [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"]
        probe = subprocess.run([*prefix, *objtrack_command(), "--version"], capture_output=True)
        if probe.returncode != 0:
            pytest.skip("the installed objtrack is not readable by user nobody here")
    else:
        prefix = []
    shared = Path(os.path.realpath("/tmp")) / f"objtrack-perm-{os.getpid()}"
    shared.mkdir()
    try:
        shared.chmod(0o755)  # others may read, not write
        bag = shared / "room_loop"
        shutil.copytree(SAMPLE, bag)
        for p in (bag, *bag.iterdir()):
            p.chmod(0o755 if p.is_dir() else 0o644)
        for args in (
            ["run", bag, "-o", shared / "out", "-q"],
            ["compare", bag, "-o", shared / "c"],
        ):
            res = subprocess.run(
                [*prefix, *objtrack_command(), *map(str, args)],
                capture_output=True,
                text=True,
                cwd="/",
                timeout=300,
            )
            assert res.returncode == 6, res.stderr
            assert "cannot create the output" in res.stderr and "Traceback" not in res.stderr
    finally:
        shutil.rmtree(shared, ignore_errors=True)


# ---------------------------------------------------------------- info, config, outputs
def test_info_exits_with_runs_code_when_the_bag_cannot_be_used(tmp_path):
    assert objtrack("info", SAMPLE, cwd=tmp_path).returncode == 0
    wrong = ["--pose-topic", "/ground_truth"]  # a String topic: no pose objtrack can use
    res = objtrack("info", SAMPLE, *wrong, "--json", cwd=tmp_path)
    assert res.returncode == 4, res.stderr
    report = json.loads(res.stdout)  # the report is printed all the same
    assert report["topics"] and "not a pose type" in report["objtrack"]["error"]
    text = objtrack("info", SAMPLE, *wrong, cwd=tmp_path)
    assert text.returncode == 4 and "cannot use this bag" in text.stdout
    assert "/camera/depth/image_raw" in text.stdout  # the topics are listed


def test_run_json_parameters_feed_back_to_config(tmp_path):
    first = objtrack("run", SAMPLE, "-o", "a", "-q", "--no-plot", "--alpha", "0.3", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    run_json = tmp_path / "a" / "run.json"
    res = objtrack("run", SAMPLE, "-o", "b", "-q", "--no-plot", "-c", run_json, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    params = [json.loads((tmp_path / d / "run.json").read_text())["parameters"] for d in "ab"]
    assert params[0] == params[1] and params[1]["map"]["alpha"] == 0.3
    assert (tmp_path / "a" / "objects.json").read_bytes() == (
        tmp_path / "b" / "objects.json"
    ).read_bytes()
    # The same as TOML (what TOML can say: no nulls), iou_effective included.
    toml = tmp_path / "p.toml"
    toml.write_text('preset = "robust"\n[map]\nalpha = 0.3\niou_effective = 0.3\n')
    res = objtrack("run", SAMPLE, "-o", "c", "-q", "--no-plot", "-c", toml, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    toml.write_text('[map]\nassociation = "hybrid"\niou_effective = 0.9\n')
    res = objtrack("run", SAMPLE, "-o", "d", "-q", "-c", toml, cwd=tmp_path)
    assert res.returncode == 2 and "iou_effective" in res.stderr and "set 'iou'" in res.stderr


def test_compare_output_follows_the_force_rule(tmp_path):
    args = ["compare", SAMPLE, "--alpha", "0.2,0.6", "-o", "cmp"]
    assert objtrack(*args, cwd=tmp_path).returncode == 0
    before = (tmp_path / "cmp" / "compare.json").read_bytes()
    again = objtrack(*args, cwd=tmp_path)
    assert again.returncode == 6 and "--force" in again.stderr
    assert (tmp_path / "cmp" / "compare.json").read_bytes() == before
    assert objtrack(*args, "--force", cwd=tmp_path).returncode == 0
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    res = objtrack("compare", SAMPLE, "-o", "mine", "--force", cwd=tmp_path)
    assert res.returncode == 6 and (tmp_path / "mine" / "notes.txt").read_text() == "keep"
    assert not _partials(tmp_path)


def test_compare_png_shows_what_varies_with_a_title_and_the_legend_outside(tmp_path):
    from objtrack_cli.plots import compare_figure

    bag = tmp_path / "room_loop"  # no ground truth beside it
    shutil.copytree(SAMPLE, bag)
    res = objtrack(
        "compare", bag, "--alpha", "0:1:0.5", "--label-policy", "vote,latest", "-o", "c", "--json",
        cwd=tmp_path,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)
    assert (tmp_path / "c" / "compare.png").read_bytes()[:4] == b"\x89PNG"
    fig = compare_figure(rows, "self_duplicates", "objtrack compare: room_loop")
    fig.canvas.draw()
    assert "room_loop" in fig._suptitle.get_text() and "no ground truth" in fig._suptitle.get_text()
    titles = [ax.get_title(loc="left") for ax in fig.axes]
    assert [t.split(" (")[0] for t in titles] == ["duplicate pairs", "label flips", "objects"]
    flips = {r["label_policy"]: r["label_flips"] for r in rows}
    assert flips["latest"] > flips["vote"]  # the panel that varies shows it
    assert "the same for every setting" not in titles[1]
    (legend,) = fig.legends
    box = legend.get_window_extent()
    assert all(box.x0 >= ax.get_window_extent().x1 for ax in fig.axes)  # outside the data


def test_mcap_opens_beside_the_source_bag(tmp_path):
    """objtrack's camera frame is its own: with the source's tf tree, no frame has two parents."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    res = objtrack("run", SAMPLE, "-o", "o", "-q", "--no-plot", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    parents: dict[str, set[str]] = {}
    with (SAMPLE / "room_loop.mcap").open("rb") as f:
        for _, _, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/tf", "/tf_static"]
        ):  # fmt: skip
            for t in msg.transforms:
                parents.setdefault(t.child_frame_id, set()).add(t.header.frame_id)
    with (tmp_path / "o" / "objtrack.mcap").open("rb") as f:
        reader = make_reader(f)
        about = {m.name: m.metadata for m in reader.iter_metadata()}["objtrack"]
        from test_run import _protobuf_class

        ours = set()
        for schema, _, m in reader.iter_messages(topics=["/objtrack/tf"]):
            for t in _protobuf_class(schema).FromString(m.data).transforms:
                ours.add((t.parent_frame_id, t.child_frame_id))
    assert ours == {("odom", "objtrack/camera_color_optical_frame")}
    for parent, child in ours:
        parents.setdefault(child, set()).add(parent)
    assert all(len(p) == 1 for p in parents.values()), parents
    assert "header.stamp" in about["log_time"]


def test_benchbot_json_is_complete_and_agrees_with_itself(tmp_path):
    res = objtrack(
        "run", SAMPLE, "-o", "o", "-q", "--no-plot", "--format", "benchbot", cwd=tmp_path
    )
    assert res.returncode == 0, res.stderr
    bb = json.loads((tmp_path / "o" / "benchbot.json").read_text())
    assert bb["task_details"] == {
        "type": "semantic_slam",
        "control_mode": "passive",
        "localisation_mode": "dead_reckoning",
    }
    assert bb["environment_details"] == {"name": "room_loop", "numbers": [1]}
    classes = bb["class_list"]
    assert classes[-1] == "background" and classes.count("background") == 1
    objects = json.loads((tmp_path / "o" / "objects.json").read_text())["objects"]
    assert [o["label"] for o in bb["objects"]] == [o["class"] for o in objects]
    for o in bb["objects"]:
        p = o["label_probs"]
        assert len(p) == len(classes) and abs(sum(p) - 1) < 1e-5
        # the label peaks among the classes; the trailing background holds the odds that the
        # object does not exist (BenchBot leaves it out of the peak and of a false positive's cost)
        real = p[:-1]
        assert classes[real.index(max(real))] == o["label"] and real.count(max(real)) == 1


# ---------------------------------------------------------------- eval
def test_eval_prints_false_positives(tmp_path):
    res = objtrack("run", SAMPLE, "-o", "o", "-q", "--no-plot", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    gt = SAMPLE.parent / "room_loop.gt.json"
    res = objtrack("eval", tmp_path / "o", "--gt", gt, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    metrics = json.loads(
        objtrack("eval", tmp_path / "o", "--gt", gt, "--json", cwd=tmp_path).stdout
    )
    assert f"false positives {metrics['objects'] - metrics['matched']}" in res.stdout.replace(
        "\n", " "
    )
    assert "missed" in res.stdout or metrics["matched"] == metrics["ground_truth"]


def test_eval_takes_centre_and_string_ids_and_names_objects(tmp_path):
    res = objtrack("run", SAMPLE, "-o", "o", "-q", "--no-plot", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    truth = json.loads((SAMPLE.parent / "room_loop.gt.json").read_text())
    objects = []
    for o in truth["objects"]:
        lo, hi = o["aabb"]
        objects.append(
            {
                "id": f"obj-{o['id']}",
                "class": o["class"],
                "center": [(a + b) / 2 for a, b in zip(lo, hi, strict=True)],
                "extent": [b - a for a, b in zip(lo, hi, strict=True)],
            }
        )
    gt = tmp_path / "gt.json"
    gt.write_text(json.dumps({"objects": objects}))
    res = objtrack("eval", tmp_path / "o", "--gt", gt, "--json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    metrics = json.loads(res.stdout)
    assert {r["gt_id"] for r in metrics["per_object"]} == {o["id"] for o in objects}
    ids = {o["id"] for o in json.loads((tmp_path / "o" / "objects.json").read_text())["objects"]}
    matched = [r["object_id"] for r in metrics["per_object"] if r["object_id"] is not None]
    assert matched and set(matched) <= ids and "false_positives" in metrics
    text = objtrack("eval", tmp_path / "o", "--gt", gt, cwd=tmp_path).stdout
    assert f"#{matched[0]}" in text
