"""Errors that reach the user as one line; anything else is a bug with a traceback."""

from __future__ import annotations


class ObjtrackError(Exception):
    """Base of every error objtrack reports to the user. `exit_code` is documented in the README."""

    exit_code = 1


class ConfigError(ObjtrackError):
    """A flag, preset or config file value is wrong; raised before any work starts."""

    exit_code = 2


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
