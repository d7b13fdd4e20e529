"""Text for the terminal: the one place that makes the user's own text safe to print.

rich reads `[...]` as markup, so a bag at `cam[red]/bag.mcap` would print as `cam/bag.mcap`
and a topic `/a[/]` would end a style; a control character in a topic name (ESC) would reach
the terminal as a command. Everything that came from a bag, a file name or a flag goes
through `esc` before rich sees it, and error lines through `one_line`.
"""

from __future__ import annotations

import re

_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")


def visible(text: str) -> str:
    """Control characters (ESC, BEL, ...) as `\\x1b`, so that they print instead of acting."""
    return _CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", text)


def esc(value) -> str:
    """`value` as rich markup that prints it literally."""
    from rich.markup import escape

    return escape(visible(str(value)))


def one_line(text: str, limit: int = 600) -> str:
    """An error message on one line: line breaks (a library's multi-line message, a schema it
    quotes) become ' / ', runs of spaces one, control characters visible; a very long message
    is cut, saying so."""
    parts = [" ".join(part.split()) for part in str(text).splitlines()]
    line = visible(" / ".join(p for p in parts if p))
    if len(line) > limit:
        line = line[: limit - 20].rstrip() + " ... (message cut)"
    return line
