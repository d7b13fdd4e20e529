"""`objtrack simulate`: a rendered RGB-D bag with exact ground truth, written as a robot would."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer

from objtrack_cli.cli.app import command
from objtrack_cli.cli.options import Force, OptionGroup, Quiet, choices, option
from objtrack_cli.cli.progress import ProgressBar
from objtrack_cli.errors import ConfigError, OutputError

SCENARIOS = ("paper-approach", "room-loop", "kitchen")  # sim/simulate.SCENARIOS (light for --help)
FORMATS = ("ros2-mcap", "ros2-db3", "ros1")  # io/bagwriter.FORMATS
_sim = "Simulated detector"


@dataclass(frozen=True)
class SimDetectorFlags(OptionGroup):
    """The simulated detector's error model (sim/detector.SimDetectorParams)."""

    min_pixels: Annotated[
        int,
        option(
            "--min-pixels",
            metavar="N",
            panel=_sim,
            help="Objects smaller than this many pixels are missed.",
        ),
    ] = 150
    miss_rate: Annotated[
        float,
        option("--miss-rate", metavar="P", panel=_sim, help="Probability of missing an object."),
    ] = 0.05
    close_range: Annotated[
        float,
        option(
            "--close-range",
            metavar="M",
            panel=_sim,
            help="Below this distance (m) labels go wrong with high confidence.",
        ),
    ] = 1.0
    close_confusion: Annotated[
        float,
        option(
            "--close-confusion",
            metavar="P",
            panel=_sim,
            help="Probability of a confident wrong label close up or truncated.",
        ),
    ] = 0.6
    far_range: Annotated[
        float,
        option(
            "--far-range",
            metavar="M",
            panel=_sim,
            help="Beyond this distance (m) labels go wrong with low confidence.",
        ),
    ] = 3.5
    far_confusion: Annotated[
        float,
        option(
            "--far-confusion",
            metavar="P",
            panel=_sim,
            help="Probability of a low-confidence wrong label far away.",
        ),
    ] = 0.3


@command()
def simulate(
    out: Annotated[
        Path,
        typer.Argument(
            metavar="OUT",
            help="Bag to write (a folder for the ROS2 formats, a .bag file for ros1); its "
            "ground truth goes beside it as OUT.gt.json.",
        ),
    ],
    scenario: Annotated[
        str,
        option(
            "--scenario",
            metavar="NAME",
            help=f"{choices(SCENARIOS)}: paper-approach goes 3 m -> 0.3 m at -45/0/45 deg.",
        ),
    ] = "room-loop",
    fmt: Annotated[
        str, option("--format", metavar="FORMAT", help=f"Bag format: {choices(FORMATS)}.")
    ] = "ros2-mcap",
    seed: Annotated[int, option("--seed", metavar="N", help="Random seed.")] = 0,
    objects: Annotated[
        int,
        option(
            "--objects",
            metavar="N",
            help="Number of objects (0: the scenario's own); hundreds for scale tests.",
        ),
    ] = 0,
    width: Annotated[int, option("--width", metavar="PX", help="Image width.")] = 640,
    height: Annotated[int, option("--height", metavar="PX", help="Image height.")] = 480,
    rate: Annotated[float, option("--rate", metavar="HZ", help="Image rate.")] = 30.0,
    odom_rate: Annotated[float, option("--odom-rate", metavar="HZ", help="Odometry rate.")] = 50.0,
    duration: Annotated[
        float, option("--duration", metavar="S", help="Seconds (0: the scenario's own).")
    ] = 0.0,
    no_noise: Annotated[
        bool, option("--no-noise", help="Exact poses, depth and stamps; no dropped frames.")
    ] = False,
    odom_drift: Annotated[
        float, option("--odom-drift", metavar="M", help="Odometry random walk, m per sqrt(s).")
    ] = 0.02,
    depth_noise: Annotated[
        float,
        option("--depth-noise", metavar="SCALE", help="Scale of the Kinect-like depth noise."),
    ] = 1.0,
    depth_offset_ms: Annotated[
        float, option("--depth-offset-ms", metavar="MS", help="Depth stamp offset from colour.")
    ] = 5.0,
    drop_rate: Annotated[
        float, option("--drop-rate", metavar="P", help="Share of frames dropped.")
    ] = 0.01,
    raw_rgb: Annotated[
        bool, option("--raw-rgb", help="Raw rgb8 Image instead of JPEG CompressedImage.")
    ] = False,
    compress: Annotated[
        bool, option("--compress", help="zstd (ROS2) or lz4 (ROS1) compression.")
    ] = False,
    model: Annotated[
        Path | None,
        option(
            "--model",
            metavar="MODEL.onnx",
            help="Also run this ONNX detector on the rendered frames.",
        ),
    ] = None,
    force: Force = False,
    quiet: Quiet = False,
    *,
    detector: SimDetectorFlags,
) -> None:
    """Render an indoor RGB-D sequence with exact ground truth and write it as an ordinary bag.

    The bag and OUT.gt.json appear only when the whole sequence is written.
    """
    from objtrack_cli import __version__
    from objtrack_cli.io.outdir import atomic_output, check_replace
    from objtrack_cli.sim.detector import SimDetectorParams
    from objtrack_cli.sim.simulate import SimOptions, gt_path_for
    from objtrack_cli.sim.simulate import simulate as run_sim

    if fmt not in FORMATS:
        raise ConfigError(f"unknown --format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if scenario not in SCENARIOS:
        raise ConfigError(f"unknown --scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
    for name, v in (
        ("--drop-rate", drop_rate),
        ("--miss-rate", detector.miss_rate),
        ("--close-confusion", detector.close_confusion),
        ("--far-confusion", detector.far_confusion),
    ):
        if not 0 <= v <= 1:
            raise ConfigError(f"{name} must be in [0, 1], got {v}")
    if width < 16 or height < 16 or rate <= 0 or odom_rate <= 0:
        raise ConfigError("--width/--height must be >= 16 and rates positive")
    opts = SimOptions(
        scenario=scenario,
        seed=seed,
        objects=objects,
        width=width,
        height=height,
        rate=rate,
        odom_rate=odom_rate,
        duration=duration,
        noise=not no_noise,
        odom_drift=odom_drift,
        depth_noise=depth_noise,
        depth_offset_ms=depth_offset_ms,
        drop_rate=drop_rate,
        raw_rgb=raw_rgb,
        compress=compress,
        detector=SimDetectorParams(**detector.settings()),
    )
    if Path(out).name in ("", ".", ".."):  # `.`, `./`, `/`, '', `..`: a folder, not a name
        raise OutputError(
            f"{out or repr(out)}: name the bag to write (e.g. {Path(out) / 'sim'}), not a folder "
            "that holds other things"
        )
    gt_path = gt_path_for(out)
    kind = "file" if fmt == "ros1" else "dir"
    marker = {"written_by": "objtrack", "version": __version__, "command": "simulate"}
    inputs = [model] if model else []
    # The bag and its sidecar: each written beside its place and renamed in when complete
    # (the bag first: a bag without its sidecar is still a bag).
    with (
        atomic_output(gt_path, force, inputs, kind="file", owned=_simulated_gt) as gt_tmp,
        atomic_output(
            out,
            force,
            inputs,
            kind=kind,
            marker=marker,
            owned=_simulated_ros1,
            # the bag moves in first: only if its ground truth will follow it
            together=lambda: check_replace(
                Path(gt_path).expanduser(), force, "file", _simulated_gt
            ),
        ) as bag_tmp,
        ProgressBar(quiet, "render") as tick,
    ):
        # rosbags' Writer makes a ROS2 bag folder itself and names its files after it: it
        # writes OUT's name inside the temporary folder, whose files then move up into it.
        bag = bag_tmp / out.name if kind == "dir" else bag_tmp
        result = run_sim(bag, fmt, opts, str(model) if model else None, tick, gt_tmp)
        if kind == "dir":
            for part in bag.iterdir():
                part.rename(bag_tmp / part.name)
            bag.rmdir()
    if not quiet:
        typer.echo(
            f"{out}: {result['frames']} frames, {result['objects']} objects; "
            f"ground truth in {gt_path}",
            err=True,
        )


def _simulated_gt(f) -> bool:
    """A ground-truth sidecar objtrack simulated (what --force may replace)."""
    return _written_by_objtrack(json.load(f))


def _written_by_objtrack(gt) -> bool:
    """Ground truth (the sidecar, or a ROS1 bag's /ground_truth) that names objtrack as writer."""
    return isinstance(gt, dict) and str(gt.get("written_by", "")).startswith("objtrack")


def _boxes_of_objtrack(gt: dict) -> bool:
    objects = gt["objects"]
    return isinstance(objects, list) and all(
        isinstance(o, dict) and set(o) == {"id", "class", "aabb", "center"} for o in objects
    )


def _simulated_ros1(f) -> bool:
    """A ROS1 bag objtrack simulated: its /ground_truth topic is the std_msgs/String that
    simulate writes, a JSON object written by objtrack (a recording that merely has a topic of
    that name is not replaced)."""
    from objtrack_cli.errors import ObjtrackError
    from objtrack_cli.io.bags import Bag

    topic = "/ground_truth"
    try:
        with Bag(Path(f.name)) as bag:
            info = bag.topics.get(topic)
            if info is None or info.msgtype != "std_msgs/msg/String":
                return False
            for raw in bag.messages([topic]):
                gt = json.loads(bag.decode(topic, raw.data).data)
                return _written_by_objtrack(gt) or (
                    # what versions before the written_by key wrote
                    isinstance(gt, dict)
                    and set(gt) == {"world_frame", "objects"}
                    and _boxes_of_objtrack(gt)
                )
    except (ObjtrackError, ValueError):  # not a bag it can read (BagError), a message not JSON
        return False
    return False
