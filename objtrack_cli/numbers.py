"""What a number read from a file or a flag may be: the one place that checks it.

Config files (TOML and JSON), flags, detections files (JSON Lines), labels files, ONNX
metadata and ground truth all hand their numbers to `number()` (or `stamp()`), which refuses
what Python's parsers let through and objtrack cannot use: booleans and strings where a
number belongs, NaN and infinities, integers that do not fit int64 (`int(1e19)` parses, then
fails deep inside numpy), and values outside the range the setting allows. It raises
`BadNumber` (a ValueError) saying what and why; each reader turns that into its own error
(a bad setting: exit 2; a broken detections line: counted).
"""

from __future__ import annotations

import math
import numbers as _abc
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1


class BadNumber(ValueError):
    """A number objtrack cannot use; the message names it and says why."""


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def number(
    value,
    what: str,
    *,
    integer: bool = False,
    at_least: float | None = None,
    above: float | None = None,
    at_most: float | None = None,
    below: float | None = None,
    text: bool = False,
) -> float | int:
    """`value` as a finite float (or an int when `integer`), within the bounds given.

    `text`: a string is parsed first (flags such as `--intrinsics 1,2,3,4`); otherwise a
    string is refused, as TOML `alpha = "0.4"` or JSON `"stamp_ns": "12"` should be."""
    bounded = at_least is not None or above is not None or at_most is not None or below is not None
    if not bounded:  # what JSON and TOML give most (a detection's box and score): checked first
        kind = type(value)
        if kind is float and not integer and math.isfinite(value):
            return value
        if kind is int and INT64_MIN <= value <= INT64_MAX:
            return value
    if isinstance(value, bool) or value is None:
        raise BadNumber(f"{what} must be a number, got {_show(value)}")
    if isinstance(value, str):
        if not text:
            raise BadNumber(f"{what} must be a number, got the text {_show(value)}")
        try:
            value = int(value) if integer and value.strip().lstrip("+-").isdigit() else float(value)
        except ValueError:
            raise BadNumber(f"{what} must be a number, got {_show(value)}") from None
    if not isinstance(value, _abc.Real):
        raise BadNumber(f"{what} must be a number, got {type(value).__name__} {_show(value)}")
    if isinstance(value, _abc.Integral):
        value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise BadNumber(f"{what} must be a finite number, got {value}")
    if integer:
        if isinstance(value, float):
            if not value.is_integer():
                raise BadNumber(f"{what} must be a whole number, got {value}")
            if not INT64_MIN <= value <= INT64_MAX:  # before int(): 1e300 is "whole"
                raise BadNumber(f"{what} must fit a 64-bit integer (below 2^63), got {value:g}")
            value = int(value)
        if not INT64_MIN <= value <= INT64_MAX:
            raise BadNumber(f"{what} must fit a 64-bit integer (below 2^63), got {value}")
    if at_least is not None and value < at_least:
        raise BadNumber(f"{what} must be at least {at_least:g}, got {value:g}")
    if above is not None and value <= above:
        raise BadNumber(f"{what} must be above {above:g}, got {value:g}")
    if at_most is not None and value > at_most:
        raise BadNumber(f"{what} must be at most {at_most:g}, got {value:g}")
    if below is not None and value >= below:
        raise BadNumber(f"{what} must be below {below:g}, got {value:g}")
    return value


def stamp(value, what: str = "stamp_ns", text: bool = False) -> int:
    """A time in nanoseconds: a whole number in [0, 2^63), as ROS, MCAP and numpy's int64
    hold it (`text`: also written as a string, as tools do for numbers beyond 2^53)."""
    return int(number(value, what, integer=True, at_least=0, text=text))


def milliseconds(value, what: str, *, positive: bool = True) -> float:
    """A tolerance in milliseconds: finite, positive (or >= 0), and small enough that it
    fits int64 nanoseconds."""
    bound = {"above": 0.0} if positive else {"at_least": 0.0}
    return float(number(value, what, at_most=INT64_MAX / 1e6, **bound))


def finite_array(values, what: str) -> np.ndarray:
    """A list of finite numbers as float64, checked in one numpy pass (80 class
    probabilities a detection); what numpy cannot take as numbers goes through number()
    one by one, which says what is wrong."""
    import numpy as np

    arr = np.asarray(values) if isinstance(values, (list, tuple)) else None
    if arr is None or arr.ndim != 1 or arr.dtype.kind not in "iuf":
        return np.asarray(numbers(values, None, what), dtype=np.float64)
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        raise BadNumber(f"{what} must be finite numbers, got {_show(arr[~np.isfinite(arr)][0])}")
    return arr


def numbers(values, n: int | None, what: str, *, text: bool = False) -> tuple[float, ...]:
    """A fixed-length list of finite numbers (`n` None: any length), e.g. a box or a pose;
    `text`: also 'a,b,c' as a flag spells it."""
    if isinstance(values, str):
        if not text:
            raise BadNumber(f"{what} must be a list of numbers, got the text {_show(values)}")
        values = values.split(",")
    if isinstance(values, (bool, _abc.Number)) or not hasattr(values, "__iter__"):
        raise BadNumber(f"{what} must be a list of numbers, got {_show(values)}")
    values = list(values)
    if n is not None and len(values) != n:
        raise BadNumber(f"{what} must be {n} numbers, got {len(values)}")
    return tuple(float(number(v, what, text=text)) for v in values)
