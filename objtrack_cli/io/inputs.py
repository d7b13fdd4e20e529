"""What objtrack agrees to read as an input file, checked before it is opened.

Opening a named pipe blocks until something writes to it, a device never ends, and a bag or a
detections file is read more than once (seeks); a symbolic link loop or an over-long name
makes every later call fail with a different message. So each input is looked at once with
os.stat and refused with one line saying what it is. Pipes stay allowed where a file is read
whole, once (`--config <(...)`, ground truth), as shells hand them over.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from objtrack_cli.errors import ConfigError, ObjtrackError


def path_text(path) -> str:
    """A path as text that UTF-8 outputs can hold: a file name that is not valid UTF-8 (Python
    keeps its bytes as lone surrogates) shows those bytes as `\\xe9`, instead of failing the
    MCAP, CSV or JSON that names it."""
    return str(path).encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def check_input(
    path: str | Path,
    what: str,
    error: type[ObjtrackError] = ConfigError,
    *,
    folders: bool = False,
    pipes: bool = False,
) -> None:
    """Refuse `path` unless it is a regular file (or a folder with `folders`, a pipe with
    `pipes`); a missing path passes (the reader says it is missing, in its own words)."""
    p = Path(path)
    name = f"{what} {p}" if what else str(p)
    try:
        mode = os.stat(p).st_mode
    except FileNotFoundError:
        return
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise error(f"{name}: a symbolic link loop, not a file") from None
        if err.errno == errno.ENAMETOOLONG:
            raise error(f"{name}: file name too long") from None
        return  # permission and the like: the reader reports them
    if stat.S_ISREG(mode) or (folders and stat.S_ISDIR(mode)):
        return
    if pipes and stat.S_ISFIFO(mode):
        return
    if stat.S_ISDIR(mode):
        kind = "a folder"
    elif stat.S_ISFIFO(mode):
        kind = "a named pipe"
    elif stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        kind = "a device"
    elif stat.S_ISSOCK(mode):
        kind = "a socket"
    else:
        kind = "not a regular file"
    need = "a regular file" + (" or a folder" if folders else "")
    raise error(f"{name}: {kind}; objtrack reads {need} here")
