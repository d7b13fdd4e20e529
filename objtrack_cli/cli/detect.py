"""`objtrack detect`: run a detector once, so that `run` and `compare` can replay it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from objtrack_cli.cli.app import command
from objtrack_cli.cli.options import DetectorFlags, Force, Quiet, StreamFlags, option, settings_from
from objtrack_cli.cli.progress import ProgressBar
from objtrack_cli.errors import ConfigError


@command()
def detect(
    bag: Annotated[Path, typer.Argument(metavar="BAG", help="Bag to run the detector on.")],
    output: Annotated[
        Path,
        option("-o", "--output", metavar="FILE.jsonl", help="Detections JSON Lines file to write."),
    ],
    force: Force = False,
    quiet: Quiet = False,
    *,
    detector: DetectorFlags,
    streams: StreamFlags,
) -> None:
    """Run a detector once and save its detections, so that `run` and `compare` can reuse them."""
    from collections import Counter
    from contextlib import closing

    from objtrack_cli.io.outdir import atomic_output
    from objtrack_cli.io.recorded import detection_to_json
    from objtrack_cli.pipeline import frames_with_detections, opened

    if detector.model is None:
        raise ConfigError("detect runs a model: pass --model MODEL.onnx")
    settings = settings_from(None, None, detector, streams)
    inputs = [bag, detector.model, detector.labels]
    with (
        atomic_output(output, force, inputs, kind="file") as tmp,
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
    if not quiet:
        dropped = sum(src.drops.values())
        typer.echo(
            f"{bag.name}: {t['frames']} frames ({dropped} dropped), {n} detections, "
            f"{1000 * t['model'] / max(t['frames'], 1):.1f} ms/frame in the model -> {output}",
            err=True,
        )
