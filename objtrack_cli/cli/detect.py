"""`objtrack detect`: run a detector once, so that `run` and `compare` can replay it."""

from __future__ import annotations

import json
import traceback
from pathlib import Path
from typing import Annotated

import typer

from objtrack_cli.cli.app import command, debug_of
from objtrack_cli.cli.batch import failed_result, run_batch
from objtrack_cli.cli.options import (
    DetectorFlags,
    ExecutorFlags,
    Force,
    Quiet,
    StreamFlags,
    jobs_for,
    option,
    settings_from,
)
from objtrack_cli.cli.progress import ProgressBar
from objtrack_cli.errors import ConfigError


@command()
def detect(
    ctx: typer.Context,
    bags: Annotated[
        list[str], typer.Argument(metavar="BAG...", help="Bags (or URLs) to run the detector on.")
    ],
    output: Annotated[
        str,
        option(
            "-o",
            "--output",
            metavar="FILE.jsonl",
            help="Detections JSON Lines file to write (a path or URL); several bags, or a name "
            "ending in / or an existing folder: a folder that gets <bag>.jsonl for each.",
        ),
    ],
    force: Force = False,
    quiet: Quiet = False,
    json_out: Annotated[
        bool,
        option("--json", help="Print one JSON line per bag on stdout as each finishes."),
    ] = False,
    jobs: Annotated[
        int | None,
        option("--jobs", "-j", metavar="N", help="Bags processed in parallel processes."),
    ] = None,
    *,
    detector: DetectorFlags,
    streams: StreamFlags,
    execution: ExecutorFlags,
) -> None:
    """Run a detector once and save its detections, so that `run` and `compare` can reuse them."""
    from objtrack_cli.remote import bag_names, bag_stem, join, names_folder

    if detector.model is None:
        raise ConfigError("detect runs a model: pass --model MODEL.onnx")
    jobs = jobs_for(jobs, len(bags))
    settings = settings_from(None, None, detector, streams)
    debug = debug_of(ctx)
    if len(bags) == 1:
        # a name ending in a slash is a folder: one bag's detections go in it as <bag>.jsonl
        # (a file named like the folder was written)
        folder = names_folder(output)
        targets = [join(output, f"{bag_stem(bags[0])}.jsonl") if folder else output]
    else:
        # the names `run --detections DIR` looks for
        targets = [join(output, f"{n}.jsonl") for n in bag_names(bags)]
    work = list(zip(bags, targets, strict=True))
    # the folder of several bags' files: one this command made and no bag wrote into goes
    # (every bag failed, or the command was interrupted)
    folder_out = len(bags) > 1 or targets[0] != output
    root = Path(str(output)).expanduser() if folder_out and "://" not in str(output) else None

    def here(i: int, given: str, target) -> dict:
        return detect_one(given, target, settings, force, debug, quiet or json_out, detector)

    run_batch(
        work,
        execution.options(jobs, settings, debug),
        verb="detect",
        here=here,
        remote=detect_one,
        remote_args=lambda given, target, cwd: (
            given,
            target,
            settings,
            force,
            debug,
            True,
            detector,
            cwd,
        ),
        line=_line,
        json_out=json_out,
        quiet=quiet,
        root=root,
    )


def detect_one(
    given: str, output, settings, force: bool, debug: bool, quiet: bool, detector, cwd=None
) -> dict:
    """One bag's detections into `output` (here or on a worker; relative paths from `cwd`;
    a URL copied here, or uploaded after): what it did, or what went wrong; never raises for
    one bag's failure."""
    from objtrack_cli.io.recorded import is_detections_file
    from objtrack_cli.remote import local_input, local_output

    try:
        with (
            local_output(
                output, force, "file", cwd, is_detections_file, (given, detector.model)
            ) as target,
            local_input(given, cwd) as bag,
        ):
            done = _detect(bag, target, force, quiet, detector, settings)
    except Exception as err:  # one bag's failure, bug or not, must not stop the others
        if debug:
            traceback.print_exc()
        return failed_result(given, output, err)
    return {**done, "bag": given, "out": str(output), "ok": True, "exit_code": 0, "error": None}


def _detect(bag: Path, output: Path, force: bool, quiet: bool, detector, settings) -> dict:
    from collections import Counter
    from contextlib import closing

    from objtrack_cli.io.outdir import atomic_output
    from objtrack_cli.io.recorded import detection_to_json, is_detections_file
    from objtrack_cli.pipeline import frames_with_detections, no_frames, opened

    inputs = [bag, detector.model, detector.labels]
    with (
        atomic_output(output, force, inputs, kind="file", owned=is_detections_file) as tmp,
        opened(bag, settings) as (_, src, dets),
    ):
        n = 0
        frames = frames_with_detections(src, dets, Counter(), need_depth=False, undistort=False)
        with (
            closing(frames),
            tmp.open("w") as f,
            ProgressBar(quiet, "detect", "detections") as tick,
        ):
            tick(0, len(src), 0)
            for done, (frame, found) in enumerate(frames, 1):
                n += len(found)
                row = {
                    "stamp_ns": frame.stamp_ns,
                    "width": frame.width,
                    "height": frame.height,
                    "detections": [detection_to_json(d) for d in found],
                }
                f.write(json.dumps(row) + "\n")
                tick(done, len(src), n)
    t = dets.detector.timing
    return {
        "frames": t["frames"],
        "frames_dropped": sum(src.drops.values()),
        "detections": n,
        "model_ms_per_frame": round(1000 * t["model"] / max(t["frames"], 1), 3),
        "warnings": no_frames(t["frames"], src.drops),
    }


def _line(result: dict, where: str) -> str:
    name = Path(str(result["bag"])).name
    line = (
        f"{where}{name}: {result['frames']} frames ({result['frames_dropped']} dropped), "
        f"{result['detections']} detections, {result['model_ms_per_frame']:.1f} ms/frame in the "
        f"model -> {result['out']}"
    )
    return "\n".join([line, *(f"  warning: {w}" for w in result.get("warnings") or [])])
