"""Where results go, and the one rule for what `--force` may replace.

Every command that writes (run, detect, compare, simulate) goes through `atomic_output`:
- results are written into a temporary sibling and renamed into place only when the command
  succeeded, so a failed or interrupted run leaves the previous results or nothing;
- an existing output is replaced only with `--force`, and then only when the same command
  of objtrack wrote it (a folder holding the `.objtrack` marker of that command, or the
  `run.json` of an older objtrack's run; a file whose content the writing command recognises
  as its own: a detections JSONL, a simulated bag, a ground-truth sidecar), and a folder only
  when it holds nothing but what that command writes there (`OWN_ENTRIES`: a model or notes
  the user put in it are not deleted with it). An empty folder holds nothing to lose and is
  taken as it is;
- the check is made again just before the results move in: whatever appeared at the output
  while the command ran that the command may not replace (anything without `--force`; with
  it, anything but the same command's output) is kept, and the results are left beside it
  under a name the error gives;
- never, with or without `--force`, an input of the command, a folder that holds an input,
  a folder inside an input bag, the current folder or one above it, the home folder or `/`;
- temporaries left by a killed run (SIGKILL, power loss) of the same output are removed by
  the next run, once the process that made them is gone; only names objtrack makes
  (`.OUT.partial-HOST.PID.TOKEN`) are, never a user's `.OUT.old-backup`.
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import glob
import hashlib
import json
import os
import shutil
import socket
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

from objtrack_cli import interrupts
from objtrack_cli.errors import OutputError

MARKER = ".objtrack"  # in every output folder objtrack writes; --force replaces only those
_HOST = socket.gethostname().replace(".", "_").replace("-", "_") or "host"


def _resolved(p: Path) -> Path:
    """The absolute path with symbolic links resolved. Raises OSError for what cannot be
    resolved (a symbolic link loop, a name too long): Python 3.11 raises RuntimeError for a
    loop, made an OSError here so that callers handle one kind."""
    try:
        # absolute() then resolve(), not os.path.abspath: abspath folds `link/..` as text,
        # where the system follows the link first (a different folder, the one to protect)
        return Path(p).expanduser().absolute().resolve()
    except RuntimeError as err:  # "Symlink loop from ..."
        raise OSError(errno.ELOOP, "a symbolic link loop", str(p)) from err


def _unusable(out: Path, err: OSError) -> OutputError:
    return OutputError(f"{out}: cannot be used as the output: {err.strerror or err}")


def _inside(child: Path, parent: Path) -> bool:
    return child == parent or parent in child.parents


def check_target(out: Path, inputs: Iterable[Path] = ()) -> Path:
    """Refuse outputs that would overwrite or delete what the user must keep; the resolved path."""
    try:
        target = _resolved(out)
    except OSError as err:
        raise _unusable(out, err) from err
    protected = {Path("/"): "the root folder", _resolved(Path.home()): "your home folder"}
    cwd = _resolved(Path.cwd())
    if _inside(cwd, target):
        what = "the current folder" if target == cwd else "a folder above the current one"
        raise OutputError(
            f"{out}: is {what}; objtrack writes its results into a folder of their own"
        )
    for place, what in protected.items():
        if target == place or _inside(place, target):
            raise OutputError(f"{out}: is {what} (or above it); choose a folder of its own with -o")
    for given in inputs:
        if given is None:
            continue
        try:
            src = _resolved(Path(given))
        except OSError:  # a loop or a bad name is no file to protect; its reader says why
            continue
        refuse_overlap(
            out, given, src == target, _inside(src, target), src.is_dir() and _inside(target, src)
        )
    return target


def refuse_overlap(out, given, same: bool, holds: bool, inside: bool) -> None:
    """The rule between an output and one input, for paths (check_target) and URLs (remote):
    the output never is the input (`same`), never holds it (`holds`), never lies inside an
    input bag folder (`inside`)."""
    if same or holds:
        raise OutputError(
            f"{out}: {'is' if same else 'holds'} the input {given}; objtrack never writes over "
            "its inputs, choose another output with -o"
        )
    if inside:
        raise OutputError(
            f"{out}: lies inside the input {given}; choose an output outside the bag folder"
        )


def written_by(folder: Path) -> str | None:
    """Which command of objtrack made a folder ("run", "compare", "simulate"; "" for a marker
    that does not say), or None when objtrack did not make it. A folder of a version before
    the marker is a run's when its run.json says objtrack wrote it."""
    marker = folder / MARKER
    if marker.is_file():
        try:
            text = marker.read_bytes() if marker.stat().st_size < 1 << 16 else b""
        except OSError:
            text = b""
        return marker_command(text)
    run = folder / "run.json"
    if not run.is_file() or run.stat().st_size > 1 << 24:
        return None
    try:
        data = json.loads(run.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):  # ValueError: JSON too
        return None
    ok = isinstance(data, dict) and "objtrack" in (data.get("versions") or {})
    return "run" if ok else None


def marker_command(text: bytes) -> str:
    """The command a marker's content names ("" when it names none or cannot be read)."""
    try:
        data = json.loads(text)
    except (UnicodeDecodeError, ValueError, RecursionError):  # ValueError: JSON, 5000 digits
        return ""
    command = data.get("command") if isinstance(data, dict) else None
    return command if isinstance(command, str) else ""


# What each command writes in its output folder (fnmatch patterns, beside the marker): a
# folder holding anything else (a model, notes copied in) is not replaced whole by --force.
# What file browsers leave in any folder they show counts as the folder's own.
SYSTEM_ENTRIES = (".DS_Store", "._*", "Thumbs.db", "desktop.ini")
OWN_ENTRIES = {
    "run": (
        "run.json",
        "objects.json",
        "decisions.jsonl",
        "objtrack.mcap",
        "map.png",
        "benchbot.json",
    ),
    "compare": ("compare.csv", "compare.json", "compare.png"),
    # a ROS 2 bag folder OUT holds OUT.mcap or OUT.db3: only the bag named after its folder
    # is simulate's, a recording copied in beside it is the user's
    "simulate": ("metadata.yaml", "{folder}.mcap", "{folder}.db3"),
}


def foreign_entries(names, by: str, folder: str = "") -> list[str]:
    """Of the entries (`names`) of an objtrack output folder named `folder`, those its
    command `by` does not write (none for a command this version does not know), sorted."""
    own = OWN_ENTRIES.get(by)
    if own is None:
        return []
    named = [p.replace("{folder}", glob.escape(folder)) for p in own]
    own = (MARKER, *named, *SYSTEM_ENTRIES)
    return sorted(n for n in names if not any(fnmatch.fnmatchcase(n, p) for p in own))


def refuse_foreign(shown, names, by: str, folder: str = "") -> None:
    """--force replaces a folder only when it holds nothing but what command `by` writes."""
    foreign = foreign_entries(names, by, folder)
    if foreign:
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        raise OutputError(
            f"{shown} also holds what objtrack did not write there ({', '.join(foreign[:3])}"
            f"{more}); --force replaces only objtrack's own output: move those away or choose "
            "another output"
        )


def refuse_other_command(out, by: str, command: str | None) -> None:
    """--force replaces a folder only when the same command wrote it (`by`, from its marker;
    "" for a marker that does not say)."""
    if command and by and by != command:
        what = "a simulated bag" if by == "simulate" else f"the output of objtrack {by}"
        raise OutputError(
            f"{out} holds {what}; --force replaces only what objtrack {command} wrote: "
            "move it away or choose another output"
        )


def _empty_folder(p: Path) -> bool:
    try:
        return p.is_dir() and not p.is_symlink() and next(os.scandir(p), None) is None
    except OSError:
        return False


def _temp_prefix(name: str, kind: str) -> str:
    return f".{temp_name(name)}.{kind}-{_HOST}.{os.getpid()}."


def temp_name(name: str) -> str:
    """The output's name as its temporaries carry it: cut, with a hash of the whole, where
    theirs (`.NAME.partial-HOST.PID.TOKEN`, 30 bytes and the host name more) would pass the
    file system's 255 bytes, which a legal output name of 200 did."""
    raw = name.encode("utf-8", "surrogateescape")
    if len(raw) + len(_HOST.encode()) + 40 <= 255:
        return name
    digest = hashlib.sha1(raw).hexdigest()[:12]
    return raw[:100].decode("utf-8", "ignore") + "~" + digest


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def _is_pid(text: str) -> bool:
    """A process id as objtrack writes it: ASCII digits, at most 10 (not `²`, not 10^20)."""
    return text.isascii() and text.isdigit() and len(text) <= 10


def clean_stale(parent: Path, name: str) -> list[Path]:
    """Remove the temporaries of `name` that a killed objtrack on this host left in `parent`."""
    removed = []
    for kind in ("partial", "old"):
        # the name escaped: an output named `*` must not match someone's `.thesis.old-draft`
        short = temp_name(name)
        for p in parent.glob(f".{glob.escape(short)}.{kind}-*"):
            rest = p.name[len(f".{short}.{kind}-") :]
            host, _, tail = rest.partition(".")
            pid_text, _, token = tail.partition(".")
            # Only names objtrack makes (host.pid.token) of a dead process on this host: a
            # user's `.maps.old-backup` or `.maps.partial-2024` beside the output is theirs.
            mine = host == _HOST and _is_pid(pid_text) and bool(token)
            if not mine or _alive(int(pid_text)):
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    p.unlink()
            removed.append(p)
    return removed


Owned = Callable[[BinaryIO], bool]  # does this existing file's content say objtrack wrote it?


def check_owned(read: BinaryIO, owned: Owned | None, shown: str) -> None:
    """Refuse to replace a file whose content does not say objtrack wrote it (`owned`)."""
    try:
        ok = owned is not None and owned(read)
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):
        ok = False
    if not ok:
        raise OutputError(
            f"{shown} was not written by objtrack; --force replaces only objtrack's own "
            "output files: move it away or choose another output"
        )


def check_replace(
    out: Path, force: bool, kind: str, owned: Owned | None = None, command: str | None = None
) -> None:
    """Refuse to replace `out` unless `force`, objtrack's `command` wrote it and (a folder) it
    holds nothing else (see the module's docstring); an absent output or an empty folder
    passes."""
    try:
        there = out.exists() or out.is_symlink()
    except OSError as err:  # a name too long, a loop: no output can go there
        raise _unusable(out, err) from err
    if not there or (kind == "dir" and _empty_folder(out)):
        return
    if out.is_symlink():  # said first: --force would not help
        raise OutputError(
            f"{out} is a symbolic link; objtrack will not replace it, remove it first"
        )
    if not force:
        raise OutputError(f"{out} exists; pass --force to replace it")
    if kind == "dir":
        if not out.is_dir():
            raise OutputError(f"{out} exists and is not a folder; choose another output")
        by = written_by(out)
        if by is None:
            raise OutputError(
                f"{out} was not written by objtrack (it has no {MARKER} marker); --force replaces "
                "only objtrack's own output folders: move it away or choose another output"
            )
        refuse_other_command(out, by, command)
        try:
            names = os.listdir(out)
        except OSError as err:
            raise OutputError(f"cannot list {out} to check what it holds: {err.strerror}") from err
        refuse_foreign(out, names, by, out.name)
    elif out.is_dir():
        raise OutputError(f"{out} is a folder; give a file name for the output")
    else:
        try:
            with out.open("rb") as f:
                check_owned(f, owned, str(out))
        except PermissionError as err:
            raise OutputError(f"cannot read {out} to check who wrote it: {err.strerror}") from err


@contextlib.contextmanager
def atomic_output(
    out: Path,
    force: bool,
    inputs: Iterable[Path] = (),
    kind: str = "dir",
    marker: dict | None = None,
    owned: Owned | None = None,
    together: Callable[[], None] | None = None,
) -> Iterator[Path]:
    """Yield a temporary path beside `out` (a folder for kind "dir", a file path for "file");
    on success it replaces `out`, on any failure it is removed and `out` is untouched.
    `--force` replaces a folder holding objtrack's marker, or a file `owned` recognises.
    `together`: the check of an output that belongs with this one (a bag's ground truth),
    made again with this one's, so that neither moves in when the other may not."""
    out = Path(out).expanduser()  # as check_target sees it: `--output=~/x` (no shell expansion)
    target = check_target(out, inputs)
    command = (marker or {}).get("command")
    check_replace(out, force, kind, owned, command)
    parent, name = target.parent, target.name
    try:
        parent.mkdir(parents=True, exist_ok=True)
        clean_stale(parent, name)
        tmp = Path(tempfile.mkdtemp(prefix=_temp_prefix(name, "partial"), dir=parent))
    except OSError as err:
        blocker = next((p for p in (parent, *parent.parents) if p.is_file()), None)
        if blocker is not None:  # `-o notes.txt/x`: mkdir says only "File exists"
            raise OutputError(
                f"cannot create the output {out}: {blocker} is a file, not a folder"
            ) from err
        raise OutputError(f"cannot create the output beside {out}: {err.strerror}") from err
    work = tmp if kind == "dir" else tmp / name
    try:
        yield work
        if kind == "dir":
            (tmp / MARKER).write_text(json.dumps(marker or {"written_by": "objtrack"}) + "\n")
            tmp.chmod(0o755)  # mkdtemp makes it private; results are ordinary files
        try:  # again: something may have appeared there while the command ran
            check_replace(out, force, kind, owned, command)
            if together is not None:
                together()
            moving = work
            if kind == "dir" and _empty_folder(target) and _other_file_system(work, target):
                # an empty mount point: copied in first, beside the results to be (a stop or
                # a full disk during the copy leaves the folder as it was), then renamed
                moving = _copied_into(work, target, name)
            try:
                with interrupts.deferred():  # all the renames, or none: a stop acts after
                    _replace(moving, target, parent, name)
            except BaseException:
                if moving is not work:
                    shutil.rmtree(moving, ignore_errors=True)
                raise
            if moving is not work:
                shutil.rmtree(work, ignore_errors=True)
        except (OutputError, OSError) as err:
            raise _kept_aside(work, out, parent, name, err) from err
    except BaseException as err:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(err, OSError) and _while_writing(err, tmp, target):
            raise OutputError(
                f"cannot write {out}: {err.strerror or err}; no partial results were left"
            ) from err
        raise
    finally:
        if kind == "file":
            shutil.rmtree(tmp, ignore_errors=True)


def _kept_aside(work: Path, out: Path, parent: Path, name: str, err: Exception) -> OutputError:
    """The finished results could not move in (what is at `out` now may not be replaced):
    keep them beside it under a new name rather than lose the run."""
    for i in range(1, 1000):
        kept = parent / f"{name}.kept-{i}"
        if kept.exists() or kept.is_symlink():
            continue
        try:
            os.rename(work, kept)
        except OSError:
            break
        if isinstance(err, OutputError):
            return OutputError(
                f"{out} appeared while objtrack was writing and was left as it is; the "
                f"results are in {kept} ({err})"
            )
        return OutputError(
            f"cannot move the results into {out} ({err.strerror or err}); they are in {kept}"
        )
    return err if isinstance(err, OutputError) else _unusable(out, err)


# Errors only writing can give: a full disk or quota, a file too large, a read-only file system.
_WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS}


def _while_writing(err: OSError, tmp: Path, target: Path) -> bool:
    """Whether an OSError inside the command came from writing its output (exit 6), not from
    reading its inputs (their readers say so themselves)."""
    if err.errno in _WRITE_ERRNOS:
        return True
    where = Path(os.path.abspath(err.filename)) if isinstance(err.filename, str) else None
    return where is not None and (_inside(where, tmp) or _inside(where, target))


def _other_file_system(a: Path, b: Path) -> bool:
    try:
        return os.stat(a).st_dev != os.stat(b).st_dev
    except OSError:
        return False


def _copied_into(work: Path, target: Path, name: str) -> Path:
    """A copy of the results in a temporary inside `target` (its own file system), removed
    again if the copy fails or is stopped."""
    staged = Path(tempfile.mkdtemp(prefix=_temp_prefix(name, "partial"), dir=target))
    try:
        for entry in work.iterdir():
            if entry.is_dir() and not entry.is_symlink():
                shutil.copytree(entry, staged / entry.name, symlinks=True)
            else:
                shutil.copy2(entry, staged / entry.name, follow_symlinks=False)
    except BaseException:
        shutil.rmtree(staged, ignore_errors=True)
        raise
    return staged


def _replace(work: Path, target: Path, parent: Path, name: str) -> None:
    """Put `work` where `target` is; the old target goes only after the new one is in place.
    An empty folder at `target` (one the user made for the results, maybe a mount point) is
    kept, with its owner and mode, and the results move into it, the marker last."""
    if work.is_dir() and (_empty_folder(target) or work.parent == target):
        entries = sorted(work.iterdir(), key=lambda e: e.name == MARKER)
        for entry in entries:
            try:
                os.rename(entry, target / entry.name)
            except OSError as err:
                if err.errno != errno.EXDEV:
                    raise
                # the empty folder is a mount point (another file system): copied in
                shutil.move(entry, target / entry.name)
        work.rmdir()
        return
    old = None
    if target.exists():
        old = Path(tempfile.mkdtemp(prefix=_temp_prefix(name, "old"), dir=parent)) / name
        os.rename(target, old)
    try:
        os.rename(work, target)
    except OSError:
        if old is not None:
            os.rename(old, target)  # put the previous results back
        raise
    if old is not None:
        shutil.rmtree(old.parent, ignore_errors=True)
