"""Errors that reach the user as one line; anything else is a bug with a traceback."""

from __future__ import annotations

import re


class ObjtrackError(Exception):
    """Base of every error objtrack reports to the user. `exit_code` is documented in the README."""

    exit_code = 1


class ConfigError(ObjtrackError):
    """A flag, preset or config file value is wrong; raised before any work starts. `key`:
    the map parameter it is about, when one (config.py names the file that gave it)."""

    exit_code = 2

    def __init__(self, message: str, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


class BagError(ObjtrackError):
    """The input cannot be opened or read as a bag."""

    exit_code = 3


class StreamError(ObjtrackError):
    """The bag opens but lacks (or has ambiguous) RGB, depth, camera info or pose streams."""

    exit_code = 4


class DecodeError(ObjtrackError):
    """One message could not be decoded (unknown encoding, corrupt bytes); counted per frame."""

    exit_code = 3


class DetectorError(ObjtrackError):
    """The model or the detections source is unusable."""

    exit_code = 5


class OutputError(ObjtrackError):
    """Results cannot be written where asked."""

    exit_code = 6


def reason(err: BaseException) -> str:
    """A library error in a few words: its text (rosbags wraps its cause in a tuple), else its
    type's name (some carry no text at all)."""
    args = [a for a in err.args if a not in (None, "")]
    while len(args) == 1 and isinstance(args[0], tuple | BaseException):
        inner = args[0]
        args = [a for a in (inner.args if isinstance(inner, BaseException) else inner) if a]
    text = "; ".join(str(a) for a in args) or str(err)
    text = re.sub(
        r"\('([^']*)',\)", r"\1", text
    )  # "damaged: ('Header ...',)" -> "damaged: Header ..."
    return text or type(err).__name__
