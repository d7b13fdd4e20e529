"""`objtrack run`: the object map of each bag; several bags as a batch that keeps going."""

from __future__ import annotations

import json
import traceback
from pathlib import Path
from typing import Annotated

import typer

from objtrack_cli.cli.app import (
    EXIT_DROPPED,
    command,
    debug_of,
    error_message,
    exit_code_of,
    format_error,
    is_bug,
)
from objtrack_cli.cli.options import (
    Config,
    DetectorFlags,
    Force,
    MapFlags,
    Quiet,
    RecordedFlags,
    StreamFlags,
    jobs_for,
    option,
    settings_from,
)
from objtrack_cli.cli.progress import ProgressBar
from objtrack_cli.errors import ConfigError

EXPORTS = ("benchbot",)


@command()
def run(
    ctx: typer.Context,
    bags: Annotated[
        list[str],
        typer.Argument(
            metavar="BAG...", help="One or more bags (ROS1 .bag, ROS2 folder, .db3, .mcap)."
        ),
    ],
    out: Annotated[
        Path | None,
        option(
            "-o",
            "--out",
            metavar="DIR",
            help="Output folder; several bags: a folder per bag inside it "
            "(default: objtrack-out/<bag>).",
        ),
    ] = None,
    force: Force = False,
    quiet: Quiet = False,
    json_out: Annotated[
        bool,
        option(
            "--json",
            help="Print one JSON line per bag on stdout as each finishes (bag, ok, exit_code, "
            "error and the summary).",
        ),
    ] = False,
    jobs: Annotated[
        int, option("--jobs", "-j", metavar="N", help="Bags processed in parallel processes.")
    ] = 1,
    with_images: Annotated[
        bool, option("--with-images", help="Put the colour images into objtrack.mcap.")
    ] = False,
    no_plot: Annotated[bool, option("--no-plot", help="Skip map.png.")] = False,
    fmt: Annotated[
        list[str] | None,
        option(
            "--format",
            metavar="NAME",
            help="Extra export: benchbot (BenchBot object-map results).",
        ),
    ] = None,
    strict: Annotated[
        bool,
        option(
            "--strict",
            help=f"Exit {EXIT_DROPPED} when frames were dropped, 3 at a damaged MCAP chunk.",
        ),
    ] = False,
    config: Config = None,
    *,
    map_flags: MapFlags,
    detector: DetectorFlags,
    recorded: RecordedFlags,
    streams: StreamFlags,
) -> None:
    """Build the object map of each bag: objects.json, decisions.jsonl, run.json, objtrack.mcap, map.png.

    With no detection source given, a vision_msgs/Detection2DArray topic recorded in the bag is used. Of several bags, a failing one does not stop the others; the exit code is the worst of theirs.
    """
    from objtrack_cli.pipeline import OutputOptions

    fmt = fmt or []
    if set(fmt) - set(EXPORTS):
        unknown = ", ".join(sorted(set(fmt) - set(EXPORTS)))
        raise ConfigError(f"unknown --format {unknown}; available: {', '.join(EXPORTS)}")
    jobs = jobs_for(jobs, len(bags))
    settings = settings_from(config, map_flags.preset, map_flags, detector, recorded, streams)
    outputs = OutputOptions(
        force=force,
        with_images=with_images,
        plot=not no_plot,
        benchbot="benchbot" in fmt,
        strict=strict,
    )
    paths = [Path(b) for b in bags]
    work = list(zip(bags, paths, out_dirs(paths, out), strict=True))
    debug = debug_of(ctx)
    results: list[dict] = []

    def report(i: int, result: dict) -> None:
        results.append(result)
        if json_out:
            typer.echo(json.dumps(result, sort_keys=True))
        # Errors always reach stderr as their one line; -q silences only the summaries.
        if not result["ok"] or not (quiet or json_out):
            typer.echo(result_line(result, i, len(work)), err=True)

    if jobs == 1:
        for i, (given, bag, target) in enumerate(work, 1):
            what = f"run {bag.name}" if len(work) == 1 else f"run bag {i}/{len(work)} {bag.name}"
            with ProgressBar(quiet or json_out, what, "objects") as tick:
                report(i, run_one(given, bag, target, settings, outputs, debug, tick))
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {
                pool.submit(run_one, given, bag, target, settings, outputs, debug): i
                for i, (given, bag, target) in enumerate(work, 1)
            }
            for f in as_completed(futures):
                report(futures[f], f.result())
    if len(work) > 1 and not quiet:
        typer.echo(tally(results), err=True)
    code = worst(results, strict)
    if code:
        raise typer.Exit(code)


def run_one(given: str, bag: Path, out: Path, settings, outputs, debug: bool, tick=None) -> dict:
    """One bag of a batch: its summary, or what went wrong; never raises for one bag's failure
    (KeyboardInterrupt still stops the batch)."""
    from objtrack_cli.pipeline import run_bag

    try:
        summary = run_bag(bag, out, settings, outputs, tick)
    except Exception as err:  # one bag's failure, bug or not, must not stop the others
        if debug:
            traceback.print_exc()
        return {
            "bag": given,
            "ok": False,
            "exit_code": exit_code_of(err),
            "error": error_message(err),
            "internal_error": is_bug(err),
            "out": str(out),
        }
    return {**summary, "bag": given, "ok": True, "exit_code": 0, "error": None}


def result_line(result: dict, i: int, n: int) -> str:
    from objtrack_cli.pipeline import summary_line

    where = f"bag {i}/{n}: " if n > 1 else ""
    if result["ok"]:
        return summary_line(result, prefix=where)
    return format_error(result["error"], result.get("internal_error", False), where)


def worst(results: list[dict], strict: bool) -> int:
    """A failed bag's code (the highest when several failed), else 10 for drops with --strict."""
    failed = [r["exit_code"] for r in results if not r["ok"]]
    if failed:
        return max(failed)
    if strict and any(r.get("frames_dropped") for r in results):
        return EXIT_DROPPED
    return 0


def tally(results: list[dict]) -> str:
    ok = [r for r in results if r["ok"]]
    failed = [r for r in results if not r["ok"]]
    line = f"{len(results)} bags: {len(ok)} done, {len(failed)} failed"
    if failed:
        line += " (" + ", ".join(f"{r['bag']}: exit {r['exit_code']}" for r in failed) + ")"
    return line


def out_dirs(bags: list[Path], out: Path | None) -> list[Path]:
    names = [b.name if b.is_dir() else b.stem for b in bags]
    if len(set(names)) != len(names):
        names = [f"{i:02d}_{n}" for i, n in enumerate(names)]
    if out is None:
        return [Path("objtrack-out") / n for n in names]
    if len(bags) == 1:
        return [out]
    return [out / n for n in names]
