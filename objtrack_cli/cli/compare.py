"""`objtrack compare`: which setting to trust on your data (one pass per bag, then a sweep)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer

from objtrack_cli.cli.app import command, debug_of
from objtrack_cli.cli.options import (
    Config,
    DetectorFlags,
    ExecutorFlags,
    Force,
    RecordedFlags,
    StreamFlags,
    choices,
    jobs_for,
    option,
    path_or_url,
    paths_or_urls,
    settings_from,
)
from objtrack_cli.core.params import ASSOCIATIONS, LABEL_POLICIES, PRESETS

_sweep = "Sweep"


def _swept(flag: str, help: str):
    return option(flag, metavar="VALUES", panel=_sweep, help=help)


@command()
def compare(
    ctx: typer.Context,
    bags: Annotated[
        list[str],
        typer.Argument(
            metavar="BAG...", help="Bags (or URLs) to compare settings on.", callback=paths_or_urls
        ),
    ],
    out: Annotated[
        str,
        option(
            "-o",
            "--out",
            metavar="DIR",
            help="Folder (or URL) for compare.csv, compare.json and compare.png.",
            callback=path_or_url,
        ),
    ] = "objtrack-compare",
    force: Force = False,
    alpha: Annotated[
        str | None, _swept("--alpha", "Sweep: 0:1:0.1 or 0.2,0.4 (default: the preset's).")
    ] = None,
    label_policy: Annotated[
        str | None, _swept("--label-policy", f"Comma list, from: {', '.join(LABEL_POLICIES)}.")
    ] = None,
    association: Annotated[
        str | None, _swept("--association", f"Comma list, from: {', '.join(ASSOCIATIONS)}.")
    ] = None,
    iou: Annotated[str | None, _swept("--iou", "Sweep of the association threshold.")] = None,
    dmin: Annotated[str | None, _swept("--dmin", "Sweep of dmin, metres.")] = None,
    dmax: Annotated[str | None, _swept("--dmax", "Sweep of dmax, metres.")] = None,
    preset: Annotated[
        str | None,
        option(
            "--preset",
            metavar="NAMES",
            panel=_sweep,
            help=f"Starting point(s) of the sweep: {choices(PRESETS, 'robust')}, or "
            "paper,robust for both.",
        ),
    ] = None,
    gt: Annotated[
        Path | None,
        option(
            "--gt",
            metavar="FILE",
            help="Ground truth for all bags (default: <bag>.gt.json beside each bag).",
        ),
    ] = None,
    gate: Annotated[
        float, option("--gate", metavar="M", help="Match and duplicate gate, metres.")
    ] = 0.5,
    jobs: Annotated[
        int | None,
        option(
            "--jobs", "-j", metavar="N", help="Bags and settings evaluated in parallel processes."
        ),
    ] = None,
    json_out: Annotated[bool, option("--json", help="Print the rows as JSON.")] = False,
    config: Config = None,
    *,
    detector: DetectorFlags,
    recorded: RecordedFlags,
    streams: StreamFlags,
    execution: ExecutorFlags,
) -> None:
    """Which setting to trust on your data: sweep alpha, label policies, associations (cross product)."""
    from objtrack_cli import __version__
    from objtrack_cli import compare as cmp
    from objtrack_cli.errors import ConfigError
    from objtrack_cli.io.outdir import atomic_output

    if gate <= 0:
        raise ConfigError("--gate must be positive")
    names = [v.strip() for v in (preset or "").split(",") if v.strip()]
    settings = settings_from(config, names[0] if names else None, detector, recorded, streams)
    grid = {}
    for key, text, cast in (
        ("alpha", alpha, float),
        ("iou", iou, float),
        ("dmin", dmin, float),
        ("dmax", dmax, float),
    ):
        values = cmp.parse_sweep(text, cast)
        if values:
            grid[key] = values
    for key, text in (("label_policy", label_policy), ("association", association)):
        if text:
            grid[key] = [v.strip() for v in text.split(",") if v.strip()]
    # Each preset is a starting point for the grid (several: a sweep over presets).
    bases = {settings.preset: settings.params}
    for name in names[1:]:
        bases.setdefault(name, settings_from(config, name).params)
    settings_count = len(bases) * math.prod(len(v) for v in grid.values())
    jobs = jobs_for(jobs, settings_count)
    d = settings.detection
    from objtrack_cli.executors import executor_for
    from objtrack_cli.remote import is_url, local_output

    pieces = max(settings_count, len(bags))  # a piece per bag, then per chunk of settings
    local = [b for b in bags if not is_url(b)]
    inputs = [*local, gt, config, *(Path(p) for p in (d.model, d.labels, d.detections) if p)]
    marker = {"written_by": "objtrack", "version": __version__, "command": "compare"}
    execute = execution.options(jobs, settings, debug_of(ctx))
    with (
        local_output(out, force) as target,
        atomic_output(target, force, inputs, marker=marker) as tmp,
        executor_for(execute, pieces) as ex,
    ):
        gts = cmp.gt_for(bags, gt)
        rows = cmp.compare(bags, settings, grid, gts, gate, bases=bases, executor=ex)
        best = cmp.mark_best(rows)
        cmp.write_outputs(tmp, rows)
    if json_out:
        typer.echo(json.dumps(rows, indent=1))
        return
    swept = ["bag"] * (len(bags) > 1) + ["preset"] * (len(bases) > 1) + sorted(grid)
    _print_compare(rows, best, cmp.best_metric(rows), out, swept)


# Short headers keep the table inside 80 columns; compare.csv has the full names.
_COMPARE_COLUMNS = {
    "bag": "bag",
    "preset": "preset",
    "alpha": "alpha",
    "label_policy": "label",
    "association": "assoc",
    "iou": "iou",
    "dmin": "dmin",
    "dmax": "dmax",
    "objects": "objs",
    "self_duplicates": "dups",
    "label_flips": "flips",
    "precision": "P",
    "recall": "R",
    "f1": "F1",
    "class_accuracy": "cls acc",
    "class_f1": "cls F1",
    "omq": "OMQ",
}


def _print_compare(rows: list[dict], best: dict, metric: str, out: Path, swept: list[str]) -> None:
    """What was swept, then the main metrics (fits 80 columns); the best row in bold green."""
    from rich.console import Console
    from rich.table import Table

    order = ("bag", "preset", "alpha", "label_policy", "association", "iou", "dmin", "dmax")
    varies = [k for k in order if k in swept]
    cols = [*varies, "objects", "self_duplicates", "label_flips"]
    if metric != "self_duplicates":
        cols = [*varies, "objects", "precision", "recall", "f1", "class_f1", "omq"]
        cols += ["self_duplicates"]
    table = Table(show_edge=False, pad_edge=False, box=None, header_style="bold")
    for c in cols:
        if c in varies:
            head = _COMPARE_COLUMNS[c]
            table.add_column(head, no_wrap=True, overflow="ellipsis", min_width=len(head))
        else:
            table.add_column(_COMPARE_COLUMNS[c], justify="right", no_wrap=True, min_width=4)

    def cell(r: dict, c: str) -> str:
        v = r.get(c, "")
        if c == "bag":
            return Path(str(v)).name
        if isinstance(v, float):
            return f"{v:.2f}" if c not in ("alpha", "iou", "dmin", "dmax") else f"{v:g}"
        return str(v)

    for r in rows:
        table.add_row(*[cell(r, c) for c in cols], style="bold green" if r.get("best") else None)
    con = Console()
    con.print(table)
    setting = ", ".join(f"{_COMPARE_COLUMNS[k]} {cell(best, k)}" for k in varies if k != "bag")
    con.print(
        f"best by {metric}: {setting or 'the only setting'} ({best.get(metric)}); "
        f"all metrics in {out}/compare.csv"
    )
