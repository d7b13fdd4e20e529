"""A batch of bags, as `run` and `detect` drive it: each bag runs whatever happens to the
others, here (with its own progress bar) or on a pool or Ray; one JSON line or message per
bag as it finishes, a tally, and the worst exit code."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path

import typer

from objtrack_cli.cli.app import EXIT_DROPPED, error_message, exit_code_of, format_error, is_bug
from objtrack_cli.cli.progress import BagsBar

Work = list[tuple[str, object]]  # (bag as given, its output)


def run_batch(
    work: Work,
    execute,
    *,
    verb: str,
    here: Callable[[int, str, object], dict],
    remote: Callable[..., dict],
    remote_args: Callable[[str, object, str], tuple],
    line: Callable[[dict, str], str],
    json_out: bool,
    quiet: bool,
    strict: bool = False,
    root: Path | None = None,
) -> None:
    """`here(i, bag, out)` runs bag i in this process; `remote(*remote_args(bag, out, cwd))`
    runs it in a pool process or a Ray task (relative paths from `cwd`, the command's folder).
    `line(result, where)` is a bag's message. Raises typer.Exit with the worst code. `root`:
    the folder the bags' outputs go in; made by this command and left empty (every bag
    failed, or the command was interrupted), it goes."""
    made = root is not None and not root.exists()
    try:
        _run_batch(work, execute, verb, here, remote, remote_args, line, json_out, quiet, strict)
    finally:
        if made:
            with contextlib.suppress(OSError):  # not empty: a bag wrote into it
                root.rmdir()


def _run_batch(work, execute, verb, here, remote, remote_args, line, json_out, quiet, strict):
    from objtrack_cli.executors import SerialExecutor, each, executor_for

    results: list[dict] = []
    n = len(work)

    def report(i: int, result: dict) -> None:
        if strict and result["ok"] and result.get("frames_dropped"):
            result["exit_code"] = EXIT_DROPPED  # done, outputs written, but --strict fails it
        results.append(result)
        if json_out:
            _echo_line(json.dumps(result, sort_keys=True))
        # Errors always reach stderr as their one line; -q silences only the summaries, and
        # --json moves them to stdout, but not a bag's warnings (data lost, a stream assumed):
        # stderr is the log a cluster keeps.
        where = f"bag {i}/{n}: " if n > 1 else ""
        if not result["ok"]:
            err = format_error(result["error"], result.get("internal_error", False), where)
            typer.echo(err, err=True)
        elif not (quiet or json_out):
            typer.echo(line(result, where), err=True)
        elif json_out and not quiet:
            for w in result.get("warnings") or []:
                typer.echo(f"objtrack: {where}warning: {w}", err=True)

    def lost(i: int, err: Exception) -> dict:
        return failed_result(work[i][0], work[i][1], err)

    with executor_for(execute, n, [t for _, t in work]) as ex:
        if isinstance(ex, SerialExecutor):
            items = [(i, given, target) for i, (given, target) in enumerate(work)]
            for i, result in each(ex, here, items):
                report(i + 1, result)
        else:
            cwd = os.getcwd()  # a Ray worker may run in another folder, on another machine
            items = [remote_args(given, target, cwd) for given, target in work]
            with BagsBar(quiet or json_out, f"{verb} on {ex.kind}", n) as bar:
                for i, result in each(
                    ex, remote, items, detector=True, lost=lost, window=ex.window
                ):
                    report(i + 1, result)
                    bar.advance(result["ok"])
    if n > 1 and not quiet:
        typer.echo(tally(results), err=True)
    dropped = [r for r in results if r["ok"] and r["exit_code"] == EXIT_DROPPED]
    if dropped and not any(not r["ok"] for r in results):  # why the command exits 10
        which = "" if n == 1 else f" in {len(dropped)} of {n} bags"
        frames = sum(r["frames_dropped"] for r in dropped)
        typer.echo(
            f"objtrack: --strict: {frames} frames dropped{which} (exit {EXIT_DROPPED}); the "
            "reasons are in each output's run.json",
            err=True,
        )
    code = worst(results, strict)
    if code:
        raise typer.Exit(code)


def _echo_line(text: str) -> None:
    """A JSON line on stdout. A reader that goes away mid-batch (`| head -1`, a consumer that
    died) must not stop the bags still to run: their lines then go nowhere, as when the shell
    closed stdout before the start."""
    try:
        typer.echo(text)
    except BrokenPipeError:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
        os.close(null)


def failed_result(given: str, out, err: BaseException) -> dict:
    """The JSON line of a bag that failed: its exit code and one-line message."""
    return {
        "bag": given,
        "ok": False,
        "exit_code": exit_code_of(err),
        "error": error_message(err),
        "internal_error": is_bug(err),
        "out": str(out),
    }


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
    dropped = [r for r in ok if r["exit_code"] == EXIT_DROPPED]
    if dropped:
        line += f", {len(dropped)} with dropped frames (--strict: exit {EXIT_DROPPED})"
    if failed:
        line += " (" + ", ".join(f"{r['bag']}: exit {r['exit_code']}" for r in failed) + ")"
    return line
