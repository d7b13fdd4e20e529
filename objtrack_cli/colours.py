"""One colour per class, the same in objtrack.mcap's 3D panel and in map.png.

The MCAP is written frame by frame, so a class gets its colour when it first appears (the
order is the run's, hence the same for the same input) and map.png is drawn with the colours
the MCAP gave. Without a run behind it (compare, library use) a map assigns its classes in
name order. No matplotlib here: the MCAP writer must not pay for importing it.
"""

from __future__ import annotations

import colorsys
from collections.abc import Iterable

RGB = tuple[float, float, float]


def _palette(n: int = 40) -> list[RGB]:
    """Hues a golden-ratio step apart (any few consecutive colours are far apart on the
    colour wheel), alternating in saturation and brightness so that the second round of hues
    differs from the first: distinct for the handful of classes a map usually holds."""
    out = []
    for i in range(n):
        hue = (0.58 + i * 0.618033988749895) % 1.0
        sat = (0.75, 0.5)[(i // 2) % 2]
        val = (0.92, 0.72)[i % 2]
        out.append(tuple(round(c, 4) for c in colorsys.hsv_to_rgb(hue, sat, val)))
    return out


PALETTE: list[RGB] = _palette()


class Palette:
    """Class name -> colour, assigned in the order the names are first asked for."""

    def __init__(self, given: dict[str, RGB] | None = None) -> None:
        self.assigned: dict[str, RGB] = dict(given or {})

    def colour(self, name: str) -> RGB:
        got = self.assigned.get(name)
        if got is None:
            got = self.assigned[name] = PALETTE[len(self.assigned) % len(PALETTE)]
        return got


def class_colours(names: Iterable[str], given: dict[str, RGB] | None = None) -> dict[str, RGB]:
    """The colours of a map's classes: those `given` (the run's MCAP), the rest in name order."""
    palette = Palette(given)
    return {n: palette.colour(n) for n in sorted(set(names))}
