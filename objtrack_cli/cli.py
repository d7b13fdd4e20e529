"""The `objtrack` command line. The only place that turns ObjtrackError into a message and exit code."""

from __future__ import annotations

import errno
import functools
import json
import signal
import sys
import traceback
from pathlib import Path
from typing import Annotated

import typer

from objtrack_cli.errors import ConfigError, ObjtrackError

app = typer.Typer(
    help="Keep the objects an RGB-D robot saw - where they are and what they are - from ROS1/ROS2 bags and MCAP.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
STATE = {"debug": False}
EXIT_INTERRUPTED = 130
EXIT_DROPPED = 10


def _fail(message: str, code: int) -> None:
    typer.echo(f"objtrack: error: {message}", err=True)
    raise typer.Exit(code)


def user_errors(fn):
    """One line for the errors a user can fix; a traceback only with --debug (or for bugs)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except ObjtrackError as err:
            if STATE["debug"]:
                traceback.print_exc()
            _fail(str(err), err.exit_code)
        except KeyboardInterrupt:
            typer.echo("objtrack: interrupted; no partial results were left", err=True)
            raise typer.Exit(EXIT_INTERRUPTED) from None
        except OSError as err:  # the file system said no: permissions, a full disk, I/O errors
            if STATE["debug"]:
                traceback.print_exc()
            where = err.filename or "a file"
            if isinstance(err, PermissionError):
                _fail(f"{where}: permission denied; check who may read it (ls -l)", 3)
            if err.errno == errno.ENOSPC:
                _fail(f"{where}: no space left on the device; no partial results were left", 6)
            _fail(f"{where}: {err.strerror or err}", 3)

    return wrapper


def _sigterm(_signum, _frame):
    raise KeyboardInterrupt


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks for errors.")] = False,
) -> None:
    STATE["debug"] = debug
    signal.signal(signal.SIGTERM, _sigterm)


# ---------------------------------------------------------------- shared options
def _floats(text: str | None, n: int, flag: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"{flag} expects {n} comma-separated numbers, got {text!r}") from None
    if len(values) != n:
        raise ConfigError(f"{flag} expects {n} comma-separated numbers, got {len(values)}")
    return values


def _panel(name: str):
    """typer.Option for the options of one --help panel (the same flags serve several commands)."""

    def option(*flags: str, help: str):
        return typer.Option(*flags, help=help, rich_help_panel=name)

    return option


_streams, _detections, _map = _panel("Streams"), _panel("Detections"), _panel("Map")

RgbTopic = Annotated[
    str | None,
    _streams(
        "--rgb-topic",
        help="Colour image topic (auto: the only Image/CompressedImage with a colour encoding).",
    ),
]
DepthTopic = Annotated[
    str | None,
    _streams(
        "--depth-topic", help="Depth topic: 16UC1/mono16 mm, 32FC1 m, PNG or compressedDepth."
    ),
]
InfoTopic = Annotated[
    str | None,
    _streams(
        "--camera-info-topic", help="CameraInfo of the colour camera (auto: the one beside it)."
    ),
]
PoseTopic = Annotated[
    str | None,
    _streams(
        "--pose-topic",
        help="Odometry/PoseStamped/PoseWithCovarianceStamped/TransformStamped topic, or 'tf'.",
    ),
]
WorldFrame = Annotated[
    str | None,
    _streams("--world-frame", help="World frame for tf (auto: map, else odom, else the tf root)."),
]
BaseFrame = Annotated[
    str | None,
    _streams(
        "--base-frame",
        help="Frame a PoseStamped topic describes, to find the camera extrinsic in tf.",
    ),
]
Extrinsic = Annotated[
    str | None,
    _streams(
        "--extrinsic", help="Body -> camera optical frame as x,y,z,qx,qy,qz,qw (instead of tf)."
    ),
]
Intrinsics = Annotated[
    str | None, _streams("--intrinsics", help="fx,fy,cx,cy when the bag has no usable CameraInfo.")
]
SyncTol = Annotated[
    float | None,
    _streams("--sync-tolerance-ms", help="Max colour/depth stamp difference (default: 30)."),
]
PoseGap = Annotated[
    float | None,
    _streams(
        "--max-pose-gap-ms", help="Max gap between the poses bracketing a frame (default: 250)."
    ),
]

Model = Annotated[
    Path | None, _detections("--model", "-m", help="ONNX detector to run on the colour images.")
]
ModelFormat = Annotated[
    str, _detections("--model-format", help="auto|yolox|ultralytics|yolov5|rcnn|picodet.")
]
Labels = Annotated[
    Path | None,
    _detections(
        "--labels", help="Class names: one per line or JSON (else model metadata, else COCO-80)."
    ),
]
ScoreThr = Annotated[
    float | None, _detections("--score-threshold", help="Detector score threshold (default: 0.3).")
]
NmsIou = Annotated[float | None, _detections("--nms-iou", help="Detector NMS IoU (default: 0.45).")]
Threads = Annotated[
    int | None,
    _detections(
        "--threads", help="onnxruntime intra-op threads (default: 1); spinning is off above 1."
    ),
]
DetTopic = Annotated[
    str | None,
    _detections(
        "--detections-topic", help="vision_msgs/Detection2DArray topic recorded in the bag."
    ),
]
DetFile = Annotated[
    Path | None,
    _detections("--detections", help="Detections JSON Lines file (from `objtrack detect`)."),
]

Preset = Annotated[
    str | None,
    _map("--preset", help="robust (default: holds on real poses) or paper (exactly Choi et al.)."),
]
PresetSweep = Annotated[
    str | None,
    _map(
        "--preset",
        help="Starting point(s) of the sweep: robust (default), paper, or paper,robust for both.",
    ),
]
Config = Annotated[
    Path | None,
    _map("--config", "-c", help="TOML file with any of these settings; flags override it."),
]
Alpha = Annotated[
    float | None, _map("--alpha", help="Weight of the class probability in S_obj (paper: 0.4).")
]
Dmin = Annotated[
    float | None, _map("--dmin", help="S_depth is 0 at this distance, metres (paper: 0.8).")
]
Dmax = Annotated[
    float | None, _map("--dmax", help="S_depth is 1 at this distance, metres (paper: 3.0).")
]
DepthScore = Annotated[
    str | None, _map("--depth-score", help="clamp (paper) or plateau (falls again beyond dmax).")
]
Lift = Annotated[
    str | None, _map("--lift", help="mean (paper) or median-inner (robust) depth of the box.")
]
Iou = Annotated[
    float | None,
    _map("--iou", help="Association threshold (reproj-iou: 0.9, hybrid: 0.3, iou3d: 0.25)."),
]
K = Annotated[int | None, _map("--k", help="Nearest stored objects compared (paper: 3).")]
Assoc = Annotated[
    str | None,
    _map("--association", help="reproj-iou (paper) | hybrid (robust) | iou3d | centroid."),
]
Policy = Annotated[
    str | None,
    _map("--label-policy", help="objectness (paper) | maxprob | latest | vote (robust) | bayes."),
]
Gate = Annotated[
    float | None,
    _map("--gate", help="3D gate of centroid/hybrid association, metres (default: 0.5)."),
]
MinObs = Annotated[
    int | None,
    _map(
        "--min-observations", help="Report objects seen at least this often (paper: 1, robust: 2)."
    ),
]


def settings_from(config, preset_name, **flags):
    from objtrack_cli.config import build_settings

    for key, n, flag in (("extrinsic", 7, "--extrinsic"), ("intrinsics", 4, "--intrinsics")):
        if isinstance(flags.get(key), str):
            flags[key] = _floats(flags[key], n, flag)
    for key in ("model", "labels", "detections"):
        if flags.get(key) is not None:
            flags[key] = str(flags[key])
    return build_settings(config, preset_name, **flags)


def _check_bags(bags: list[Path]) -> None:
    from objtrack_cli.errors import BagError

    for b in bags:
        if not b.exists():
            raise BagError(f"{b}: no such file or directory")


# ---------------------------------------------------------------- info
@app.command()
@user_errors
def info(
    bag: Annotated[Path, typer.Argument(help="ROS1 .bag, ROS2 bag folder, .db3 or .mcap file.")],
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON object for scripts.")
    ] = False,
    rgb_topic: RgbTopic = None,
    depth_topic: DepthTopic = None,
    camera_info_topic: InfoTopic = None,
    pose_topic: PoseTopic = None,
    world_frame: WorldFrame = None,
    base_frame: BaseFrame = None,
    extrinsic: Extrinsic = None,
    intrinsics: Intrinsics = None,
    sync_tolerance_ms: SyncTol = None,
    max_pose_gap_ms: PoseGap = None,
) -> None:
    """What is in a bag, which streams objtrack would use and why, and how frames synchronise."""
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.frames import FrameSource
    from objtrack_cli.io.recorded import detection_topics

    settings = settings_from(
        None,
        None,
        rgb_topic=rgb_topic,
        depth_topic=depth_topic,
        camera_info_topic=camera_info_topic,
        pose_topic=pose_topic,
        world_frame=world_frame,
        base_frame=base_frame,
        extrinsic=extrinsic,
        intrinsics=intrinsics,
        sync_tolerance_ms=sync_tolerance_ms,
        max_pose_gap_ms=max_pose_gap_ms,
    )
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
                }
            )
        out = {
            "path": str(bag),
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
            out["objtrack"] = {"error": str(err)}
        out["warnings"] = b.warnings
    if json_out:
        typer.echo(json.dumps(out, indent=2, default=str))
        return
    _print_info(out)


def _print_info(out: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    con.print(f"[bold]{out['path']}[/] ({out['kind']}), {out['duration_s']} s")
    # Topic names are what the flags take: they keep their width, the other columns give way.
    table = Table(show_edge=False)
    longest = max((len(t["topic"]) for t in out["topics"]), default=5)
    table.add_column("topic", no_wrap=True, min_width=min(longest, max(con.width - 30, 20)))
    table.add_column("type", overflow="fold")
    table.add_column("count", justify="right")
    table.add_column("Hz", justify="right")
    notes = [t["note"] or ("" if t["decodable"] else "not decoded") for t in out["topics"]]
    if any(notes):
        table.add_column("note", overflow="fold")
    for t, note in zip(out["topics"], notes, strict=True):
        kind = t["type"].replace("/msg/", "/", 1)  # sensor_msgs/Image, as ROS tools print it
        row = [t["topic"], kind, str(t["count"]), str(t["rate_hz"] or "")]
        table.add_row(*row, *([note] if any(notes) else []))
    con.print(table)
    ot = out["objtrack"]
    if "error" in ot:
        con.print(f"[yellow]objtrack cannot use this bag as is:[/] {ot['error']}")
    else:
        s = ot["streams"]
        con.print("[bold]Streams objtrack would use[/]")
        for key in ("rgb", "depth", "camera_info", "pose"):
            con.print(f"  {key:12s} {s[key]}  [dim]({s['why'].get(key, '')})[/]")
        con.print(f"  world frame  {s['world_frame']}, camera frame {s['camera_frame']}")
        for note in s["notes"]:
            con.print(f"  [dim]note: {note}[/]")
        unsupported = {t: k for t, k in ot["image_topics"].items() if k.startswith("unsupported")}
        for t, k in unsupported.items():
            con.print(f"  [yellow]warning:[/] {t}: unsupported encoding {k.split(':', 1)[1]!r}")
        con.print(
            f"[bold]Synchronisation[/] {ot['messages']['rgb']} colour, {ot['messages']['depth']} depth -> {ot['frames']} frames"
        )
        for why, n in ot["dropped"].items():
            con.print(f"  dropped {n}: {why}")
        con.print(f"  detections recorded: {', '.join(ot['detection_topics']) or 'none'}")
    for w in out["warnings"]:
        con.print(f"[yellow]warning:[/] {w}")


# ---------------------------------------------------------------- detect
@app.command()
@user_errors
def detect(
    bag: Annotated[Path, typer.Argument(help="Bag to run the detector on.")],
    model: Annotated[Path, typer.Option("--model", "-m", help="ONNX detector.")],
    output: Annotated[
        Path, typer.Option("-o", "--output", help="Detections JSON Lines file to write.")
    ],
    model_format: ModelFormat = "auto",
    labels: Labels = None,
    score_threshold: ScoreThr = None,
    nms_iou: NmsIou = None,
    threads: Threads = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace an existing output file.")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
    rgb_topic: RgbTopic = None,
    depth_topic: DepthTopic = None,
    camera_info_topic: InfoTopic = None,
    pose_topic: PoseTopic = None,
    intrinsics: Intrinsics = None,
) -> None:
    """Run a detector once and save its detections, so that `run` and `compare` can reuse them."""
    from collections import Counter
    from contextlib import closing

    from objtrack_cli.io.outdir import atomic_output
    from objtrack_cli.io.recorded import detection_to_json
    from objtrack_cli.pipeline import frames_with_detections, opened

    settings = settings_from(
        None,
        None,
        model=model,
        model_format=model_format,
        labels=labels,
        score_threshold=score_threshold,
        nms_iou=nms_iou,
        threads=threads,
        rgb_topic=rgb_topic,
        depth_topic=depth_topic,
        camera_info_topic=camera_info_topic,
        pose_topic=pose_topic,
        intrinsics=intrinsics,
    )
    _check_bags([bag])
    inputs = [bag, model, labels]
    with (
        atomic_output(output, force, inputs, kind="file") as tmp,
        opened(bag, settings) as (_, src, dets),
    ):
        n = 0
        frames = frames_with_detections(src, dets, Counter(), need_depth=False)
        with (
            closing(frames),
            tmp.open("w") as f,
            _progress(quiet, "detect", "detections") as tick,
        ):
            tick(0, len(src), 0)
            for done, (frame, found) in enumerate(frames, 1):
                n += len(found)
                f.write(
                    json.dumps(
                        {
                            "stamp_ns": frame.stamp_ns,
                            "width": frame.width,
                            "height": frame.height,
                            "detections": [detection_to_json(d) for d in found],
                        }
                    )
                    + "\n"
                )
                tick(done, len(src), n)
    t = dets.detector.timing
    if not quiet:
        dropped = sum(src.drops.values())
        typer.echo(
            f"{bag.name}: {t['frames']} frames ({dropped} dropped), {n} detections, "
            f"{1000 * t['model'] / max(t['frames'], 1):.1f} ms/frame in the model -> {output}",
            err=True,
        )


class _progress:
    """A rich progress bar on a terminal, nothing otherwise: frames done of the total, frames/s
    since the frames started (opening the bag and pass 1 of the sync come before), and a
    running count named by `unit` (objects, detections)."""

    def __init__(self, quiet: bool, what: str, unit: str | None = None) -> None:
        self.enabled = not quiet and sys.stderr.isatty()
        self.what, self.unit = what, unit

    def __enter__(self):
        if not self.enabled:
            return lambda *_: None
        import time

        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]} frames/s"),
            TextColumn("{task.fields[extra]}"),
            TimeRemainingColumn(),
            transient=True,
        )
        self.bar.start()
        self.task = self.bar.add_task(self.what, total=None, rate="-", extra="")
        t0 = None

        def tick(done: int, total: int | None, count: int | None = None) -> None:
            nonlocal t0
            now = time.perf_counter()
            if t0 is None or done == 0:
                t0 = now
            rate = f"{done / (now - t0):.1f}" if done and now > t0 else "-"
            extra = f"{count} {self.unit}" if self.unit and count is not None else ""
            self.bar.update(self.task, completed=done, total=total, rate=rate, extra=extra)

        return tick

    def __exit__(self, *exc):
        if self.enabled:
            self.bar.stop()


# ---------------------------------------------------------------- run
@app.command()
@user_errors
def run(
    bags: Annotated[
        list[Path], typer.Argument(help="One or more bags (ROS1 .bag, ROS2 folder, .db3, .mcap).")
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "-o",
            "--out",
            help="Output folder (several bags: a folder per bag inside it) (default: objtrack-out/<bag>).",
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace an existing output folder.")
    ] = False,
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="No progress bar and no summary line.")
    ] = False,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the summary as one JSON object per bag on stdout.")
    ] = False,
    jobs: Annotated[
        int, typer.Option("--jobs", "-j", help="Bags processed in parallel processes.")
    ] = 1,
    with_images: Annotated[
        bool, typer.Option("--with-images", help="Put the colour images into objtrack.mcap.")
    ] = False,
    no_plot: Annotated[bool, typer.Option("--no-plot", help="Skip map.png.")] = False,
    fmt: Annotated[
        list[str] | None,
        typer.Option("--format", help="Extra export: benchbot (BenchBot object-map results)."),
    ] = None,
    strict: Annotated[
        bool, typer.Option("--strict", help=f"Exit {EXIT_DROPPED} when frames were dropped.")
    ] = False,
    config: Config = None,
    preset: Preset = None,
    alpha: Alpha = None,
    dmin: Dmin = None,
    dmax: Dmax = None,
    depth_score: DepthScore = None,
    lift: Lift = None,
    iou: Iou = None,
    k: K = None,
    association: Assoc = None,
    label_policy: Policy = None,
    gate: Gate = None,
    min_observations: MinObs = None,
    model: Model = None,
    model_format: ModelFormat = "auto",
    labels: Labels = None,
    score_threshold: ScoreThr = None,
    nms_iou: NmsIou = None,
    threads: Threads = None,
    detections_topic: DetTopic = None,
    detections: DetFile = None,
    rgb_topic: RgbTopic = None,
    depth_topic: DepthTopic = None,
    camera_info_topic: InfoTopic = None,
    pose_topic: PoseTopic = None,
    world_frame: WorldFrame = None,
    base_frame: BaseFrame = None,
    extrinsic: Extrinsic = None,
    intrinsics: Intrinsics = None,
    sync_tolerance_ms: SyncTol = None,
    max_pose_gap_ms: PoseGap = None,
) -> None:
    """Build the object map of each bag: objects.json, decisions.jsonl, run.json, objtrack.mcap, map.png.

    With no detection source given, a vision_msgs/Detection2DArray topic recorded in the bag is used.
    """
    from objtrack_cli.pipeline import OutputOptions, run_bag, summary_line

    fmt = fmt or []
    if set(fmt) - {"benchbot"}:
        raise ConfigError(
            f"unknown --format {', '.join(sorted(set(fmt) - {'benchbot'}))}; available: benchbot"
        )
    if jobs < 1:
        raise ConfigError("--jobs must be >= 1")
    settings = settings_from(
        config,
        preset,
        alpha=alpha,
        dmin=dmin,
        dmax=dmax,
        depth_score=depth_score,
        lift=lift,
        iou=iou,
        k=k,
        association=association,
        label_policy=label_policy,
        gate=gate,
        min_observations=min_observations,
        model=model,
        model_format=None if model_format == "auto" else model_format,
        labels=labels,
        score_threshold=score_threshold,
        nms_iou=nms_iou,
        threads=threads,
        detections_topic=detections_topic,
        detections=detections,
        rgb_topic=rgb_topic,
        depth_topic=depth_topic,
        camera_info_topic=camera_info_topic,
        pose_topic=pose_topic,
        world_frame=world_frame,
        base_frame=base_frame,
        extrinsic=extrinsic,
        intrinsics=intrinsics,
        sync_tolerance_ms=sync_tolerance_ms,
        max_pose_gap_ms=max_pose_gap_ms,
    )
    _check_bags(bags)
    outputs = OutputOptions(
        force=force, with_images=with_images, plot=not no_plot, benchbot="benchbot" in fmt
    )
    targets = _out_dirs(bags, out)
    summaries = []
    if jobs > 1 and len(bags) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [
                pool.submit(_run_one, b, o, settings, outputs)
                for b, o in zip(bags, targets, strict=True)
            ]
            for f in futures:
                summaries.append(f.result())
    else:
        for b, o in zip(bags, targets, strict=True):
            with _progress(quiet or json_out, f"run {b.name}", "objects") as tick:
                summaries.append(run_bag(b, o, settings, outputs, tick))
    failed = [s for s in summaries if "error" in s]
    for s in summaries:
        if json_out:
            typer.echo(json.dumps(s, sort_keys=True))
        elif not quiet:
            typer.echo(s.get("error") or summary_line(s), err=True)
    if failed:
        raise typer.Exit(failed[0]["exit_code"])
    if strict and any(s["frames_dropped"] for s in summaries):
        raise typer.Exit(EXIT_DROPPED)


def _run_one(bag, out, settings, outputs) -> dict:
    from objtrack_cli.pipeline import run_bag

    try:
        return run_bag(bag, out, settings, outputs)
    except ObjtrackError as err:
        return {"bag": str(bag), "error": f"objtrack: error: {err}", "exit_code": err.exit_code}


def _out_dirs(bags: list[Path], out: Path | None) -> list[Path]:
    names = [b.name if b.is_dir() else b.stem for b in bags]
    if len(set(names)) != len(names):
        names = [f"{i:02d}_{n}" for i, n in enumerate(names)]
    if out is None:
        return [Path("objtrack-out") / n for n in names]
    if len(bags) == 1:
        return [out]
    return [out / n for n in names]


# ---------------------------------------------------------------- simulate
@app.command()
@user_errors
def simulate(
    out: Annotated[
        Path, typer.Argument(help="Bag to write (a folder for ROS2 formats, a .bag file for ros1).")
    ],
    scenario: Annotated[
        str,
        typer.Option(
            "--scenario", help="paper-approach (3 m -> 0.3 m at -45/0/45 deg) or room-loop."
        ),
    ] = "room-loop",
    fmt: Annotated[
        str, typer.Option("--format", help="ros2-mcap | ros2-db3 | ros1.")
    ] = "ros2-mcap",
    seed: Annotated[int, typer.Option("--seed")] = 0,
    objects: Annotated[
        int,
        typer.Option(
            "--objects", help="Number of objects (0: the scenario's own); hundreds for scale tests."
        ),
    ] = 0,
    width: Annotated[int, typer.Option("--width")] = 640,
    height: Annotated[int, typer.Option("--height")] = 480,
    rate: Annotated[float, typer.Option("--rate", help="Image rate, Hz.")] = 30.0,
    odom_rate: Annotated[float, typer.Option("--odom-rate", help="Odometry rate, Hz.")] = 50.0,
    duration: Annotated[
        float, typer.Option("--duration", help="Seconds (0: the scenario's own).")
    ] = 0.0,
    no_noise: Annotated[
        bool, typer.Option("--no-noise", help="Exact poses, depth and stamps; no dropped frames.")
    ] = False,
    odom_drift: Annotated[
        float, typer.Option("--odom-drift", help="Odometry random walk, m per sqrt(s).")
    ] = 0.02,
    depth_noise: Annotated[
        float, typer.Option("--depth-noise", help="Scale of the Kinect-like depth noise model.")
    ] = 1.0,
    depth_offset_ms: Annotated[
        float, typer.Option("--depth-offset-ms", help="Depth stamp offset from colour.")
    ] = 5.0,
    drop_rate: Annotated[
        float, typer.Option("--drop-rate", help="Share of frames dropped.")
    ] = 0.01,
    raw_rgb: Annotated[
        bool, typer.Option("--raw-rgb", help="Raw rgb8 Image instead of JPEG CompressedImage.")
    ] = False,
    compress: Annotated[
        bool, typer.Option("--compress", help="zstd (ROS2) / lz4 (ROS1) compression.")
    ] = False,
    model: Annotated[
        Path | None,
        typer.Option("--model", help="Also run this ONNX detector on the rendered frames."),
    ] = None,
    min_pixels: Annotated[
        int,
        typer.Option(
            "--min-pixels",
            help="Simulated detector: objects smaller than this are missed.",
            rich_help_panel="Simulated detector",
        ),
    ] = 150,
    miss_rate: Annotated[
        float, typer.Option("--miss-rate", rich_help_panel="Simulated detector")
    ] = 0.05,
    close_range: Annotated[
        float,
        typer.Option(
            "--close-range",
            help="Below this distance (m) labels go wrong with high confidence.",
            rich_help_panel="Simulated detector",
        ),
    ] = 1.0,
    close_confusion: Annotated[
        float,
        typer.Option(
            "--close-confusion",
            help="Probability of a confident wrong label close up or truncated.",
            rich_help_panel="Simulated detector",
        ),
    ] = 0.6,
    far_range: Annotated[
        float, typer.Option("--far-range", rich_help_panel="Simulated detector")
    ] = 3.5,
    far_confusion: Annotated[
        float,
        typer.Option(
            "--far-confusion",
            help="Probability of a low-confidence wrong label far away.",
            rich_help_panel="Simulated detector",
        ),
    ] = 0.3,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Render an indoor RGB-D sequence with exact ground truth and write it as an ordinary bag."""
    from objtrack_cli.errors import OutputError
    from objtrack_cli.sim.detector import SimDetectorParams
    from objtrack_cli.sim.simulate import SimOptions
    from objtrack_cli.sim.simulate import simulate as run_sim

    if out.exists():
        raise OutputError(f"{out} exists; choose another path")
    for name, v in (
        ("--drop-rate", drop_rate),
        ("--miss-rate", miss_rate),
        ("--close-confusion", close_confusion),
        ("--far-confusion", far_confusion),
    ):
        if not 0 <= v <= 1:
            raise ConfigError(f"{name} must be in [0, 1], got {v}")
    if width < 16 or height < 16 or rate <= 0 or odom_rate <= 0:
        raise ConfigError("--width/--height must be >= 16 and rates positive")
    det = SimDetectorParams(
        min_pixels=min_pixels,
        miss_rate=miss_rate,
        close_range=close_range,
        close_confusion=close_confusion,
        far_range=far_range,
        far_confusion=far_confusion,
    )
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
        detector=det,
    )
    with _progress(quiet, "render") as tick:
        result = run_sim(out, fmt, opts, str(model) if model else None, tick)
    if not quiet:
        typer.echo(
            f"{out}: {result['frames']} frames, {result['objects']} objects; ground truth in {result['ground_truth']}",
            err=True,
        )


# ---------------------------------------------------------------- eval
@app.command("eval")
@user_errors
def eval_cmd(
    map_path: Annotated[
        Path,
        typer.Argument(
            metavar="MAP",
            help="objects.json, an objtrack output folder, or a BenchBot results file.",
        ),
    ],
    gt: Annotated[
        Path,
        typer.Option(
            "--gt", help="Ground truth: <bag>.gt.json from simulate, or BenchBot ground truth."
        ),
    ],
    gate: Annotated[
        float, typer.Option("--gate", help="Max centre distance of a match, metres.")
    ] = 0.5,
    json_out: Annotated[bool, typer.Option("--json", help="Print the metrics as JSON.")] = False,
) -> None:
    """Score a map against ground truth: precision, recall, F1, class accuracy, duplicates, flips, OMQ."""
    from objtrack_cli.core.evaluate import evaluate
    from objtrack_cli.evaluation import load_gt, load_map

    if gate <= 0:
        raise ConfigError("--gate must be positive")
    metrics = evaluate(load_map(map_path), load_gt(gt), gate)
    if json_out:
        typer.echo(json.dumps(metrics, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    con = Console()
    table = Table(title="per ground-truth object", show_edge=False)
    for col in ("gt", "class", "matched as", "distance m", "quality"):
        table.add_column(col)
    for r in metrics["per_object"]:
        table.add_row(
            str(r["gt_id"]),
            r["gt_class"],
            r["map_class"] or "-",
            "" if r["distance"] is None else f"{r['distance']:.2f}",
            f"{r['quality']:.2f}",
        )
    con.print(table)
    con.print(
        f"objects {metrics['objects']} / ground truth {metrics['ground_truth']}, matched {metrics['matched']} within {gate} m: "
        f"precision {metrics['precision']:.3f} recall {metrics['recall']:.3f} F1 {metrics['f1']:.3f}; "
        f"class accuracy {metrics['class_accuracy']:.3f}, class-aware F1 {metrics['class_f1']:.3f}; "
        f"duplicates {metrics['duplicates']}, label flips {metrics['label_flips']}, OMQ {metrics['omq']:.3f}"
    )


# ---------------------------------------------------------------- compare
@app.command()
@user_errors
def compare(
    bags: Annotated[list[Path], typer.Argument(help="Bags to compare settings on.")],
    out: Annotated[
        Path, typer.Option("-o", "--out", help="Folder for compare.csv, compare.json, compare.png.")
    ] = Path("objtrack-compare"),
    alpha: Annotated[
        str | None,
        typer.Option(
            "--alpha",
            help="Sweep: 0:1:0.1 or 0.2,0.4 (default: the preset's).",
            rich_help_panel="Sweep",
        ),
    ] = None,
    label_policy: Annotated[
        str | None,
        typer.Option(
            "--label-policy",
            help="Comma list of objectness,maxprob,latest,vote,bayes.",
            rich_help_panel="Sweep",
        ),
    ] = None,
    association: Annotated[
        str | None,
        typer.Option(
            "--association",
            help="Comma list of reproj-iou,hybrid,iou3d,centroid.",
            rich_help_panel="Sweep",
        ),
    ] = None,
    iou: Annotated[
        str | None,
        typer.Option("--iou", help="Sweep of the association threshold.", rich_help_panel="Sweep"),
    ] = None,
    dmin: Annotated[
        str | None, typer.Option("--dmin", help="Sweep of dmin.", rich_help_panel="Sweep")
    ] = None,
    dmax: Annotated[
        str | None, typer.Option("--dmax", help="Sweep of dmax.", rich_help_panel="Sweep")
    ] = None,
    gt: Annotated[
        Path | None,
        typer.Option(
            "--gt", help="Ground truth for all bags (default: <bag>.gt.json beside each bag)."
        ),
    ] = None,
    gate: Annotated[float, typer.Option("--gate", help="Match / duplicate gate, metres.")] = 0.5,
    jobs: Annotated[
        int, typer.Option("--jobs", "-j", help="Settings evaluated in parallel processes.")
    ] = 1,
    json_out: Annotated[bool, typer.Option("--json", help="Print the rows as JSON.")] = False,
    config: Config = None,
    preset: PresetSweep = None,
    model: Model = None,
    model_format: ModelFormat = "auto",
    labels: Labels = None,
    score_threshold: ScoreThr = None,
    detections_topic: DetTopic = None,
    detections: DetFile = None,
    rgb_topic: RgbTopic = None,
    depth_topic: DepthTopic = None,
    camera_info_topic: InfoTopic = None,
    pose_topic: PoseTopic = None,
    intrinsics: Intrinsics = None,
) -> None:
    """Which setting to trust on your data: sweep alpha, label policies, associations (cross product)."""
    from objtrack_cli import compare as cmp

    names = [v.strip() for v in (preset or "").split(",") if v.strip()]
    settings = settings_from(
        config,
        names[0] if names else None,
        model=model,
        model_format=None if model_format == "auto" else model_format,
        labels=labels,
        score_threshold=score_threshold,
        detections_topic=detections_topic,
        detections=detections,
        rgb_topic=rgb_topic,
        depth_topic=depth_topic,
        camera_info_topic=camera_info_topic,
        pose_topic=pose_topic,
        intrinsics=intrinsics,
    )
    _check_bags(bags)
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
    rows = cmp.compare(bags, settings, grid, cmp.gt_for(bags, gt), gate, jobs, bases)
    best = cmp.mark_best(rows)
    cmp.write_outputs(out, rows)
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


def main() -> None:
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
