"""What a command imports: `--help` and `info` start no plotting, detector, MCAP-writing,
simulation or scipy library, and `run` imports each only for the output or detector it uses.

Behaviour, not timing: the modules are read from `python -X importtime` in a fresh process
(start-up time itself is measured in benchmarks/bench_replay.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data" / "room_loop"
NEVER_AT_START = {"matplotlib", "onnxruntime", "foxglove", "pybullet", "scipy", "cv2", "ray"}


def imported(tmp_path: Path, *args: str) -> set[str]:
    """Top-level modules `objtrack ARGS` imports, from a fresh interpreter."""
    res = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "objtrack_cli", *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert "Traceback" not in res.stderr, res.stderr[-2000:]
    assert res.returncode == 0, res.stderr[-2000:]
    mods = {
        line.rsplit("|", 1)[1].strip().split(".")[0]
        for line in res.stderr.splitlines()
        if line.startswith("import time:") and "|" in line
    }
    assert "typer" in mods  # the measurement sees imports at all
    return mods


@pytest.mark.parametrize("args", [["--help"], ["run", "--help"], ["compare", "--help"]])
def test_help_imports_no_heavy_library(tmp_path, args):
    mods = imported(tmp_path, *args)
    # numpy too: a third of --help's 0.3 s budget, and help needs only the registries' names
    heavy = NEVER_AT_START | {"numpy"}
    assert not heavy & mods, f"objtrack {' '.join(args)}: {sorted(heavy & mods)}"


def test_info_imports_no_heavy_library(tmp_path):
    mods = imported(tmp_path, "info", str(SAMPLE))
    assert "rosbags" in mods
    assert not NEVER_AT_START & mods, f"objtrack info: {sorted(NEVER_AT_START & mods)}"


def test_run_imports_only_what_its_outputs_and_detector_need(tmp_path):
    """Recorded detections: no onnxruntime; map.png is drawn in a child process, so this one
    never imports matplotlib."""
    out = tmp_path / "out"
    mods = imported(tmp_path, "run", str(SAMPLE), "-o", str(out), "-q")
    assert (out / "map.png").exists() and (out / "objtrack.mcap").exists()
    heavy = {"matplotlib", "onnxruntime", "pybullet", "ray"}
    assert not heavy & mods, sorted(heavy & mods)


def _entry(tmp_path: Path, argv: list[str], prelude: str = "", timeout: int = 120):
    """`objtrack ARGV` through entry.main (the installed command's path) in a fresh
    interpreter, after the `prelude` lines."""
    script = (
        f"{prelude}import sys\nsys.argv = ['objtrack', *{argv!r}]\n"
        "import objtrack_cli.entry as entry\nentry.main()\n"
    )
    return subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.parametrize(("args", "code"), [(["--version"], 0), (["info", "/no/such/bag"], 3)])
def test_a_finished_command_runs_the_exit_handlers_and_keeps_its_exit_code(tmp_path, args, code):
    """A command that finished leaves without the interpreter's teardown (entry._finish), but
    after the exit handlers: a local Ray cluster's shutdown, log flushes and temporary folders
    depend on them. What it printed is all there."""
    prelude = "import atexit, pathlib\natexit.register(lambda: pathlib.Path('handled').write_text('yes'))\n"
    res = _entry(tmp_path, args, prelude)
    assert res.returncode == code, res.stderr
    assert (tmp_path / "handled").read_text() == "yes"
    assert "Traceback" not in res.stderr
    assert (res.stdout if code == 0 else res.stderr).strip()  # its output was flushed


def test_a_profiler_still_writes_its_results(tmp_path):
    """A profiler writes after main returns: the fast exit (entry._finish) steps aside."""
    res = subprocess.run(
        [sys.executable, "-m", "cProfile", "-o", "out.prof", "-m", "objtrack_cli", "--version"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "out.prof").stat().st_size > 0


def test_a_pool_left_open_does_not_hang_the_exit(tmp_path):
    """A normal exit stops a process pool nobody shut down before the exit handlers join its
    workers; the fast exit does the same (it hung for ever without it)."""
    prelude = (
        "from concurrent.futures import ProcessPoolExecutor\n"
        "pool = ProcessPoolExecutor(1)\n"
        "assert pool.submit(abs, -1).result() == 1\n"
    )
    res = _entry(tmp_path, ["--version"], prelude)
    assert res.returncode == 0, res.stderr


def test_the_map_drawing_process_ignores_the_current_folder(tmp_path):
    """map.png's child process imports this objtrack, not an `objtrack_cli` (or matplotlib) in
    the folder the user runs from (`python -c` puts that folder first on sys.path)."""
    fake = tmp_path / "objtrack_cli"
    fake.mkdir()
    (fake / "__init__.py").write_text("")
    (fake / "plot_process.py").write_text(
        "import pathlib\ndef serve():\n    pathlib.Path('imported-the-wrong-one').touch()\n"
    )
    out = tmp_path / "out"
    prelude = f"import sys\nsys.path[0:1] = [{str(ROOT)!r}]\n"  # the parent: the real package
    res = _entry(tmp_path, ["run", str(SAMPLE), "-o", str(out), "-q"], prelude, timeout=300)
    assert res.returncode == 0, res.stderr
    assert not (tmp_path / "imported-the-wrong-one").exists()
    assert (out / "map.png").stat().st_size > 0


def test_closed_stdout_or_stderr_is_no_error(tmp_path):
    """A shell that closed the output (`>&-`, `2>&-`: Python sees None): the command's results
    are all there and it exits 0 (a progress bar asked None whether it was a terminal, and the
    exit flushed None)."""
    py, out = sys.executable, tmp_path / "out"
    for redirect in (">&-", "2>&-"):
        res = subprocess.run(
            ["bash", "-c", f'"{py}" -m objtrack_cli run "{SAMPLE}" -o "{out}" --force {redirect}'],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert res.returncode == 0, (redirect, res.stderr)
        # a closed stream's number is not handed to an output file (the summary went into it)
        for name in ("objects.json", "run.json"):
            json.loads((out / name).read_text())
        assert all(json.loads(line) for line in (out / "decisions.jsonl").open())
        assert (out / "map.png").read_bytes()[:4] == b"\x89PNG"


def test_ctrl_c_while_the_exit_waits_for_a_thread_is_an_interrupt(tmp_path):
    """A finished command waits for the threads that are not daemons; a Ctrl-C meanwhile ends
    it as an interrupt (exit 130, its line), not with a traceback and a second wait."""
    prelude = (
        "import os, signal, threading, time\n"
        "def later():\n"
        "    time.sleep(1.0)\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    time.sleep(60)\n"
        "threading.Thread(target=later).start()\n"
    )
    res = _entry(tmp_path, ["--version"], prelude, timeout=50)
    assert res.returncode == 130, res.stderr
    assert "interrupted" in res.stderr and "Traceback" not in res.stderr
