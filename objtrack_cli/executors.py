"""Where the pieces of a batch run: in this process, a local process pool, or a Ray cluster.

cli/ and compare.py hand an Executor module-level functions with plain arguments (one bag,
or one bag's chunk of a sweep) and take the results back in completion order; nothing else
knows which executor runs them. `--executor local` (the default) imports no Ray at all.

Ray, in short: one task per piece; a task asks for 1 CPU (a detector's `--threads` when it
runs a model, `--ray-gpus-per-task` GPUs too); a worker lost mid-task is retried by Ray
(`max_retries`), which is safe because a piece writes its output atomically and the same
input gives the same bytes; a task's own error comes back as that error; Ctrl-C cancels
what is still queued or running, waits for the running pieces to remove their temporaries,
and stops the instance started for the command.
"""

from __future__ import annotations

import contextlib
import glob
import itertools
import os
import signal
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from objtrack_cli import interrupts
from objtrack_cli.errors import ConfigError, ObjtrackError

EXECUTORS = ("local", "ray")
RETRIES = 3  # Ray retries a task whose worker died this many times (retry_exceptions off)
CANCEL_GRACE_S = 20.0  # how long cancelled Ray tasks get to remove their temporaries


class TaskLostError(ObjtrackError):
    """The process running a piece died (killed, out of memory, its node lost) too often."""

    exit_code = 1
    task: Task | None = None  # the piece it was, set by the executor


@dataclass(frozen=True)
class ExecutorOptions:
    """How to run the pieces: `jobs` processes (local) or CPUs of the instance started for
    the command (ray; None: every CPU here), or a cap on tasks in flight on a given cluster."""

    kind: str = "local"
    jobs: int | None = None
    address: str | None = None
    gpus_per_task: float = 0.0
    cpus_per_task: int = 1  # of a task that runs the detector (its --threads)
    debug: bool = False

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ConfigError(f"unknown --executor {self.kind}; available: {', '.join(EXECUTORS)}")
        if not 0 <= self.gpus_per_task < float("inf"):  # NaN too: it acted as 0
            raise ConfigError(f"--ray-gpus-per-task must be 0 or more, got {self.gpus_per_task:g}")
        if self.kind == "local" and (self.address or self.gpus_per_task):
            flag = "--ray-address" if self.address else "--ray-gpus-per-task"
            raise ConfigError(f"{flag} needs --executor ray")


@dataclass(eq=False)
class Task:
    """One submitted piece; `keep`: its result is (big, small) and only `small` comes back
    to this process (the big part stays where it was made, for later pieces)."""

    fn: Callable
    args: tuple
    detector: bool = False
    keep: bool = False
    handle: object = None
    seq: int = field(default_factory=itertools.count().__next__)
    pool: object = None  # the local pool it was handed to (PoolExecutor)


class Executor:
    """submit() pieces, wait_any() for the next one finished: (task, result). A piece's
    own error is raised by wait_any as that error; a lost process as TaskLostError."""

    kind = "local"
    workers = 1  # pieces that run at once (for sizing chunks)
    window: int | None = None  # pieces to keep submitted at once (None: all)

    def __init__(self) -> None:
        self.pending: list[Task] = []

    def submit(self, fn: Callable, *args, detector: bool = False, keep: bool = False) -> Task:
        task = Task(fn, args, detector, keep)
        self._start(task)
        self.pending.append(task)
        return task

    def wait_any(self) -> tuple[Task, object]:
        raise NotImplementedError

    def _start(self, task: Task) -> None:
        pass

    def cancel(self, outputs: Iterable = ()) -> None:
        """Stop every piece not finished, leaving no partial output of theirs beside
        `outputs` (the pieces' output paths that this process can see)."""
        self.pending.clear()

    def close(self) -> None:
        pass


class SerialExecutor(Executor):
    """In this process, in order of submission (a run of one bag, `--jobs 1`)."""

    def wait_any(self) -> tuple[Task, object]:
        task = self.pending.pop(0)
        return task, task.fn(*task.args)


# A pool process told to stop (SIGTERM from cancel(), or SIGINT from the terminal's Ctrl-C)
# interrupts the piece it runs, whose atomic_output then removes its temporary, and starts
# no other: the pool hands a process the next piece before the first is done.
_child = {"running": False, "stopped": False}


def _child_stop(_signum, _frame) -> None:
    _child["stopped"] = True
    # Recorded too, as the command's own handler does: a piece's waits that poll the record
    # (pipeline.read_ahead's join of its reader) then give up instead of waiting for ever.
    interrupts.request()
    if _child["running"]:
        raise KeyboardInterrupt


def _child_init(command: int) -> None:
    for sig in interrupts.stop_signals():
        signal.signal(sig, _child_stop)
    import threading

    args = (command, os.getppid())
    threading.Thread(target=_orphan_watch, args=args, daemon=True).start()


ORPHAN_POLL_S = 0.5  # how soon a pool process notices that the command is gone


def _alive(pid: int) -> bool:
    """Whether process `pid` still exists (POSIX: signal 0; elsewhere: not known, True)."""
    if os.name != "posix":
        return True  # Windows' os.kill(pid, 0) is a Ctrl-C event, not a probe
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # EPERM: it exists
    return True


def _orphan_watch(command: int, parent: int) -> None:
    """A pool process whose command died (SIGKILL, the OOM killer, a hard kill by a job
    scheduler) stops: its piece as on cancel() (the temporary removed), then the process. Idle,
    it would otherwise wait for ever on a queue that other workers keep open, and go on to
    the queued bags first (seen: orphans writing every output, then hanging). The command is
    watched by its pid as well as by this process's parent: under forkserver (Python 3.14's
    default on Linux) the parent is the fork server, which outlives the command."""
    while os.getppid() == parent and _alive(command):
        time.sleep(ORPHAN_POLL_S)
    _child["stopped"] = True
    interrupts.request()
    if _child["running"]:
        os.kill(os.getpid(), signal.SIGTERM)  # _child_stop interrupts the piece
        deadline = time.monotonic() + CANCEL_GRACE_S
        while _child["running"] and time.monotonic() < deadline:
            time.sleep(0.05)
    os._exit(interrupts.EXIT_INTERRUPTED)


def _pooled(fn: Callable, *args):
    # `running` before the test of `stopped`: a stop landing between the two would otherwise
    # be seen by neither, and the piece would run to its end
    _child["running"] = True
    try:
        if _child["stopped"]:
            raise KeyboardInterrupt
        return fn(*args)
    finally:
        _child["running"] = False


class PoolExecutor(Executor):
    """`--jobs N` local processes (concurrent.futures). From its start to the end of close()
    this process holds the stop signals (interrupts.Held): wait_any() acts on them between
    its polls, close() once the pool is gone."""

    def __init__(self, jobs: int) -> None:
        super().__init__()

        self.workers = jobs
        self.deadline: float | None = None  # set by cancel(): when the workers must be gone
        self.attempts: dict[Task, int] = {}  # pieces run again after a pool process died
        # The command's handler (cli/app.py) raises KeyboardInterrupt wherever the signal lands.
        # Landing inside concurrent.futures or multiprocessing code, between a lock's acquire
        # and the `with` that releases it (wait()'s _AcquireFutures, Condition.__enter__ in a
        # Future's done()), it leaves that lock held for ever: the pool's manager thread then
        # blocks on it, and the shutdown that joins that thread never returns. So signals are
        # held, and acted on where no lock is held. A process forked meanwhile (a pool worker
        # before its initializer) treats a signal as _child_stop does.
        self.held = interrupts.Held(in_child=_child_stop)
        ok = False
        try:
            self.pool = self._new_pool()
            ok = True
        finally:
            if not ok:
                self.held.release()

    def _new_pool(self):
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(
            max_workers=self.workers, initializer=_child_init, initargs=(os.getpid(),)
        )

    def _start(self, task: Task) -> None:
        from concurrent.futures.process import BrokenProcessPool

        try:
            task.handle = self.pool.submit(_pooled, task.fn, *task.args)
        except BrokenProcessPool:  # a process died before this piece was handed out
            self._replace_pool()
            task.handle = self.pool.submit(_pooled, task.fn, *task.args)
        task.pool = self.pool

    def _replace_pool(self) -> None:
        old, self.pool = self.pool, self._new_pool()
        old.shutdown(wait=False, cancel_futures=True)

    def wait_any(self) -> tuple[Task, object]:
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        while True:
            self.held.act()  # a signal that came meanwhile: handled here, holding no lock
            interrupts.check()  # a swallowed Ctrl-C still stops the batch
            if not wait([t.handle for t in self.pending], interrupts.POLL_S, FIRST_COMPLETED)[0]:
                continue
            task = next(t for t in self.pending if t.handle.done())
            if not isinstance(task.handle.exception(), BrokenProcessPool):
                break
            self._again(task)  # raises for a piece that died too often
        self.pending.remove(task)
        return task, task.handle.result()

    def _again(self, broken: Task) -> None:
        """A pool process died (the OOM killer, kill -9): concurrent.futures fails every
        piece of the pool with it, those of the healthy processes and those not yet started
        too. They run again in a fresh pool, as Ray runs a lost task again (its temporary
        is removed by the next run of its output: its process is gone); a piece whose pool
        broke RETRIES times is lost. Each piece is charged, the dead one's neighbours too:
        which process ran which piece is not known here. A piece of a pool replaced already
        (its failure seen late) runs again in the current pool, which stays."""
        from concurrent.futures.process import BrokenProcessPool

        err = broken.handle.exception()
        suspects = [broken]
        if broken.pool is self.pool:
            self._replace_pool()
            suspects = [
                t
                for t in self.pending
                if t.handle.done() and isinstance(t.handle.exception(), BrokenProcessPool)
            ]  # the others of the old pool, failed later, come one at a time
        lost = None
        for t in suspects:
            self.attempts[t] = self.attempts.get(t, 0) + 1
            if self.attempts[t] <= RETRIES:
                self._start(t)
            elif lost is None:  # one at a time: the others are raised as they are seen
                lost = t
        if lost is not None:
            self.pending.remove(lost)
            raise _lost(lost, f"a worker process died ({RETRIES} retries): {err}")

    def cancel(self, outputs: Iterable = ()) -> None:
        """Queued pieces never start; running ones are interrupted (see _child_stop), and
        this process waits for them to remove their temporaries (close() then waits for the
        workers to end, until the same deadline)."""

        self.deadline = time.monotonic() + CANCEL_GRACE_S
        for t in self.pending:
            t.handle.cancel()
        for proc in self._processes():
            with contextlib.suppress(OSError, ValueError):
                proc.terminate()  # multiprocessing's: no signal to a pid it has reaped
        self.pending.clear()
        settle(outputs, self.deadline)

    def _processes(self) -> list:
        return list((getattr(self.pool, "_processes", None) or {}).values())

    def close(self) -> None:
        """The pool shut down and its workers gone, then a signal that came meanwhile acted
        on. After cancel(), workers still there at its deadline (stuck in a piece or in their
        exit) are killed: the command must end, and its stderr, which they share, close."""

        try:
            workers = self._processes()
            manager = getattr(self.pool, "_executor_manager_thread", None)
            self.pool.shutdown(wait=self.deadline is None, cancel_futures=True)
            if self.deadline is not None and manager is not None:
                manager.join(max(self.deadline - time.monotonic(), 1.0))
                if manager.is_alive():
                    for proc in workers:
                        with contextlib.suppress(OSError, ValueError):
                            proc.kill()  # as terminate() in cancel: never a reused pid
                    manager.join(5.0)  # it reaps them (multiprocessing joins its own)
        finally:
            self.held.release()
        self.held.act()


def _lost(task: Task, message: str) -> TaskLostError:
    err = TaskLostError(message)
    err.task = task
    return err


RAY_CONNECT_S = 5.0  # how long a cluster's head may take to answer a connection


def _refuse_unreachable(address: str) -> None:
    """A `host:port` that nothing answers at (a port typo, a cluster that is down): Ray itself
    retries for ever, printing its own warnings every 5 s, and a Ctrl-C took ~30 s to act."""
    import socket

    host, sep, port = address.rpartition(":")
    if not sep or "://" in address or not port.isdigit() or not host:
        return  # "auto", "local", ray://: Ray's own words
    if ":" in host and not host.startswith("["):
        return  # a bare IPv6 address without a port: Ray's own words
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_S):
            return
    except socket.gaierror as err:
        raise ConfigError(
            f"cannot join the Ray cluster at {address}: cannot resolve the host name "
            f"{host!r} ({err.strerror or err})"
        ) from None
    except OSError as err:
        raise ConfigError(
            f"cannot join the Ray cluster at {address}: nothing answers there within "
            f"{RAY_CONNECT_S:g} s ({err.strerror or err}); is the head node up "
            "(`ray start --head`), and is the port its GCS port (default 6379)?"
        ) from None


def import_ray():
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "--executor ray needs Ray, which is not installed: pip install 'objtrack[ray]'"
        ) from None
    return ray


def _in_worker(fn: Callable, gpu: bool, *args):
    """A piece on a Ray worker: the detector is told whether this task holds a GPU
    (io/detectors.py reads OBJTRACK_GPU), then fn runs as it would here."""
    if gpu:
        os.environ["OBJTRACK_GPU"] = "1"
    else:
        os.environ.pop("OBJTRACK_GPU", None)
    return fn(*args)


class RayExecutor(Executor):
    """Ray tasks on the cluster at `address` (else RAY_ADDRESS, else a local instance started
    for the command with `jobs` CPUs); a Ray that this process already joined is used as is."""

    kind = "ray"

    def __init__(self, opts: ExecutorOptions) -> None:
        super().__init__()
        ray = self.ray = import_ray()
        self.opts = opts
        self.owned = False
        address = opts.address or os.environ.get("RAY_ADDRESS") or "local"
        if not ray.is_initialized():
            import logging

            kw: dict = {
                "include_dashboard": False,
                "log_to_driver": opts.debug,
                "logging_level": logging.ERROR,
                "configure_logging": True,
            }
            if address == "local":  # --jobs bags at once, each with the CPUs it asks for
                kw["num_cpus"] = (opts.jobs or os.cpu_count() or 1) * opts.cpus_per_task
                # Ray runs its workers at nice 15 (background work on a cluster node); here
                # they are the command's own work, so they run as the command does.
                os.environ.setdefault("RAY_worker_niceness", "0")
            _refuse_unreachable(address)
            # ray.init puts its own SIGTERM handler in place of objtrack's (it exits 1 with
            # a stack dump): the command's is put back, so a scheduler's SIGTERM is exit 130
            # with the temporaries removed, as without Ray
            term = signal.getsignal(signal.SIGTERM)
            try:
                ray.init(address=address, **kw)
            except (ConnectionError, ValueError, RuntimeError) as err:
                raise ConfigError(f"cannot join the Ray cluster at {address}: {err}") from None
            except Exception as err:  # Ray raises a bare Exception when its node cannot start
                if type(err) is not Exception:
                    raise  # a bug (ours or Ray's): the internal error it is
                where = "start a local Ray" if address == "local" else f"join Ray at {address}"
                first = (str(err).splitlines() or ["no message"])[0][:300]
                raise ConfigError(
                    f"cannot {where}: {first} (Ray keeps its files in RAY_TMPDIR, default "
                    "/tmp/ray: is that folder writable and not full?)"
                ) from None
            finally:
                if term is not None and signal.getsignal(signal.SIGTERM) is not term:
                    signal.signal(signal.SIGTERM, term)
            self.owned = True
        ok = False
        try:
            resources = ray.cluster_resources()
            self.workers = max(1, int(resources.get("CPU", 1)))
            if opts.jobs:  # on a cluster: no more than --jobs pieces at once
                self.window, self.workers = opts.jobs, min(opts.jobs, self.workers)
            # A task asking more than any one node has would wait for ever: refuse it now.
            nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
            cpus = max((n.get("CPU", 0.0) for n in nodes), default=0.0)
            gpus = max((n.get("GPU", 0.0) for n in nodes), default=0.0)
            if opts.gpus_per_task and gpus < opts.gpus_per_task:
                raise ConfigError(
                    f"--ray-gpus-per-task {opts.gpus_per_task:g}: no node of the Ray cluster "
                    f"at {address} has that many GPUs (the most: {gpus:g})"
                )
            if cpus < opts.cpus_per_task:
                raise ConfigError(
                    f"--threads {opts.cpus_per_task}: each task asks for that many CPUs, and no "
                    f"node of the Ray cluster at {address} has them (the most: {cpus:g})"
                )
            ok = True
        finally:
            if not ok:
                self.close()
        self.remote = ray.remote(_in_worker)

    def _start(self, task: Task) -> None:
        gpu = task.detector and self.opts.gpus_per_task > 0
        options = {
            "num_cpus": self.opts.cpus_per_task if task.detector else 1,
            "num_gpus": self.opts.gpus_per_task if gpu else 0,
            "max_retries": RETRIES,
            "retry_exceptions": False,
            "name": f"objtrack.{task.fn.__name__}",
        }
        if task.keep:
            options["num_returns"] = 2
        task.handle = self.remote.options(**options).remote(task.fn, gpu, *task.args)

    @staticmethod
    def _waited(task: Task):
        return task.handle[1] if task.keep else task.handle

    def wait_any(self) -> tuple[Task, object]:
        ray = self.ray
        by_ref = {self._waited(t): t for t in self.pending}
        ready, _ = ray.wait(list(by_ref), num_returns=1)
        task = by_ref[ready[0]]
        self.pending.remove(task)
        try:
            value = ray.get(ready[0])
        except ray.exceptions.RayTaskError as err:
            if isinstance(err.cause, Exception):
                raise err.cause from None  # the piece's own error, as a local run raises it
            raise _lost(task, f"a Ray task failed: {err}") from None
        except ray.exceptions.RayError as err:
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise _lost(
                task, f"the Ray worker running it was lost ({RETRIES} retries): {first}"
            ) from None
        return task, ((task.handle[0], value) if task.keep else value)

    def cancel(self, outputs: Iterable = ()) -> None:
        """Queued tasks never start; running ones get KeyboardInterrupt (atomic_output then
        removes their temporaries), and this process waits for that: Ray may report a task
        cancelled before its worker is done, and the workers of a job that ends are killed.
        Those still running after the grace are killed, and what they left is removed."""

        ray = self.ray
        refs = [self._waited(t) for t in self.pending]
        self.pending.clear()
        if not refs:
            return
        deadline = time.monotonic() + CANCEL_GRACE_S
        for ref in refs:
            with contextlib.suppress(ray.exceptions.RayError, ValueError):
                ray.cancel(ref, force=False)
        with contextlib.suppress(ray.exceptions.RayError):
            ray.wait(refs, num_returns=len(refs), timeout=CANCEL_GRACE_S)
        if settle(outputs, deadline):
            return
        for ref in refs:  # a task that finished meanwhile is left as it is
            with contextlib.suppress(ray.exceptions.RayError, ValueError):
                ray.cancel(ref, force=True)
        settle(outputs, time.monotonic() + 5.0)

    def close(self) -> None:
        if self.owned:
            self.owned = False
            self.ray.shutdown()


def settle(outputs: Iterable, deadline: float) -> bool:
    """Wait until no temporary is left beside these output paths (URLs: not seen from here),
    removing those whose process is gone (io/outdir.clean_stale); whether none is left."""

    from objtrack_cli.io.outdir import clean_stale, temp_name
    from objtrack_cli.remote import is_url

    places = {(Path(o).absolute().parent, Path(o).name) for o in outputs if not is_url(o)}
    while True:
        left = []
        for parent, name in places:
            clean_stale(parent, name)
            left += list(parent.glob(f".{glob.escape(temp_name(name))}.partial-*"))
        if not left or time.monotonic() >= deadline:
            return not left
        time.sleep(0.05)


@contextlib.contextmanager
def executor_for(
    opts: ExecutorOptions, work: int = 1, outputs: Iterable = ()
) -> Iterator[Executor]:
    """The executor asked for; on any error or Ctrl-C its unfinished pieces are cancelled
    (and their temporaries beside `outputs` gone) before the error goes on."""
    if opts.kind == "ray":
        ex: Executor = RayExecutor(opts)
    elif (opts.jobs or 1) > 1 and work > 1:
        ex = PoolExecutor(min(opts.jobs or 1, work))
    else:
        ex = SerialExecutor()
    ok = False
    try:
        yield ex
        ok = True
    finally:
        try:
            if not ok:
                ex.cancel(outputs)
            ex.close()  # may raise KeyboardInterrupt: a signal that came meanwhile
        finally:
            if not ok:
                # A worker interrupted in the instant between making its temporary and
                # guarding it cannot remove it; once the workers are gone (close), such
                # leftovers are.
                settle(outputs, 0.0)


def each(
    ex: Executor,
    fn: Callable,
    items: Iterable[tuple],
    *,
    detector: bool = False,
    lost: Callable[[int, TaskLostError], object] | None = None,
    window: int | None = None,
) -> Iterator[tuple[int, object]]:
    """fn(*item) for every item, as pieces of `ex`: (index, result) in completion order.
    A piece whose process was lost gives `lost(index, error)` (None: the error is raised);
    `window` caps the pieces submitted and not finished."""
    todo = deque(enumerate(items))
    running: dict[Task, int] = {}
    while todo or running:
        while todo and (window is None or len(running) < window):
            i, args = todo.popleft()
            running[ex.submit(fn, *args, detector=detector)] = i
        try:
            task, result = ex.wait_any()
        except TaskLostError as err:
            if lost is None or err.task not in running:
                raise
            i = running.pop(err.task)
            yield i, lost(i, err)
            continue
        yield running.pop(task), result
