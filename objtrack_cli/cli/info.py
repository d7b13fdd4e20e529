"""`objtrack info`: what is in a bag, and whether (and how) objtrack can use it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from objtrack_cli.cli.app import command
from objtrack_cli.cli.options import StreamFlags, option, settings_from
from objtrack_cli.errors import ConfigError, ObjtrackError


@command()
def info(
    bag: Annotated[
        str,
        typer.Argument(metavar="BAG", help="ROS1 .bag, ROS2 bag folder, .db3 or .mcap file."),
    ],
    json_out: Annotated[bool, option("--json", help="Print one JSON object for scripts.")] = False,
    *,
    streams: StreamFlags,
) -> None:
    """What is in a bag, which streams objtrack would use and why, and how frames synchronise.

    Exits 0 when objtrack can use the bag as it is, else with the code `run` would give (the report is printed either way).
    """
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.frames import FrameSource
    from objtrack_cli.io.inputs import path_text
    from objtrack_cli.io.recorded import detection_topics
    from objtrack_cli.remote import is_url, plain

    settings = settings_from(None, None, streams)
    code = 0
    if is_url(bag):
        raise ConfigError(f"{bag}: info reads local bags; copy it here first (run reads URLs)")
    bag = Path(plain(bag))
    with Bag(bag) as b:
        dur = (b.end_ns - b.start_ns) / 1e9
        topics = []
        for t, i in sorted(b.topics.items()):
            topics.append(
                {
                    "topic": t,
                    "type": i.msgtype,
                    "count": i.count,
                    "rate_hz": round(i.count / dur, 2) if dur > 0 and i.count > 1 else None,
                    "encoding": i.encoding,
                    "decodable": i.decodable,
                    "note": i.note,
                    **({"types": dict(i.types)} if i.types else {}),
                }
            )
        out = {
            "path": path_text(bag),
            "kind": b.kind,
            "start_ns": b.start_ns,
            "end_ns": b.end_ns,
            "duration_s": round(dur, 3),
            "topics": topics,
            "warnings": b.warnings,
        }
        try:
            src = FrameSource(b, settings.streams)
            out["objtrack"] = src.report()
            out["objtrack"]["image_topics"] = src.kinds
            out["objtrack"]["detection_topics"] = detection_topics(b)
        except ObjtrackError as err:
            out["objtrack"] = {"error": str(err), "exit_code": err.exit_code}
            code = err.exit_code
        out["warnings"] = b.warnings
    if json_out:
        typer.echo(json.dumps(out, indent=2, default=str))
    else:
        _print_info(out)
    if code:
        raise typer.Exit(code)


def _print_info(out: dict) -> None:
    """The report for a terminal. Everything the bag, a file name or a flag spelled goes
    through esc() (cli/term.py): `[red]` in a path or a topic prints as written."""
    from rich.console import Console

    from objtrack_cli.cli.term import esc, esc_name

    con = Console()
    con.print(f"[bold]{esc_name(out['path'])}[/] ({esc(out['kind'])}), {out['duration_s']} s")
    if len(out["topics"]) > PLAIN_ABOVE:
        _print_plain_topics(out["topics"])
    else:
        _print_topic_table(con, out["topics"])
    _print_usability(con, out)


PLAIN_ABOVE = 300  # topics; rich lays a table out in ~1 ms a row: 10 000 topics took 8 s


def _print_plain_topics(topics: list[dict]) -> None:
    """One tab-separated line per topic (topic, type, count, Hz, note), for bags with more
    topics than a table is worth reading (and laying out)."""
    from objtrack_cli.cli.term import visible

    lines = ["topic\ttype\tcount\tHz\tnote"]
    for t in topics:
        cells = (t["topic"], ", ".join(_types(t)), t["count"], t["rate_hz"] or "", _note(t))
        lines.append(
            "\t".join(visible(str(c)).replace("\t", "\\t").replace("\n", "\\n") for c in cells)
        )
    typer.echo("\n".join(lines))


def _note(topic: dict) -> str:
    return topic["note"] or ("" if topic["decodable"] else "not decoded")


def _types(topic: dict) -> list[str]:
    """A topic's message type, or its types when it was recorded with several."""
    return list(topic.get("types") or [topic["type"]])


def _print_topic_table(con, topics: list[dict]) -> None:
    from rich.table import Table

    from objtrack_cli.cli.term import esc, esc_name

    # Topic names are what the flags take: they keep their width, the other columns give way.
    table = Table(show_edge=False)
    longest = max((len(t["topic"]) for t in topics), default=5)
    table.add_column("topic", no_wrap=True, min_width=min(longest, max(con.width - 30, 20)))
    table.add_column("type", overflow="fold")
    table.add_column("count", justify="right")
    table.add_column("Hz", justify="right")
    notes = [_note(t) for t in topics]
    # A note shared by several topics ("protobuf encoding is not decoded ...") is printed once
    # under the table, and its topics point to it, instead of one run-on cell per topic.
    shared = [n for n in dict.fromkeys(notes) if n and notes.count(n) > 1]
    marks = {n: f"({i})" for i, n in enumerate(shared, 1)}
    notes = [marks.get(n, n) for n in notes]
    if any(notes):
        table.add_column("note", overflow="fold")
    for t, note in zip(topics, notes, strict=True):
        kind = ", ".join(k.replace("/msg/", "/", 1) for k in _types(t))  # as ROS tools print
        row = [esc_name(t["topic"]), esc(kind), str(t["count"]), str(t["rate_hz"] or "")]
        table.add_row(*row, *([esc(note)] if any(notes) else []))
    con.print(table)
    for note, mark in marks.items():
        con.print(f"  [dim]{mark} {esc(note)}[/]")


def _print_usability(con, out: dict) -> None:
    from objtrack_cli.cli.term import esc

    ot = out["objtrack"]
    if "error" in ot:
        con.print(f"[yellow]objtrack cannot use this bag as is:[/] {esc(ot['error'])}")
    else:
        s = ot["streams"]
        con.print("[bold]Streams objtrack would use[/]")
        for key in ("rgb", "depth", "camera_info", "pose"):
            why = esc(s["why"].get(key, ""))
            con.print(f"  {key:12s} {esc(s[key])}  [dim]({why})[/]")
        con.print(f"  world frame  {esc(s['world_frame'])}, camera frame {esc(s['camera_frame'])}")
        for note in s["notes"]:
            if note.startswith("warning: "):
                con.print(f"  [yellow]warning:[/] {esc(note.removeprefix('warning: '))}")
            else:
                con.print(f"  [dim]note: {esc(note)}[/]")
        unsupported = {t: k for t, k in ot["image_topics"].items() if k.startswith("unsupported")}
        for t, k in unsupported.items():
            con.print(
                f"  [yellow]warning:[/] {esc(t)}: unsupported encoding {esc(repr(k.split(':', 1)[1]))}"
            )
        con.print(
            f"[bold]Synchronisation[/] {ot['messages']['rgb']} colour, "
            f"{ot['messages']['depth']} depth -> {ot['frames']} frames"
        )
        gap = ot.get("depth_gap_ms") or {}
        if gap:
            applied = gap.get("paired_with_offset")
            con.print(
                f"  depth minus colour stamp: median {gap['median']:+.1f} ms "
                f"(from {gap['min']:+.1f} to {gap['max']:+.1f})"
                + (f", paired with --depth-offset-ms {applied:g}" if applied else "")
            )
        for why, n in ot["dropped"].items():
            con.print(f"  dropped {n}: {esc(why)}")
        con.print(f"  detections recorded: {esc(', '.join(ot['detection_topics']) or 'none')}")
    for w in out["warnings"]:
        con.print(f"[yellow]warning:[/] {esc(w)}")
