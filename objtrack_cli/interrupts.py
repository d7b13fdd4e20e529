"""Whether the user asked the command to stop (Ctrl-C, SIGTERM).

The handler (cli/app.py) raises KeyboardInterrupt where the signal lands, and also records it
here: a signal that lands in a finalizer (a generator being closed, a __del__) has its
KeyboardInterrupt swallowed by Python ("Exception ignored in ..."), so the frame loops check
the record too, and a command that finishes after one is still an interrupted command.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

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


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Stop signals that come inside are acted on at its end, not where they land: for a few
    renames that must all happen or none (results moving into an output folder one by one,
    the old output set aside and the new one put in its place). Interrupted halfway, they
    left half an output, or the old one half deleted, under a message that said nothing
    partial was left."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield  # handlers run in the main thread only: none lands here
        return
    came: list[int] = []
    saved = {}

    def record(signum: int, _frame) -> None:
        came.append(signum)
        request()  # seen by the command's checks even if its delivery below never comes

    failed = False
    try:
        for sig in stop_signals():
            old = signal.getsignal(sig)
            if callable(old):
                saved[sig] = old
                signal.signal(sig, record)
        yield
    except BaseException:
        failed = True  # the body's own error stands (a stop after it is recorded above)
        raise
    finally:
        # SIGINT (Ctrl-C, the likeliest) put back last: one landing while the others are put
        # back is recorded, not raised halfway through the loop
        for sig, old in reversed(saved.items()):
            signal.signal(sig, old)
        if came and not failed:
            saved[came[0]](came[0], None)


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
