"""The paper's objectness score, S_obj = alpha * S_poc + (1 - alpha) * S_depth."""

from __future__ import annotations


def depth_score(d: float, dmin: float, dmax: float, shape: str = "clamp") -> float:
    """Normalised distance score in [0, 1].

    `clamp` is the paper's min-max normalisation, (d - dmin) / (dmax - dmin) clamped to
    [0, 1]: farther is never worse. The paper itself says a far object "looks like a
    dot", so `plateau` keeps 1 on [dmin, dmax] and falls linearly to 0 at dmin / 2 below
    and at 2 * dmax above.
    """
    if shape == "clamp":
        return min(max((d - dmin) / (dmax - dmin), 0.0), 1.0)
    if shape == "plateau":
        if d < dmin:
            return min(max((d - dmin / 2) / (dmin / 2), 0.0), 1.0)
        if d > dmax:
            return min(max(1.0 - (d - dmax) / dmax, 0.0), 1.0)
        return 1.0
    raise ValueError(f"unknown depth score {shape!r}")


def objectness(s_poc: float, s_depth: float, alpha: float) -> float:
    return alpha * s_poc + (1.0 - alpha) * s_depth
