"""Batches without Ray: bags and outputs named by fsspec URLs (memory:// here: in this
process), the executor's flags and its messages when Ray or fsspec is missing."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from bagcuts import three_bags
from typer.testing import CliRunner

from objtrack_cli.cli import app

runner = CliRunner()
OUTPUTS = ("objects.json", "decisions.jsonl", "objtrack.mcap")


def cli(*args):
    return runner.invoke(app, [str(a) for a in args])


def _lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


@pytest.fixture
def memfs():
    fsspec = pytest.importorskip("fsspec", reason="URLs need the [remote] extra (fsspec)")
    fs = fsspec.filesystem("memory")

    def clear():
        for root in ("/bags", "/out"):
            if fs.exists(root):
                fs.rm(root, recursive=True)

    clear()
    yield fs
    clear()


def test_memory_urls_in_and_out_give_the_bytes_of_local_paths(tmp_path, memfs):
    """Bags copied here from URLs, outputs uploaded after: the same objects and decisions as
    the same bags on disk; run.json names the URLs; the fetched copies are gone."""
    bags = three_bags(tmp_path / "bags")
    for b in bags:
        memfs.put(str(b), f"/bags/{b.name}")
        memfs.put(str(b) + ".gt.json", f"/bags/{b.name}.gt.json")
    res = cli("run", *bags, "-o", tmp_path / "local", "-q", "--no-plot", "--preset", "paper")
    assert res.exit_code == 0, res.output
    fetched_before = set(_fetch_dirs())
    urls = [f"memory://bags/{b.name}" for b in bags]
    res = cli("run", *urls, "-o", "memory://out", "--json", "--no-plot", "--preset", "paper")
    assert res.exit_code == 0, res.output
    lines = _lines(res.stdout)
    assert [line["bag"] for line in lines] == urls and all(line["ok"] for line in lines)
    for b in bags:
        name = b.stem
        for f in ("objects.json", "decisions.jsonl"):
            assert memfs.cat(f"/out/{name}/{f}") == (tmp_path / "local" / name / f).read_bytes()
        run = json.loads(memfs.cat(f"/out/{name}/run.json"))
        assert run["inputs"][0]["path"] == f"memory://bags/{b.name}"
        assert run["summary"]["out"] == f"memory://out/{name}"
        assert (
            run["inputs"][0]["sha256"]
            == json.loads((tmp_path / "local" / name / "run.json").read_text())["inputs"][0][
                "sha256"
            ]
        )
    assert sorted(p.rsplit("/", 1)[-1] for p in memfs.ls("/out", detail=False)) == sorted(
        b.stem for b in bags
    )  # nothing partial beside them
    assert set(_fetch_dirs()) == fetched_before  # the local copies were removed


def _fetch_dirs() -> list[str]:
    import tempfile

    tmp = Path(tempfile.gettempdir())
    return [p.name for k in ("fetch", "stage") for p in tmp.glob(f"objtrack-{k}-*")]


def test_memory_url_outputs_are_refused_replaced_and_never_partial(tmp_path, memfs):
    bag = three_bags(tmp_path / "bags")[0]
    memfs.put(str(bag), "/bags/a.mcap")
    url = "memory://out/a"
    assert cli("run", "memory://bags/a.mcap", "-o", url, "-q", "--no-plot").exit_code == 0
    first = memfs.cat("/out/a/objects.json")
    res = cli("run", "memory://bags/a.mcap", "-o", url, "-q", "--no-plot")
    assert res.exit_code == 6 and "--force" in res.output
    res = cli("run", "memory://bags/a.mcap", "-o", url, "-q", "--no-plot", "--preset", "paper")
    assert res.exit_code == 6
    res = cli("run", "memory://bags/a.mcap", "-o", url, "-q", "--no-plot", "--force")
    assert res.exit_code == 0 and memfs.cat("/out/a/objects.json") == first
    # A failing bag leaves its output URL as it was, with nothing beside it.
    res = cli("run", "memory://bags/a.mcap", "-o", "memory://out/b", "--detections-topic", "/no")
    assert res.exit_code == 5 and "Traceback" not in res.output  # a detections topic not there
    assert "memory://bags/a.mcap: no topic '/no'" in res.output  # the URL, not the local copy
    assert memfs.ls("/out", detail=False) == ["/out/a"]
    # Someone else's folder is never replaced, even with --force.
    memfs.pipe("/out/theirs/notes.txt", b"keep")
    res = cli("run", "memory://bags/a.mcap", "-o", "memory://out/theirs", "--force", "-q")
    assert res.exit_code == 6 and "not written by objtrack" in res.output
    assert memfs.cat("/out/theirs/notes.txt") == b"keep"
    res = cli("run", "memory://bags/missing.mcap", "-o", "memory://out/m")
    assert res.exit_code == 3 and "no such file" in res.output


def test_what_a_killed_worker_left_is_removed_by_the_next_run(tmp_path, memfs):
    """A worker SIGKILLed while it uploads (or holds a fetched bag) leaves names with its host
    and pid; the next run on the host removes those whose process is gone."""
    import tempfile

    from objtrack_cli.remote import _HOST

    bag = three_bags(tmp_path / "bags")[0]
    memfs.put(str(bag), "/bags/a.mcap")
    dead = 4_194_304 + 12345  # above Linux's largest pid: no such process
    memfs.pipe(f"/out/.a.partial-{_HOST}.{dead}.0badc0de/objects.json", b"half")
    memfs.pipe(f"/out/.a.partial-otherhost.{dead}.0badc0de/objects.json", b"not ours")
    stale = Path(tempfile.gettempdir()) / f"objtrack-fetch-{_HOST}.{dead}.x"
    stale.mkdir()
    (stale / "a.mcap").write_bytes(b"copy")
    res = cli("run", "memory://bags/a.mcap", "-o", "memory://out/a", "-q", "--no-plot")
    assert res.exit_code == 0, res.output
    assert not stale.exists()
    left = sorted(p.rsplit("/", 1)[-1] for p in memfs.ls("/out", detail=False))
    assert left == [f".a.partial-otherhost.{dead}.0badc0de", "a"]  # another host's: its own


def test_bags_bar_counts_bags_and_failures(monkeypatch):
    from objtrack_cli.cli.progress import BagsBar

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    with BagsBar(False, "run on ray", 3) as bar:
        bar.advance(True)
        bar.advance(False)
        task = bar.bar.tasks[0]
        assert (task.completed, task.total, task.fields["failed"]) == (2, 3, "(1 failed)")
    with BagsBar(True, "run", 3) as bar:  # --quiet: nothing drawn
        bar.advance(True)
        assert not bar.enabled


def test_local_pool_batch_with_a_failing_bag_in_the_middle(tmp_path):
    first, _, last = three_bags(tmp_path / "bags")
    bad = tmp_path / "bags" / "bad.mcap"
    bad.write_bytes(b"not a bag")
    given = [first, bad, last]
    res = cli("run", *given, "-o", tmp_path / "o", "-j", "2", "--json", "--no-plot")
    assert res.exit_code == 3, res.output
    by_bag = {line["bag"]: line for line in _lines(res.stdout)}
    assert [by_bag[str(g)]["exit_code"] for g in given] == [0, 3, 0]
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["first", "last"]


def test_executor_flags_are_checked_before_any_work(tmp_path):
    bag = three_bags(tmp_path / "bags")[0]
    out = tmp_path / "o"
    for args, words in (
        (["--executor", "dask"], "unknown --executor dask"),
        (["--ray-address", "10.0.0.1:6379"], "--ray-address needs --executor ray"),
        (["--ray-gpus-per-task", "1"], "--ray-gpus-per-task needs --executor ray"),
        (["--executor", "ray", "--ray-gpus-per-task", "-1"], "must be 0 or more"),
        (["--executor", "ray", "--ray-gpus-per-task", "nan"], "must be 0 or more"),
    ):
        res = cli("run", bag, "-o", out, *args)
        assert res.exit_code == 2, res.output
        assert words in res.output and "Traceback" not in res.output
    assert not out.exists()


def test_ray_or_fsspec_missing_is_exit_2_saying_what_to_install(tmp_path, monkeypatch):
    bag = three_bags(tmp_path / "bags")[0]
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    res = cli("run", bag, "-o", tmp_path / "o", "--executor", "ray")
    assert res.exit_code == 2 and "pip install 'objtrack[ray]'" in res.output, res.output
    res = cli("compare", bag, "-o", tmp_path / "c", "--executor", "ray")
    assert res.exit_code == 2 and "objtrack[ray]" in res.output, res.output
    monkeypatch.setitem(sys.modules, "fsspec", None)
    monkeypatch.setitem(sys.modules, "fsspec.core", None)
    res = cli("run", "s3://bucket/bag.mcap", "-o", tmp_path / "o")
    assert res.exit_code == 2 and "pip install 'objtrack[remote]'" in res.output, res.output
    assert not (tmp_path / "o").exists() and not (tmp_path / "c").exists()


def test_a_gpu_task_needs_onnxruntime_with_cuda(monkeypatch):
    """A Ray task given a GPU uses onnxruntime's CUDA provider, or says what to install."""
    import onnxruntime as ort

    from objtrack_cli.errors import DetectorError
    from objtrack_cli.io.detectors import providers

    assert providers(ort) == ["CPUExecutionProvider"]
    monkeypatch.setenv("OBJTRACK_GPU", "1")
    if "CUDAExecutionProvider" in ort.get_available_providers():
        assert providers(ort)[0] == "CUDAExecutionProvider"
    else:
        with pytest.raises(DetectorError, match="onnxruntime-gpu"):
            providers(ort)


def _pool_batch_writing(tmp_path, bags: int, **popen):
    """`run` of `bags` links to the sample with -j 2 (slowed by --with-images), started as a
    process and returned once a pool process writes its first temporary: (process, -o, bags)."""
    import os
    import subprocess
    import time

    from bagcuts import SAMPLE
    from conftest import objtrack_command

    given = []
    for i in range(bags):
        given.append(tmp_path / f"bag{i}")
        os.symlink(SAMPLE, given[-1])
    out = tmp_path / "out"
    args = ["run", *given, "-o", out, "-j", "2", "--with-images"]
    popen = {"stderr": subprocess.PIPE, "text": True, **popen}
    proc = subprocess.Popen([*objtrack_command(), *map(str, args)], cwd=tmp_path, **popen)
    deadline = time.monotonic() + 60
    while not (out.exists() and list(out.glob(".*.partial-*"))):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.01)
    return proc, out, given


@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_sigterm_stops_the_local_pool_with_nothing_partial(tmp_path, name):
    """SIGTERM (or SIGHUP: the terminal or SSH session closed) while two pool processes
    write: exit 130, no temporary left, and the bags not started (one is already handed to a
    process by then) never run. A hang-up used to kill the command outright and leave its
    workers running the queued bags as orphans."""
    import signal

    sig = getattr(signal, name, None)
    if sig is None:
        pytest.skip(f"no {name} on this platform")
    proc, out, _ = _pool_batch_writing(tmp_path, 5)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    # Nothing partial, and nothing finished: the signal came as the first bag started, and
    # the bag already handed to a process was not run after it (the -o it made is gone too).
    assert not out.exists() or list(out.iterdir()) == []


def test_pool_processes_do_not_outlive_a_killed_command(tmp_path):
    """The command SIGKILLed (the OOM killer, a scheduler's hard kill) while two pool
    processes write: they stop within seconds, their temporaries removed, and run none of
    the queued bags (they used to finish every bag, then wait for ever)."""
    import os
    import signal
    import subprocess
    import time

    # its workers are found by the session once the command is gone
    proc, out, given = _pool_batch_writing(
        tmp_path, 6, stderr=subprocess.DEVNULL, start_new_session=True
    )
    proc.kill()
    proc.wait(timeout=10)

    def session_alive() -> bool:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return False
        return True

    deadline = time.monotonic() + 30
    while session_alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    alive = session_alive()
    if alive:
        os.killpg(proc.pid, signal.SIGKILL)
    assert not alive, "pool processes outlived the command"
    assert not list(out.glob(".*.partial-*")), list(out.iterdir())
    assert len(list(out.iterdir())) < len(given)


def test_compare_counts_its_settings_on_a_terminal(monkeypatch, tmp_path):
    """compare's bar counts (bag, setting) pairs as they are evaluated, up to the total."""
    from objtrack_cli.cli.progress import BagsBar

    seen = []
    real = BagsBar.advance

    def advance(self, ok=True, n=1):
        real(self, ok, n)
        seen.append((self.done, self.total, self.unit))

    monkeypatch.setattr(BagsBar, "advance", advance)
    sample = Path(__file__).resolve().parents[1] / "sample_data" / "room_loop"
    res = cli("compare", str(sample), "--alpha", "0:1:0.25", "-o", str(tmp_path / "c"))
    assert res.exit_code == 0, res.output
    assert seen == [(i, 5, "settings") for i in range(1, 6)], seen


def test_an_output_url_never_replaces_an_input_url(tmp_path, memfs):
    bags = three_bags(tmp_path / "bags")
    memfs.put(str(bags[0]), f"/bags/{bags[0].name}")
    url = f"memory://bags/{bags[0].name}"
    before = memfs.cat(f"/bags/{bags[0].name}")
    for out in (url, "memory://bags", f"{url}/inside"):
        res = cli("run", url, "-o", out, "--force", "-q", "--no-plot")
        assert res.exit_code == 6, (out, res.output)
        assert "input" in res.output, res.output
    assert memfs.cat(f"/bags/{bags[0].name}") == before


@pytest.fixture
def command_handlers(monkeypatch):
    """SIGINT and SIGTERM handled as `objtrack` handles them (cli/app.py: KeyboardInterrupt
    where the signal lands), for this test only."""
    import importlib
    import signal

    from objtrack_cli import interrupts

    monkeypatch.setattr(interrupts, "requested", False)
    handler = importlib.import_module("objtrack_cli.cli.app")._interrupt
    saved = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, old in saved.items():
        signal.signal(sig, old)


def _sleep_in_pool(path: str) -> None:
    """A piece that says it runs (its pid in `path`), then runs until it is interrupted."""
    import os
    import time

    Path(path).write_text(str(os.getpid()))
    time.sleep(120)


def _wait_for(paths: list[Path]) -> None:
    import time

    deadline = time.monotonic() + 60
    while not all(p.exists() for p in paths):
        assert time.monotonic() < deadline, "the pool's pieces never started"
        time.sleep(0.01)


def test_a_stop_landing_inside_the_pools_wait_leaves_none_of_its_locks_held(
    tmp_path, monkeypatch, command_handlers
):
    """A SIGTERM that lands while concurrent.futures.wait holds the first of the futures'
    locks (seen once as a run that never ended): before, the handler's KeyboardInterrupt
    left that lock held, and the pool's manager thread, which needs it to hand back a
    result, blocked for ever (and the shutdown joining it). Now the signal is acted on
    between wait()'s polls."""
    import signal
    from concurrent.futures import _base

    from objtrack_cli.executors import PoolExecutor

    ex = PoolExecutor(2)
    held = []
    try:
        marks = [tmp_path / f"piece{i}" for i in range(2)]
        tasks = [ex.submit(_sleep_in_pool, str(m)) for m in marks]
        _wait_for(marks)

        def enter(self):  # _AcquireFutures.__enter__, with the signal landing in it
            for i, future in enumerate(self.futures):
                future._condition.acquire()
                if i == 0:
                    signal.raise_signal(signal.SIGTERM)

        monkeypatch.setattr(_base._AcquireFutures, "__enter__", enter)
        with pytest.raises(KeyboardInterrupt):
            ex.wait_any()
        monkeypatch.undo()
        held = [t for t in tasks if t.handle._condition._is_owned()]
        for t in held:  # so that the pool can still be shut down here when one was
            while t.handle._condition._is_owned():
                t.handle._condition.release()
    finally:
        ex.cancel()
        ex.close()
    assert held == []


def test_a_second_stop_while_the_pool_stops_leaves_no_worker_behind(
    tmp_path, monkeypatch, command_handlers
):
    """SIGTERM twice: before, the second one's KeyboardInterrupt, landing while cancel()
    waited for the pieces' temporaries to go, skipped the pool's shutdown, so its workers
    (told to stop, waiting for their next piece) outlived the command, holding its stderr
    open: whoever waited for that (a test's communicate()) waited for ever. Now the pool is
    shut down, its workers gone, and the second stop still ends the command."""
    import os
    import signal

    from objtrack_cli import executors
    from objtrack_cli.io import outdir

    out = tmp_path / "out"
    partial = tmp_path / f".out.partial-{outdir._HOST}.{os.getpid()}.x"  # this live process's
    real_clean_stale = outdir.clean_stale
    calls = []

    def clean_stale(parent, name):  # the second signal lands in cancel()'s wait
        calls.append(name)
        if len(calls) == 1:
            signal.raise_signal(signal.SIGTERM)
        elif partial.exists():
            partial.rmdir()  # the piece's temporary goes, as a stopped piece's does
        return real_clean_stale(parent, name)

    monkeypatch.setattr(outdir, "clean_stale", clean_stale)
    marks = [tmp_path / f"piece{i}" for i in range(2)]
    workers = []
    with (
        pytest.raises(KeyboardInterrupt),
        executors.executor_for(executors.ExecutorOptions(jobs=2), 2, [out]) as ex,
    ):
        for m in marks:
            ex.submit(_sleep_in_pool, str(m))
        _wait_for(marks)
        workers = list(ex.pool._processes.values())
        partial.mkdir()
        raise KeyboardInterrupt  # the first stop, as wait_any() raises it
    alive = [p.pid for p in workers if p.is_alive()]
    ex.pool.shutdown(wait=True, cancel_futures=True)  # before: the workers stop only now
    assert len(workers) == 2 and alive == [], alive
    assert not partial.exists()


def test_force_keeps_a_url_output_that_also_holds_the_users_files(memfs):
    """The rule of local outputs holds for URLs: --force replaces an output folder only when
    it holds nothing but what the command writes (notes.txt was deleted)."""
    from conftest import ROOT

    sample = ROOT / "sample_data" / "room_loop"
    assert cli("run", sample, "-o", "memory://out/x", "-q", "--no-plot").exit_code == 0
    memfs.pipe("/out/x/notes.txt", b"mine")
    res = cli("run", sample, "-o", "memory://out/x", "-q", "--no-plot", "--force")
    assert res.exit_code == 6 and "notes.txt" in res.output, res.output
    assert memfs.cat("/out/x/notes.txt") == b"mine"
    memfs.rm("/out/x/notes.txt")
    assert cli("run", sample, "-o", "memory://out/x", "-q", "--no-plot", "--force").exit_code == 0


def test_a_killed_pool_process_costs_no_bag(tmp_path):
    """One of two pool processes SIGKILLed mid-batch (the OOM killer): concurrent.futures
    fails every piece of the pool with it, and the whole batch failed; the pieces now run
    again in a fresh pool, and every bag finishes, with no temporary left."""
    import os
    import signal
    import subprocess

    proc, out, given = _pool_batch_writing(tmp_path, 4, stdout=subprocess.DEVNULL)
    children = subprocess.run(
        ["pgrep", "-P", str(proc.pid)], capture_output=True, text=True
    ).stdout.split()
    if not children:
        proc.kill()
        pytest.skip("no pool process found (pgrep)")
    os.kill(int(children[0]), signal.SIGKILL)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert sorted(p.name for p in out.iterdir()) == [g.name for g in given]


def _die() -> None:
    import os
    import signal

    os.kill(os.getpid(), signal.SIGKILL)


def _square(x: int) -> int:
    return x * x


def test_the_pool_survives_a_process_that_keeps_dying():
    """A piece whose process dies every time (a segfault, the OOM killer) is lost after its
    retries, a piece submitted to the broken pool is handed to a fresh one (submit raised
    BrokenProcessPool), and a finished piece is never run twice."""
    import time

    from objtrack_cli.executors import RETRIES, PoolExecutor, TaskLostError

    ex = PoolExecutor(1)
    try:
        dying = ex.submit(_die)
        deadline = time.monotonic() + 30
        while not getattr(ex.pool, "_broken", False) and time.monotonic() < deadline:
            time.sleep(0.02)
        late = ex.submit(_square, 7)  # into the broken pool
        results, lost = {}, []
        while ex.pending:
            try:
                task, value = ex.wait_any()
                results[task] = value
            except TaskLostError as err:
                lost.append(err.task)
        assert lost == [dying] and ex.attempts[dying] == RETRIES + 1
        assert results == {late: 49}
    finally:
        ex.close()
