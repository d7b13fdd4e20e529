"""`objtrack compare`: which setting to trust on your data (one pass per bag, then a sweep)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer

from objtrack_cli.cli.app import command, debug_of, error_message, exit_code_of, format_error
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
from objtrack_cli.cli.progress import BagsBar
from objtrack_cli.core.params import ASSOCIATIONS, LABEL_POLICIES, PRESETS

_sweep = "Sweep"
MAX_SETTINGS = 1000  # a 0:1:0.1 alpha sweep x 5 label policies x 4 associations x 2 presets is 440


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
    quiet: Annotated[
        bool, option("--quiet", "-q", help="Print nothing; the exit code says how it went.")
    ] = False,
    max_settings: Annotated[
        int,
        option(
            "--max-settings",
            metavar="N",
            help=f"Refuse a sweep of more settings than this (default: {MAX_SETTINGS}), saying "
            "how long one takes.",
        ),
    ] = MAX_SETTINGS,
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
    from objtrack_cli.numbers import BadNumber, number

    try:
        number(gate, "--gate", above=0.0)
        number(max_settings, "--max-settings", integer=True, at_least=1)
    except BadNumber as err:
        raise ConfigError(str(err)) from None
    names = _names("--preset", preset)
    settings = settings_from(config, names[0] if names else None, detector, recorded, streams)
    grid = {}
    numeric = {"alpha": alpha, "iou": iou, "dmin": dmin, "dmax": dmax}
    for key, text in (("label_policy", label_policy), ("association", association)):
        if text is not None:
            grid[key] = _names(f"--{key.replace('_', '-')}", text)
    # Each preset is a starting point for the grid (several: a sweep over presets).
    bases = {settings.preset: settings.params}
    for name in names[1:]:
        bases.setdefault(name, settings_from(config, name).params)
    # Counted before any sweep is made: 0:1:1e-6 is a million settings (hours of work).
    counts = [cmp.sweep_count(t) for t in numeric.values() if t is not None]
    settings_count = len(bases) * math.prod(counts) * math.prod(len(v) for v in grid.values())
    if settings_count > max_settings:
        _refuse_grid(settings_count, max_settings, bags, settings, bases, numeric, grid, gt, gate)
    for key, text in numeric.items():
        values = cmp.parse_sweep(text, float)
        if values:
            grid[key] = values
    jobs = jobs_for(jobs, settings_count)
    d = settings.detection
    from objtrack_cli.cli.run import detections_per_bag
    from objtrack_cli.executors import executor_for
    from objtrack_cli.remote import is_url, local_output, plain

    pieces = max(settings_count, len(bags))  # a piece per bag, then per chunk of settings
    local = [Path(plain(b)) for b in bags if not is_url(b)]
    inputs = [*local, gt, config, *(Path(p) for p in (d.model, d.labels, d.detections) if p)]
    marker = {"written_by": "objtrack", "version": __version__, "command": "compare"}
    execute = execution.options(jobs, settings, debug_of(ctx))
    with (
        local_output(out, force, inputs=(*bags, gt, config), command="compare") as target,
        atomic_output(target, force, inputs, marker=marker) as tmp,
        executor_for(execute, pieces) as ex,
    ):
        gts = cmp.gt_for(bags, gt)
        per_bag = detections_per_bag(settings, bags)  # --detections DIR: each bag its own
        total = settings_count * len(bags)
        failures: dict = {}  # a bag that cannot be read: said, the others swept
        with BagsBar(quiet or json_out, f"compare on {ex.kind}", total, "settings") as bar:
            rows = cmp.compare(
                bags,
                per_bag,
                grid,
                gts,
                gate,
                bases=bases,
                executor=ex,
                progress=lambda n: bar.advance(n=n),
                failures=failures if len(bags) > 1 else None,
            )
        best = cmp.mark_best(rows)
        cmp.write_outputs(tmp, rows)
    if not quiet:  # a bag cut short is scored on what could be read: said, not folded in
        from objtrack_cli.cli.term import visible

        said = {r["bag"]: r["warnings"] for r in rows if r.get("warnings")}
        for bag, text in said.items():
            typer.echo(f"objtrack: warning: {visible(bag)}: {visible(text)}", err=True)
        unscored = [bags[b] for b, g in enumerate(gts) if g is None and b not in failures]
        if unscored and len(unscored) < len(bags) - len(failures):
            names = ", ".join(visible(_shown_name(b)) for b in unscored[:3])
            typer.echo(
                f"objtrack: note: {len(unscored)} of {len(bags) - len(failures)} bags have no "
                f"ground truth ({names}{' ...' if len(unscored) > 3 else ''}): the (all) rows' "
                "scores are the other bags'",
                err=True,
            )
    for b, err in sorted(failures.items()):  # errors always reach stderr, -q or not
        typer.echo(format_error(error_message(err), False, f"bag {b + 1}/{len(bags)}: "), err=True)
    if json_out:
        typer.echo(json.dumps(rows, indent=1))
    elif not quiet:
        swept = ["bag"] * (len(bags) > 1) + ["preset"] * (len(bases) > 1) + sorted(grid)
        _print_compare(rows, best, cmp.best_metric(rows), out, swept)
    if failures:  # the rows of the other bags are written; the exit says one failed
        raise typer.Exit(max(exit_code_of(err) for err in failures.values()))


def _duration(seconds: float) -> str:
    for unit, size in (("days", 86400), ("h", 3600), ("min", 60)):
        if seconds >= size:
            return f"{seconds / size:.1f} {unit}"
    return f"{seconds:.1f} s"


def _names(flag: str, text: str | None) -> list[str]:
    """A comma list of names; given but naming none (`''`, `,,`) is a mistake, not a default."""
    if text is None:
        return []
    from objtrack_cli.errors import ConfigError

    names = list(dict.fromkeys(v.strip() for v in text.split(",") if v.strip()))
    if not names:
        raise ConfigError(f"{flag} {text!r} names nothing; give a comma list of names")
    return names  # a name given twice is one setting, not two identical rows


def _shown_name(bag) -> str:
    from objtrack_cli.remote import is_url, url_name

    return url_name(bag) if is_url(bag) else Path(bag).name


def _refuse_grid(n, limit, bags, settings, bases, numeric, grid, gt, gate) -> None:
    """Refuse a sweep over the limit, saying how long one setting takes: the first bag is
    read and lifted once (as compare would) and the grid's first setting timed on it."""
    import time

    from objtrack_cli import compare as cmp
    from objtrack_cli.errors import ConfigError

    # The grid's first setting (the sweeps were checked by sweep_count).
    first = {
        k: float(t.split(":")[0]) if ":" in t else cmp.parse_sweep(t)[0]
        for k, t in numeric.items()
        if t is not None
    }
    first.update({k: v[0] for k, v in grid.items()})
    params = next(iter(bases.values())).with_(**first)
    # collect_task, as compare's own pieces: a URL bag is fetched first.
    frames, (names, info, truth) = cmp.collect_task(bags[0], settings, [params], gt)
    t0 = time.perf_counter()
    cmp.run_setting(frames, params, names, truth, gate, info["up"])
    one = time.perf_counter() - t0
    raise ConfigError(
        f"the sweep has {n:,} settings, more than --max-settings {limit}: one setting took "
        f"{one:.3g} s on {_shown_name(bags[0])} ({len(frames)} frames, measured after reading it once), "
        f"so all would take about {_duration(one * n * len(bags))}; sweep with a coarser step, "
        f"or pass --max-settings {n} to run them all"
    )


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

    from objtrack_cli.cli.term import esc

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
            return esc(Path(str(v)).name)
        if isinstance(v, float):
            return f"{v:.2f}" if c not in ("alpha", "iou", "dmin", "dmax") else f"{v:g}"
        return esc(v)

    for r in rows:
        table.add_row(*[cell(r, c) for c in cols], style="bold green" if r.get("best") else None)
    con = Console()
    con.print(table)
    setting = ", ".join(f"{_COMPARE_COLUMNS[k]} {cell(best, k)}" for k in varies if k != "bag")
    con.print(
        f"best by {metric}: {setting or 'the only setting'} ({best.get(metric)}); "
        f"all metrics in {esc(out)}/compare.csv"
    )
