"""The `objtrack` command: the CLI, and what a Ctrl-C or SIGTERM means at any moment of it.

This module imports nothing heavy, so that a Ctrl-C while the CLI is still importing is an
interrupt (exit 130), not a traceback. Once a command has handled an interrupt (its partial
output removed, its message printed) the process ends at once (`os._exit`): a normal
interpreter shutdown waits for every non-daemon thread, and a thread that was loading the
detector when the interrupt came may wait for ever on the import lock the interrupt left taken,
or abort in onnxruntime's teardown ("terminate called without an active exception").
A command that finished leaves the same way after what a normal exit does first (`_finish`);
only the interpreter's own teardown is skipped: a file left open and unflushed would lose
what it buffered (objtrack closes every file it writes before its command returns).
"""

from __future__ import annotations

import contextlib
import os
import sys

from objtrack_cli.interrupts import EXIT_INTERRUPTED


def _early_stop(_signum, _frame) -> None:
    """SIGTERM before the CLI installs its handlers (while it imports): a stop like Ctrl-C,
    exit 130 with its line, not the default death by signal (-15) a batch script would see."""
    raise KeyboardInterrupt


def main() -> None:
    import signal

    _stdio_open()
    with contextlib.suppress(ValueError):  # not the main thread (an embedding program)
        if signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
            signal.signal(signal.SIGTERM, _early_stop)
    try:
        from objtrack_cli.cli import main as cli

        cli()
    except SystemExit as done:
        if done.code == EXIT_INTERRUPTED:
            from objtrack_cli import interrupts

            # Typer ends a Ctrl-C during its own parsing with 130 and no word
            _leave(None if interrupts.announced else "objtrack: interrupted")
        # a profiler or tracer writes its results after main returns: let it
        if (
            isinstance(done.code, int | None)
            and sys.getprofile() is None
            and sys.gettrace() is None
        ):
            _finish(done.code or 0)
        raise
    except KeyboardInterrupt:  # outside a command body: while importing or parsing
        _leave("objtrack: interrupted")


def _finish(code: int) -> None:
    """End a command that has finished as a normal exit would, in its order: wait for the
    threads that are not daemons (and the pools' exit hooks: a process pool left open would
    otherwise never stop), run the exit handlers (a local Ray cluster shut down, logs flushed,
    temporary folders removed), flush Python's and the C library's output buffers, then
    leave without the interpreter's own teardown, which after a run (numpy, OpenCV,
    onnxruntime, rosbags' types and the map loaded) took 0.09-0.14 s of a 1.5 s replay."""
    import atexit
    import threading

    if threading.current_thread() is not threading.main_thread():  # embedded: not ours to end
        return
    try:
        getattr(threading, "_shutdown", lambda: None)()  # what Py_FinalizeEx does first
    except KeyboardInterrupt:  # Ctrl-C while a thread is waited for
        _leave("objtrack: interrupted")
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):  # None where the shell closed it (`>&-`)
        with contextlib.suppress(OSError, ValueError, AttributeError):
            stream.flush()
    if os.name == "posix":  # printf'd output of C libraries, which os._exit does not flush
        with contextlib.suppress(ImportError, OSError, AttributeError):
            import ctypes

            ctypes.CDLL(None).fflush(None)
    os._exit(code)


def _stdio_open() -> None:
    """Give a standard stream the shell closed (`2>&-`) /dev/null: else the next file objtrack
    opens gets its number, and what is printed for the terminal lands in it."""
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)


def _leave(message: str | None) -> None:
    if message:
        print(message, file=sys.stderr)
    for stream in (sys.stdout, sys.stderr):  # None where the shell closed it (`>&-`)
        with contextlib.suppress(OSError, ValueError, AttributeError):
            stream.flush()
    os._exit(EXIT_INTERRUPTED)
