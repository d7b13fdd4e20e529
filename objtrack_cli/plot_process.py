"""map.png drawn in a second process that starts with the run.

Importing matplotlib costs about 0.3 s and drawing the map 0.1 s, most of a short replay's
run time; neither needs the bag. A child process started when the run starts imports
matplotlib on the other core while the bag is read, then waits for the final map and draws
it: only the drawing is left at the end, and it no longer shares the GIL with the frame loop.
What is drawn is plots.py's `save_map_png`, unchanged; if the child cannot be used, the map is
drawn in this process instead, as before.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

# The child imports this installation of objtrack (and matplotlib), not what the current
# folder holds: `python -c` puts that folder first on sys.path as '' (3.10 has no -P; with
# PYTHONSAFEPATH it does not), so it is dropped, and the folder this package lies in is
# searched last.
ROOT = str(Path(__file__).resolve().parents[1])
CHILD = (
    "import sys; sys.path[0:1] = [] if sys.path[:1] == [''] else sys.path[:1]; "
    "sys.path.append(sys.argv[1]); from objtrack_cli.plot_process import serve; serve()"
)


class MapPlotter:
    """Start with `MapPlotter()`; `save(...)` takes save_map_png's arguments; `close()` always."""

    def __init__(self) -> None:
        try:
            self.proc: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-c", CHILD, ROOT],
                stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,  # a failure is redrawn here, where it is reported
            )
        except OSError:
            self.proc = None

    def save(self, path: Path, trajectory, objects, **kw) -> None:
        args = {"path": Path(path), "trajectory": trajectory, "objects": objects, **kw}
        if self.proc is not None:
            proc, self.proc = self.proc, None
            try:
                proc.communicate(pickle.dumps(args), timeout=120)
                if proc.returncode == 0:
                    return
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()
                proc.wait()
        from objtrack_cli.plots import save_map_png

        save_map_png(**args)

    def close(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None


def serve() -> None:
    """The child: import matplotlib now, then draw the map it is sent on stdin, and leave at
    once: the PNG is closed by then, and an interpreter that has imported matplotlib took
    0.13-0.18 s to tear itself down, which the run waited for."""
    from objtrack_cli import plots

    plots._pyplot()
    args = pickle.load(sys.stdin.buffer)
    plots.save_map_png(**args)
    os._exit(0)


__all__ = ["MapPlotter"]
