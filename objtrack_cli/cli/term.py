"""Text for the terminal: the one place that makes the user's own text safe to print.

rich reads `[...]` as markup, so a bag at `cam[red]/bag.mcap` would print as `cam/bag.mcap`
and a topic `/a[/]` would end a style; a control character in a topic name (ESC) would reach
the terminal as a command. Everything that came from a bag, a file name or a flag goes
through `esc` before rich sees it, and error lines through `one_line`.
"""

from __future__ import annotations

import re

# C0 controls and DEL, C1 controls, and the bidirectional overrides and isolates (U+202E
# turns the rest of a line around: a class name could make a summary read backwards)
_CONTROL = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u200e\u200f\u202a-\u202e\u2066-\u2069]")


def visible(text: str) -> str:
    """Control characters (ESC, BEL, a right-to-left override, ...) as `\\x1b` or
    `\\u202e`, so that they print instead of acting."""
    return _CONTROL.sub(_shown, text)


def _shown(m: re.Match) -> str:
    c = ord(m.group())
    return f"\\x{c:02x}" if c < 0x100 else f"\\u{c:04x}"


def esc(value) -> str:
    """`value` as rich markup that prints it literally."""
    from rich.markup import escape

    return escape(visible(str(value)))


def esc_name(value) -> str:
    """A name (a path, a topic) as rich markup on one line: `esc`, with line breaks and tabs
    shown as `\\n` and `\\t` too (a bag folder named with a newline split the header)."""
    return esc(str(value).replace("\n", "\\n").replace("\t", "\\t"))


def one_line(text: str, limit: int = 600) -> str:
    """An error message on one line: line breaks (a library's multi-line message, a schema it
    quotes) become ' / ', runs of spaces one, control characters visible; a very long message
    is cut, saying so."""
    parts = [" ".join(part.split()) for part in str(text).splitlines()]
    line = visible(" / ".join(p for p in parts if p))
    if len(line) > limit:
        line = line[: limit - 20].rstrip() + " ... (message cut)"
    return line
