"""Whether the user asked the command to stop (Ctrl-C, SIGTERM).

The handler (cli/app.py) raises KeyboardInterrupt where the signal lands, and also records it
here: a signal that lands in a finalizer (a generator being closed, a __del__) has its
KeyboardInterrupt swallowed by Python ("Exception ignored in ..."), so the frame loops check
the record too, and a command that finishes after one is still an interrupted command.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

EXIT_INTERRUPTED = 130  # the code of an interrupted command (README: exit codes)
requested = False
announced = False  # the command said so (its one line printed)


def request() -> None:
    global requested
    requested = True


def check() -> None:
    """Raise KeyboardInterrupt if a stop was asked for (a swallowed one included)."""
    if requested:
        raise KeyboardInterrupt


POLL_S = 0.1  # how soon a swallowed stop ends a wait on another thread


class Held:
    """Stop signals (stop_signals) recorded, not handled, from now until `release()`; `act()`
    calls the handler of the first that came, where the caller says it is safe. `note`: a
    recorded signal also counts as asked for (`request()`), so that the command's checks see
    it even if `act()` never comes. `in_child`: what a process forked meanwhile (it inherits
    the recorder) does with a signal instead."""

    def __init__(self, note: bool = False, in_child: Callable | None = None) -> None:
        import os
        import signal
        import threading

        self.pid = os.getpid()
        self.came: int | None = None
        self.saved: dict[int, Callable] = {}
        self.note, self.in_child = note, in_child
        if threading.current_thread() is not threading.main_thread():
            return  # Python runs handlers on the main thread only: none lands in this one
        ok = False
        try:
            for sig in stop_signals():
                old = signal.getsignal(sig)
                if callable(old):  # SIG_DFL, SIG_IGN: no Python code runs, none can land
                    self.saved[sig] = old
                    signal.signal(sig, self._record)
            ok = True
        finally:
            if not ok:  # another signal's handler raised before it was held
                self.release()

    def _record(self, signum: int, frame) -> None:
        import os

        if self.in_child is not None and os.getpid() != self.pid:
            self.in_child(signum, frame)
            return
        if self.note:
            request()
        if self.came is None:
            self.came = signum

    def act(self) -> None:
        """Handle the signal that came (the command's handler raises KeyboardInterrupt)."""
        came, self.came = self.came, None
        if came is not None:
            self.saved[came](came, None)

    def release(self) -> None:
        """The handlers put back (a signal that came is still acted on by act()); SIGINT
        (Ctrl-C, the likeliest) last: one landing while the others are put back is recorded,
        not raised halfway through."""
        import signal

        for sig, old in reversed(self.saved.items()):
            signal.signal(sig, old)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Stop signals that come inside are acted on at its end, not where they land: for a few
    renames that must all happen or none (results moving into an output folder one by one,
    the old output set aside and the new one put in its place). Interrupted halfway, they
    left half an output, or the old one half deleted, under a message that said nothing
    partial was left. The body's own error stands: a stop during it is recorded."""
    held = Held(note=True)
    failed = False
    try:
        yield
    except BaseException:
        failed = True
        raise
    finally:
        held.release()
        if not failed:
            held.act()


def stop_signals() -> tuple:
    """The signals that stop a command as Ctrl-C does: SIGINT, SIGTERM and, where it exists,
    SIGHUP (the terminal or SSH session closed), unless it is ignored (`nohup objtrack ...`
    asks for the run to outlive the terminal). Without it a hang-up killed the command
    outright, its temporary left behind, and its pool workers ran on as orphans."""
    import signal

    out = [signal.SIGINT, signal.SIGTERM]
    hup = getattr(signal, "SIGHUP", None)
    if hup is not None and signal.getsignal(hup) != signal.SIG_IGN:
        out.append(hup)
    return tuple(out)


def result(future):
    """`future.result()`, but a stop asked for meanwhile ends the wait (KeyboardInterrupt).

    A Ctrl-C that Python swallowed can be one that landed inside importlib's bookkeeping,
    leaving the import lock taken: a thread importing onnxruntime then waits for ever, and so
    would a plain `.result()` on it (seen: an interrupted run alive until killed)."""
    from concurrent.futures import TimeoutError as NotYet

    while True:
        try:
            return future.result(timeout=POLL_S)
        except NotYet:
            check()
