"""`objtrack run`: the object map of each bag; several bags as a batch that keeps going."""

from __future__ import annotations

import traceback
from pathlib import Path
from typing import Annotated

import typer

from objtrack_cli.cli.app import (
    EXIT_DROPPED,
    command,
    debug_of,
)
from objtrack_cli.cli.batch import failed_result, run_batch
from objtrack_cli.cli.options import (
    Config,
    DetectorFlags,
    ExecutorFlags,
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
from objtrack_cli.errors import ConfigError, OutputError
from objtrack_cli.io.outdir import MARKER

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
        str | None,
        option(
            "-o",
            "--out",
            metavar="DIR",
            help="Output folder or URL; several bags: a folder per bag inside it "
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
        int | None,
        option(
            "--jobs",
            "-j",
            metavar="N",
            help="Bags processed in parallel processes (default 1; ray: the CPUs of the "
            "instance started for the command, default all).",
        ),
    ] = None,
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
            help=f"Exit {EXIT_DROPPED} when frames were dropped, 3 at a damaged MCAP chunk or an "
            "MCAP cut short (its rest lost).",
        ),
    ] = False,
    config: Config = None,
    *,
    map_flags: MapFlags,
    detector: DetectorFlags,
    recorded: RecordedFlags,
    streams: StreamFlags,
    execution: ExecutorFlags,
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
    work = list(zip(bags, out_dirs(bags, out), strict=True))
    each = dict(zip((str(t) for _, t in work), detections_per_bag(settings, bags), strict=True))
    refuse_outputs_in_inputs(work)
    debug = debug_of(ctx)
    # several bags write into OUT/<bag>: an OUT this command made and no bag wrote into goes
    root = (
        Path(out).expanduser() if out is not None and len(bags) > 1 and "://" not in out else None
    )
    if root is not None and (root / MARKER).is_file():
        # one run's output: the bags' folders would go beside its files, and --force on it
        # later would call them foreign
        raise OutputError(
            f"{root} is the output of one objtrack run; several bags write OUT/<bag> folders: "
            "pass another -o (or move it away)"
        )

    def here(i: int, given: str, target) -> dict:
        """A bag run in this process, with its progress bar over frames."""
        name = Path(given).name
        what = f"run {name}" if len(work) == 1 else f"run bag {i + 1}/{len(work)} {name}"
        with ProgressBar(quiet or json_out, what, "objects") as tick:
            return run_one(given, target, each[str(target)], outputs, debug, tick)

    def remote_args(given: str, target, cwd) -> tuple:
        return given, target, each[str(target)], outputs, debug, None, cwd

    run_batch(
        work,
        execution.options(jobs, settings, debug),
        verb="run",
        here=here,
        remote=run_one,
        remote_args=remote_args,
        line=_summary,
        json_out=json_out,
        quiet=quiet,
        strict=strict,
        root=root,
    )


def run_one(given: str, out, settings, outputs, debug: bool, tick=None, cwd=None) -> dict:
    """One bag of a batch (here or on a worker): its summary, or what went wrong; never raises
    for one bag's failure (KeyboardInterrupt still stops the batch). A bag or an output given
    as a URL is copied here first, or uploaded after (remote.py); relative paths are taken
    from the command's folder `cwd` on a worker that runs elsewhere."""
    from objtrack_cli.pipeline import run_bag
    from objtrack_cli.remote import is_url, local_input, local_output, plain

    try:
        d = settings.detection
        inputs = (given, d.model, d.labels, d.detections)
        with (
            local_output(out, outputs.force, cwd=cwd, inputs=inputs, command="run") as target,
            local_input(given, cwd) as bag,
        ):
            shown = None  # what run.json and objtrack.mcap record: the paths as a local run does
            url = is_url(given) or plain(given) != given  # file:// too: kept as given
            if cwd or url or is_url(out):
                shown = (given if url else str(Path(given)), str(out))
            summary = run_bag(bag, target, settings, outputs, tick, shown=shown)
    except Exception as err:  # one bag's failure, bug or not, must not stop the others
        if debug:
            traceback.print_exc()
        return failed_result(given, out, err)
    return {**summary, "bag": given, "ok": True, "exit_code": 0, "error": None}


def _summary(result: dict, where: str) -> str:
    from objtrack_cli.pipeline import summary_line

    return summary_line(result, prefix=where)


def refuse_outputs_in_inputs(work: list[tuple[str, object]]) -> None:
    """Every bag's output against every bag of the batch, before any runs: `run a c -o a/maps`
    refused a's own output but wrote c's inside bag folder a (whose digest then changed)."""
    from objtrack_cli.io.outdir import check_target
    from objtrack_cli.remote import is_url, plain

    if len(work) < 2:
        return  # one bag: its run checks it
    bags = [Path(plain(g)) for g, _ in work if not is_url(g)]
    for _, target in work:
        if not is_url(str(target)):
            check_target(Path(target), bags)


def detections_per_bag(settings, bags: list[str]) -> list:
    """Each bag's settings: with `--detections DIR` (the folder `detect A B -o DIR` wrote) its
    own DIR/<bag>.jsonl. One detections file for several bags is refused: the bags' stamps
    may match (simulated or sim-time bags all start at 0), and every bag then got the first
    bag's boxes, with nothing said."""
    import dataclasses

    from objtrack_cli.remote import bag_names, join, names_folder

    given = settings.detection.detections
    if not given:
        return [settings] * len(bags)
    if not names_folder(given):
        if len(bags) > 1:
            raise ConfigError(
                f"--detections {given}: one detections file for {len(bags)} bags; each bag has its "
                "own: pass the folder `objtrack detect BAG ... -o DIR` wrote (DIR/<bag>.jsonl)"
            )
        return [settings]
    return [
        dataclasses.replace(
            settings,
            detection=dataclasses.replace(
                settings.detection, detections=str(join(given, f"{n}.jsonl"))
            ),
        )
        for n in bag_names(bags)
    ]


def out_dirs(bags: list[str], out: str | None) -> list[Path | str]:
    """The output of each bag: OUT itself for one bag, OUT/<bag name> for several (a URL
    stays a URL), numbered when two names would be one folder. Names are compared as a
    case-insensitive, normalising file system (macOS, Windows) sees them, whatever this one
    is: `Run.bag` and `run.bag` would otherwise write into one folder there."""
    from objtrack_cli.remote import bag_names, is_url, join, plain

    out = plain(out)
    names = bag_names(bags)
    if out is None:
        return [Path("objtrack-out") / n for n in names]
    root = out if is_url(out) else Path(out)
    if len(bags) == 1:
        return [root]
    return [join(root, n) for n in names]
