"""Bags and outputs named by fsspec URLs (s3://, gs://, file://, memory://, ...).

A worker reads and writes local files only, exactly as a run on one machine does: a bag named
by a URL is copied into a local temporary folder first (with its `<bag>.gt.json` sidecar when
there is one) and deleted after; an output named by a URL is written locally through
io/outdir.atomic_output, then uploaded beside its target and moved into place, so that the
target never holds a partial result. Plain paths pass through untouched (a shared file
system is the workers' business). fsspec is optional (`pip install 'objtrack[remote]'`).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import socket
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path, PurePosixPath

from objtrack_cli.errors import BagError, ConfigError, ObjtrackError, OutputError
from objtrack_cli.io.outdir import (
    MARKER,
    check_owned,
    marker_command,
    refuse_foreign,
    refuse_other_command,
    refuse_overlap,
    temp_name,
)

_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")
BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def is_url(text: object) -> bool:
    """A URL objtrack must copy from or upload to (a file:// URL is a local path: see
    `plain`)."""
    return isinstance(text, str) and bool(_URL.match(text)) and not _is_file_url(text)


def _is_file_url(text: str) -> bool:
    return text[:7].lower() == "file://"


def plain(given):
    """A file:// URL as the local path it names (file:///data/bag -> /data/bag), anything else
    as given. A local file named by a URL is the same file as its path: it must meet the same
    checks (an output never replaces an input) and needs no copy."""
    if not (isinstance(given, str) and _is_file_url(given)):
        return given
    from urllib.parse import unquote, urlsplit

    parts = urlsplit(given)
    if parts.netloc.lower() not in ("", "localhost"):
        raise ConfigError(
            f"{given}: a file:// URL of another host ({parts.netloc}); "
            "name the file as this machine sees it"
        )
    if parts.query or parts.fragment or "?" in given or "#" in given:
        # a file path may hold '?' or '#', a URL may not: which was meant cannot be known
        raise ConfigError(f"{given}: a file:// URL with '?' or '#'; give the path itself")
    path = unquote(parts.path)
    if not path or "\0" in path:
        raise ConfigError(f"{given}: a file:// URL without a usable path")
    return path


def url_name(url: str) -> str:
    """The last part of a URL's path ('s3://b/run/room_loop/' -> 'room_loop')."""
    return PurePosixPath(url.split("://", 1)[1].rstrip("/")).name


def join(root: str | Path, name: str) -> str | Path:
    """`root/name` for a folder path or a URL (a URL keeps its '//')."""
    root = plain(root)
    return f"{root.rstrip('/')}/{name}" if is_url(root) else Path(root) / name


def bag_stem(given: str) -> str:
    """The name a bag's outputs take: a folder's name, a file's name without its suffix."""
    given = plain(given)
    if is_url(given):
        name = url_name(given)
        return name.rsplit(".", 1)[0] if name.endswith(BAG_SUFFIXES) else name
    p = Path(given)
    if p.name in ("", ".", ".."):  # `.`, `./`, `..`: the folder they name
        p = p.resolve()
    return p.name if p.is_dir() else p.stem


def names_folder(given) -> bool:
    """Whether an output or input path names a folder: it ends in a slash (a folder to be),
    or is one already (a URL only by its slash)."""
    text = str(given)
    return text.endswith(("/", os.sep)) or (not is_url(text) and Path(text).expanduser().is_dir())


def bag_names(bags: list[str]) -> list[str]:
    """The names a batch's bags take in its outputs (OUT/<name>, DIR/<name>.jsonl), numbered
    when two would be one on a case-insensitive, normalising file system (macOS, Windows)."""
    import unicodedata

    names = [bag_stem(b) for b in bags]
    if len({unicodedata.normalize("NFC", n).casefold() for n in names}) != len(names):
        names = [f"{i:02d}_{n}" for i, n in enumerate(names)]
    return names


def filesystem(url: str):
    """fsspec's file system for `url` and the path inside it; exit 2 when fsspec (or the
    protocol's own package, s3fs for s3://) is not installed."""
    try:
        import fsspec.core
    except ImportError:
        raise ConfigError(
            f"{url} is a URL: reading and writing URLs needs fsspec, "
            "pip install 'objtrack[remote]' (and s3fs or gcsfs for s3:// or gs://)"
        ) from None
    try:
        return fsspec.core.url_to_fs(url)
    except (ImportError, ValueError) as err:  # an unknown protocol, or its package missing
        raise ConfigError(f"{url}: {err}") from None


@contextlib.contextmanager
def renamed(local: Path, shown: str) -> Iterator[None]:
    """An objtrack error raised in the block names `shown` where it said `local` (the URL a
    bag was copied from, the path as the user gave it)."""
    try:
        yield
    except ObjtrackError as err:
        if str(local) != shown:
            err.args = tuple(
                a.replace(str(local), shown) if isinstance(a, str) else a for a in err.args
            )
        raise


def resolved(given: str | Path, cwd: str | None) -> Path:
    """A path as given, or, for a worker elsewhere, joined to the command's folder `cwd`."""
    return Path(cwd, given) if cwd else Path(given)


@contextlib.contextmanager
def local_input(given: str | Path, cwd: str | None = None) -> Iterator[Path]:
    """The bag as a local path: a plain path as is (relative to `cwd` when given), a URL
    copied into a temporary folder (removed when the block ends, whatever happens). Errors
    name the bag as given."""
    given = plain(given)
    if not is_url(given):
        local = resolved(given, cwd)
        with renamed(local, str(Path(given))):
            yield local
        return
    fs, path = filesystem(str(given))
    scratch = _scratch("fetch")
    try:
        local = scratch / url_name(str(given))
        try:
            if fs.isdir(path):
                fs.get(path, str(local), recursive=True)
            elif fs.isfile(path):
                fs.get(path, str(local))
            else:
                raise BagError(f"{given}: no such file or folder")
            sidecar = path.rstrip("/") + ".gt.json"
            if fs.isfile(sidecar):
                fs.get(sidecar, str(local) + ".gt.json")
        except OSError as err:
            raise BagError(f"{given}: cannot copy it here: {err}") from err
        with renamed(local, str(given)):
            yield local
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


@contextlib.contextmanager
def local_output(
    target: str | Path,
    force: bool,
    kind: str = "dir",
    cwd: str | None = None,
    owned=None,
    inputs: tuple = (),
    command: str | None = None,
) -> Iterator[Path]:
    """Where to write the output `target`: a plain path as is (relative to `cwd` when given;
    io/outdir.atomic_output does the rest), a URL as a local path in a temporary folder whose
    result is uploaded when the block succeeds. Refuses an existing URL target without
    `force`, and one that is, holds or lies inside an input URL (`inputs`: the command's
    inputs as given), before any work."""
    target = plain(target)
    if not is_url(target):
        local = resolved(target, cwd)
        with renamed(local, str(Path(target))):
            yield local
        return
    fs, path = filesystem(str(target))
    path = path.rstrip("/")
    if "/" not in path:  # a bucket itself: an output is a folder inside one
        raise OutputError(f"{target}: name a folder inside it for the output (-o {target}/out)")
    _check_remote_inputs(str(target), inputs)
    _check_remote(fs, path, str(target), force, kind, owned, command)
    scratch = _scratch("stage")
    try:
        local = scratch / url_name(str(target))
        yield local
        upload(fs, local, path, str(target), force, kind, owned, command)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _url_key(url: str) -> str:
    """A URL as a place: fsspec's first name for its protocol (gs:// and gcs:// are one file
    system, s3:// and s3a:// another) and its path normalised (no `.`, `//` or trailing /)."""
    import posixpath

    try:
        fs, path = filesystem(url)
        protocol = fs.protocol if isinstance(fs.protocol, str) else fs.protocol[0]
    except ConfigError:  # no fsspec: compared as written
        protocol, path = url.split("://", 1)
    return f"{protocol.lower()}://{posixpath.normpath('/' + path.strip('/'))}"


def _check_remote_inputs(target: str, inputs) -> None:
    """The rule io/outdir.check_target applies to local paths, for an output URL: it never
    replaces an input, a folder holding one, or a place inside an input bag folder."""
    out = _url_key(target)
    for given in inputs:
        if not is_url(given):
            continue
        src = _url_key(str(given))
        refuse_overlap(
            target, given, out == src, src.startswith(out + "/"), out.startswith(src + "/")
        )


def _check_remote(
    fs, path: str, shown: str, force: bool, kind: str, owned=None, command: str | None = None
) -> None:
    try:
        exists = fs.exists(path)
    except OSError as err:
        raise OutputError(f"cannot reach the output {shown}: {err}") from err
    if not exists:
        return
    if not force:
        raise OutputError(f"{shown} exists; pass --force to replace it")
    if kind == "dir" and not fs.isfile(f"{path}/{MARKER}"):
        raise OutputError(
            f"{shown} was not written by objtrack (it has no {MARKER} marker); --force "
            "replaces only objtrack's own output folders: move it away or choose another output"
        )
    if kind == "dir" and command:
        by = _marker_command(fs, f"{path}/{MARKER}")
        refuse_other_command(shown, by, command)
        try:
            names = [str(e).rstrip("/").rsplit("/", 1)[-1] for e in fs.ls(path, detail=False)]
        except OSError as err:
            raise OutputError(f"cannot list {shown} to check what it holds: {err}") from err
        refuse_foreign(shown, names, by, path.rstrip("/").rsplit("/", 1)[-1])
    if kind == "file" and fs.isdir(path):
        raise OutputError(f"{shown} is a folder; give a file name for the output")
    if kind == "file":
        with fs.open(path, "rb") as f:
            check_owned(f, owned, shown)


def _marker_command(fs, path: str) -> str:
    """The command an output folder's marker names (io/outdir.marker_command)."""
    try:
        with fs.open(path, "rb") as f:
            return marker_command(f.read(1 << 16))
    except OSError:
        return ""


# ---------------------------------------------------------------- what killed runs left
# A worker killed mid-task (SIGKILL, out of memory) cannot remove its local copies or its
# half-uploaded output; their names carry host and pid, and the next run on the same host
# removes those whose process is gone (as io/outdir.clean_stale does for local outputs).
_HOST = socket.gethostname().replace(".", "_").replace("-", "_") or "host"


def _scratch(kind: str) -> Path:
    base = Path(tempfile.gettempdir())
    for p in base.glob(f"objtrack-{kind}-{_HOST}.*"):
        if _dead(p.name.split(".")[1]):
            shutil.rmtree(p, ignore_errors=True)
    return Path(tempfile.mkdtemp(prefix=f"objtrack-{kind}-{_HOST}.{os.getpid()}.", dir=base))


def _dead(pid_text: str) -> bool:
    if not pid_text.isdigit():
        return False
    try:
        os.kill(int(pid_text), 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # someone else's live process
        return False
    return False


def _clean_stale_uploads(fs, parent: str, name: str) -> None:
    prefix = f".{temp_name(name)}.partial-{_HOST}."
    with contextlib.suppress(OSError):
        for entry in fs.ls(parent or "/", detail=False):
            base = entry.rstrip("/").rsplit("/", 1)[-1]
            if base.startswith(prefix) and _dead(base[len(prefix) :].split(".")[0]):
                fs.rm(entry, recursive=True)


def upload(
    fs,
    local: Path,
    path: str,
    shown: str,
    force: bool,
    kind: str,
    owned=None,
    command: str | None = None,
) -> None:
    """Put the finished local output at `path`: uploaded beside it under a temporary name,
    then moved into place (the old one, with --force, goes only after); on failure the
    temporary upload is removed and the target is as it was."""
    # again: another run may have written it since
    _check_remote(fs, path, shown, force, kind, owned, command)
    parent, name = path.rsplit("/", 1)
    _clean_stale_uploads(fs, parent, name)
    tag = f"{_HOST}.{os.getpid()}.{uuid.uuid4().hex[:8]}"
    partial = f"{parent}/.{temp_name(name)}.partial-{tag}"
    old = f"{parent}/.{temp_name(name)}.old-{tag}"
    recursive = kind == "dir"
    done = False
    try:
        fs.put(str(local), partial, recursive=recursive)
        had = fs.exists(path)
        if had:
            fs.mv(path, old, recursive=recursive)
        moved = False
        try:
            fs.mv(partial, path, recursive=recursive)
            moved = True
        finally:
            if had and not moved:
                fs.mv(old, path, recursive=recursive)  # put the previous results back
        if had:
            fs.rm(old, recursive=recursive)
        done = True
    except OSError as err:
        raise OutputError(f"cannot write {shown}: {err}; no partial results were left") from err
    finally:
        if not done:
            with contextlib.suppress(OSError):
                if fs.exists(partial):
                    fs.rm(partial, recursive=recursive)
