"""The progress bar of the commands that read frames: on a terminal only."""

from __future__ import annotations

import sys


def _on_terminal() -> bool:
    """Whether stderr is a terminal (it is None when the shell closed it: `2>&-`)."""
    return sys.stderr is not None and sys.stderr.isatty()


class ProgressBar:
    """A rich progress bar on a terminal, nothing otherwise: frames done of the total, frames/s
    since the frames started (opening the bag and pass 1 of the sync come before), and a
    running count named by `unit` (objects, detections)."""

    def __init__(self, quiet: bool, what: str, unit: str | None = None) -> None:
        self.enabled = not quiet and _on_terminal()
        self.what, self.unit = what, unit

    def __enter__(self):
        if not self.enabled:
            return lambda *_: None
        import time

        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]} frames/s"),
            TextColumn("{task.fields[extra]}"),
            TimeRemainingColumn(),
            transient=True,
        )
        self.bar.start()
        from objtrack_cli.cli.term import esc

        # The description is markup: a bag named cam[red].mcap must print as named.
        self.task = self.bar.add_task(esc(self.what), total=None, rate="-", extra="")
        t0 = None

        def tick(done: int, total: int | None, count: int | None = None) -> None:
            nonlocal t0
            now = time.perf_counter()
            if t0 is None or done == 0:
                t0 = now
            rate = f"{done / (now - t0):.1f}" if done and now > t0 else "-"
            extra = f"{count} {self.unit}" if self.unit and count is not None else ""
            self.bar.update(self.task, completed=done, total=total, rate=rate, extra=extra)

        return tick

    def __exit__(self, *exc):
        if self.enabled:
            self.bar.stop()


class BagsBar:
    """A rich progress bar over the pieces of a batch, on a terminal only: pieces finished of
    the total (`unit`: bags of a run, settings of a compare sweep) and how many failed (the
    executor runs them anywhere; this counts what came back)."""

    def __init__(self, quiet: bool, what: str, total: int, unit: str = "bags") -> None:
        self.enabled = not quiet and _on_terminal()
        self.what, self.total, self.unit = what, total, unit
        self.done = self.failed = 0

    def __enter__(self):
        if self.enabled:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn(self.unit + " {task.fields[failed]}"),
                TimeElapsedColumn(),
                console=Console(stderr=True),  # stdout keeps the --json lines
                transient=True,
            )
            self.bar.start()
            self.task = self.bar.add_task(self.what, total=self.total, failed="")
        return self

    def advance(self, ok: bool = True, n: int = 1) -> None:
        self.done += n
        self.failed += 0 if ok else n
        if self.enabled:
            failed = f"({self.failed} failed)" if self.failed else ""
            self.bar.update(self.task, completed=self.done, failed=failed)

    def __exit__(self, *exc):
        if self.enabled:
            self.bar.stop()
