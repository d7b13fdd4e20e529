"""`--executor ray`: the same bytes as the local pool, a failing bag reported, a killed worker
retried, Ctrl-C leaving nothing partial, compare identical. One local Ray instance (2 CPUs)
serves the whole module; the commands join it (in this process, or with --ray-address)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
from bagcuts import SAMPLE, three_bags
from conftest import YOLOX, need, objtrack_command
from typer.testing import CliRunner

ray = pytest.importorskip("ray", reason="--executor ray needs the [ray] extra (ray)")

from objtrack_cli.cli import app  # noqa: E402

pytestmark = pytest.mark.ray
runner = CliRunner()
OUTPUTS = ("objects.json", "decisions.jsonl", "objtrack.mcap")


@pytest.fixture(scope="module")
def cluster():
    """A local Ray instance with 2 CPUs for the module: its address."""
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="error")
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> list[Path]:
    return three_bags(tmp_path_factory.mktemp("fleet") / "bags")


def cli(*args):
    return runner.invoke(app, [str(a) for a in args])


def _lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


def _partials(root: Path) -> list[Path]:
    return [p for p in root.rglob(".*") if ".partial-" in p.name or ".old-" in p.name]


def test_ray_gives_the_bytes_of_the_local_pool_and_reports_a_failing_bag(
    cluster, bags, tmp_path, monkeypatch
):
    """Relative paths, from a folder that is not the workers' own: each worker takes them
    from the command's folder; the JSON lines, messages and bytes are the local pool's."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "in").mkdir()
    for b in bags:
        os.symlink(b, tmp_path / "in" / b.name)
    (tmp_path / "in" / "bad.mcap").write_bytes(b"not a bag at all")
    given = ["in/first.mcap", "./in/bad.mcap", "in/last.mcap"]
    flags = ["--json", "--preset", "paper"]
    local = cli("run", *given, "-o", "local", "-j", "2", *flags)
    res = cli("run", *given, "-o", "ray", "--executor", "ray", *flags)
    assert local.exit_code == res.exit_code == 3, res.output
    lines = _lines(res.stdout)
    assert len(lines) == 3 and {line["bag"] for line in lines} == set(given)
    by_bag = {line["bag"]: line for line in lines}
    assert [by_bag[g]["exit_code"] for g in given] == [0, 3, 0]
    bad = "./in/bad.mcap"
    assert "not a ROS1 bag" in by_bag[bad]["error"] and by_bag[bad]["ok"] is False
    assert by_bag[bad]["error"] == {x["bag"]: x for x in _lines(local.stdout)}[bad]["error"]
    assert by_bag[bad]["error"].startswith("in/bad.mcap: ")  # as given, not the worker's path
    assert "3 bags: 2 done, 1 failed" in res.stderr and "Traceback" not in res.output
    for name in ("first", "last"):
        for f in (*OUTPUTS, "map.png"):
            assert (tmp_path / "ray" / name / f).read_bytes() == (
                tmp_path / "local" / name / f
            ).read_bytes(), f"{name}/{f}"
    assert sorted(p.name for p in (tmp_path / "ray").iterdir()) == ["first", "last"]


def test_a_killed_worker_costs_one_retry_and_no_output(cluster, bags, tmp_path):
    """SIGKILL the worker that is writing a bag's output: Ray runs the bag again on another
    worker, which removes the dead one's temporary and writes the same bytes."""
    out = tmp_path / "ray"
    out.mkdir()
    seen: dict[str, set[int]] = {}  # bag name -> pids that wrote a temporary of it
    killed: list[int] = []
    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            for p in out.glob(".*.partial-*"):
                name, _, rest = p.name[1:].partition(".partial-")
                pid = int(rest.split(".")[1])
                seen.setdefault(name, set()).add(pid)
                if not killed:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
            time.sleep(0.002)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        res = cli("run", *bags, "-o", out, "--executor", "ray", "--json", "--no-plot")
    finally:
        stop.set()
        watcher.join()
    assert res.exit_code == 0, res.output
    assert killed, "no worker was caught writing"
    victim = next(name for name, pids in seen.items() if killed[0] in pids)
    assert len(seen[victim]) == 2, seen  # the killed attempt and one retry
    assert all(line["ok"] for line in _lines(res.stdout)) and len(_lines(res.stdout)) == 3
    ref = cli("run", *bags, "-o", tmp_path / "local", "-q", "--no-plot")
    assert ref.exit_code == 0
    for b in bags:
        for f in OUTPUTS:
            assert (out / b.stem / f).read_bytes() == (tmp_path / "local" / b.stem / f).read_bytes()
    assert _partials(out) == []


def test_url_bags_and_outputs_through_ray_workers(cluster, bags, tmp_path):
    """file:// URLs through Ray workers: each reads its bag in place (a file:// URL is the
    path it names) and writes its output there; objects and decisions as from the paths, and
    run.json names the URLs as given (memory:// is one process's own, see test_fleet.py)."""
    pytest.importorskip("fsspec", reason="URLs need the [remote] extra (fsspec)")
    urls = [b.as_uri() for b in bags]
    root = (tmp_path / "remote").as_uri()
    res = cli("run", *urls, "-o", root, "--executor", "ray", "--json", "--no-plot")
    assert res.exit_code == 0, res.output
    assert sorted(line["bag"] for line in _lines(res.stdout)) == sorted(urls)
    assert cli("run", *bags, "-o", tmp_path / "local", "-q", "--no-plot").exit_code == 0
    for b in bags:
        for f in ("objects.json", "decisions.jsonl"):
            got = (tmp_path / "remote" / b.stem / f).read_bytes()
            assert got == (tmp_path / "local" / b.stem / f).read_bytes()
        run = json.loads((tmp_path / "remote" / b.stem / "run.json").read_text())
        assert run["inputs"][0]["path"] == b.as_uri()
    assert _partials(tmp_path / "remote") == []


def test_compare_on_ray_writes_what_compare_writes_locally(cluster, bags, tmp_path):
    sweep = ["--alpha", "0,0.4,1", "--label-policy", "objectness,vote", "--preset", "paper,robust"]
    two = bags[:2]
    local = cli("compare", *two, "-o", tmp_path / "local", *sweep, "--json")
    res = cli("compare", *two, "-o", tmp_path / "ray", *sweep, "--json", "--executor", "ray")
    assert local.exit_code == res.exit_code == 0, res.output
    assert json.loads(res.stdout) == json.loads(local.stdout)
    for f in ("compare.csv", "compare.json", "compare.png"):
        assert (tmp_path / "ray" / f).read_bytes() == (tmp_path / "local" / f).read_bytes(), f
    rows = json.loads((tmp_path / "ray" / "compare.json").read_text())["rows"]
    assert len(rows) == 3 * 12 and "class_f1" in rows[0]  # 2 bags and (all); ground truth used


def test_compare_on_ray_goes_on_past_a_bag_it_cannot_read(cluster, bags, tmp_path):
    """As locally: the unreadable bag's error line, the other bag's rows, exit 3 (a Ray task
    returns collect's result as two objects: the error keeps that shape)."""
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a bag")
    args = [bags[0], bad, "--alpha", "0,1", "--json"]
    local = cli("compare", *args, "-o", tmp_path / "local")
    res = cli("compare", *args, "-o", tmp_path / "ray", "--executor", "ray")
    assert local.exit_code == res.exit_code == 3, res.output
    assert "bag 2/2: " in res.output and "bad.mcap" in res.output
    for f in ("compare.csv", "compare.json"):
        assert (tmp_path / "ray" / f).read_bytes() == (tmp_path / "local" / f).read_bytes(), f


def test_detect_on_ray_writes_what_detect_writes_locally(cluster, bags, tmp_path):
    model = need(YOLOX)
    two = bags[:2]
    local = cli("detect", *two, "-m", model, "-o", tmp_path / "local", "-q")
    res = cli("detect", *two, "-m", model, "-o", tmp_path / "ray", "--executor", "ray", "--json")
    assert local.exit_code == res.exit_code == 0, res.output
    assert {line["bag"] for line in _lines(res.stdout)} == {str(b) for b in two}
    for b in two:
        name = f"{b.stem}.jsonl"
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()


def test_more_gpus_or_cpus_than_a_node_has_is_exit_2(cluster, bags, tmp_path):
    # a replay of recorded detections runs no network: --ray-gpus-per-task asks nothing of it
    # (a config shared by detect and replay runs is usable on a CPU cluster)
    res = cli("run", bags[0], "-o", tmp_path / "r", "--executor", "ray", "--ray-gpus-per-task", "1")
    assert res.exit_code == 0, res.output
    model = need(YOLOX)
    gpus = ("--ray-gpus-per-task", "1")
    res = cli("run", bags[0], "-o", tmp_path / "o", "--executor", "ray", "-m", model, *gpus)
    assert res.exit_code == 2 and "no node of the Ray cluster" in res.output, res.output
    assert "the most: 0" in res.output
    # a detector's --threads are the CPUs its tasks ask for
    res = cli(
        "run", bags[0], "-o", tmp_path / "o", "--executor", "ray", "-m", model, "--threads", "3"
    )
    assert res.exit_code == 2 and "--threads 3" in res.output and "the most: 2" in res.output
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_cancels_the_tasks_and_leaves_no_partial_folder(cluster, tmp_path, sig):
    """The installed command joins the module's cluster (--ray-address); SIGINT (or a
    scheduler's SIGTERM, which ray.init had taken over: exit 1 with Ray's stack dump) while
    the workers write: exit 130, queued bags never start, running ones remove their
    temporaries."""
    given = []
    for i in range(4):
        given.append(tmp_path / f"bag{i}")
        os.symlink(SAMPLE, given[-1])
    out = tmp_path / "out"
    args = ["run", *given, "-o", out, "--executor", "ray", "--ray-address", cluster]
    proc = subprocess.Popen(
        [*objtrack_command(), *map(str, args), "--with-images"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not (out.exists() and list(out.glob(".*.partial-*"))):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.01)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    if not out.exists():  # no bag finished: the -o the command made went with it
        return
    assert _partials(out) == []
    done = sorted(p.name for p in out.iterdir())
    assert len(done) < len(given)  # it stopped early: the rest were cancelled
    for name in done:  # what finished before the signal is complete
        assert (out / name / "objects.json").exists() and (out / name / ".objtrack").exists()


def test_an_address_nothing_answers_at_is_exit_2_at_once(tmp_path):
    """--ray-address of a port nothing listens on (a typo, a cluster that is down): exit 2
    saying so within seconds; Ray itself retried for ever, printing its warnings."""
    import socket

    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = ["run", SAMPLE, "-o", tmp_path / "o", "--executor", "ray"]
    res = subprocess.run(
        [*objtrack_command(), *map(str, args), "--ray-address", f"127.0.0.1:{port}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2, res.stderr
    assert "nothing answers there" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "o").exists()
