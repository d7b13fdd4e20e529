"""Options shared by several commands, each declared once, in groups.

A group is a frozen dataclass whose fields are Typer options. A command takes a group as
one parameter (`streams: StreamFlags`); `expand_groups` shows Typer the group's fields as
options and hands the command one instance. `settings()` gives the values a group sets,
for `config.build_settings` (None: not given).

Every option names a metavar (`TOPIC`, `MS`, ...) and flags none, so that `--help` shows
no type placeholders such as `<float>`; choice lists are written with spaces, so that a
narrow terminal wraps them instead of cutting them.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import typing
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated

import typer

from objtrack_cli.core.params import ASSOCIATIONS, EXTENTS, LABEL_POLICIES, LIFTS
from objtrack_cli.errors import ConfigError

# config.MODEL_FORMATS, repeated so that `--help` does not import the bag readers (a test checks
# both agree)
MODEL_FORMATS = ("auto", "yolox", "ultralytics", "yolov5", "rcnn", "picodet")


def choices(names, default: str | None = None) -> str:
    """'a, b (default) or c': a list a terminal can wrap."""
    shown = [f"{n} (default)" if n == default else n for n in names]
    return ", ".join(shown[:-1]) + " or " + shown[-1] if len(shown) > 1 else shown[0]


def option(*decls: str, help: str, metavar: str = "", panel: str | None = None, **kw):
    """A typer.Option with its metavar (flags: none) and help panel."""
    return typer.Option(*decls, help=help, metavar=metavar, rich_help_panel=panel, **kw)


def _panel(name: str):
    return functools.partial(option, panel=name)


_streams, _detector, _map = _panel("Streams"), _panel("Detections"), _panel("Map")
_execution = _panel("Execution")

# ---------------------------------------------------------------- options of one line
Force = Annotated[bool, option("--force", help="Replace an output objtrack wrote before.")]
Quiet = Annotated[bool, option("--quiet", "-q", help="No progress bar and no summary line.")]
Config = Annotated[
    Path | None,
    option(
        "--config",
        "-c",
        metavar="FILE",
        panel="Map",
        help="TOML file (or the run.json of an earlier run) with any of these settings; "
        "flags override it.",
    ),
]
MAX_JOBS = 256


def jobs_for(jobs: int | None, work: int) -> int | None:
    """--jobs as asked, refused when absurd, and never more processes than pieces of work
    (None: not given, the executor's default)."""
    if jobs is None:
        return None
    if jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {jobs}")
    if jobs > MAX_JOBS:
        raise ConfigError(
            f"--jobs {jobs} is more processes than objtrack starts (at most {MAX_JOBS}); "
            "one per CPU core is plenty"
        )
    return max(1, min(jobs, work))


# ---------------------------------------------------------------- groups
class OptionGroup:
    """Base of the option groups; `settings()` is what the group asks of build_settings."""

    def settings(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class StreamFlags(OptionGroup):
    rgb_topic: Annotated[
        str | None,
        _streams(
            "--rgb-topic",
            metavar="TOPIC",
            help="Colour image topic (auto: the only Image or CompressedImage with a colour "
            "encoding).",
        ),
    ] = None
    depth_topic: Annotated[
        str | None,
        _streams(
            "--depth-topic",
            metavar="TOPIC",
            help="Depth topic: 16UC1 or mono16 mm, 32FC1 m, PNG or compressedDepth.",
        ),
    ] = None
    camera_info_topic: Annotated[
        str | None,
        _streams(
            "--camera-info-topic",
            metavar="TOPIC",
            help="CameraInfo of the colour camera (auto: the one beside it).",
        ),
    ] = None
    pose_topic: Annotated[
        str | None,
        _streams(
            "--pose-topic",
            metavar="TOPIC",
            help="An Odometry, PoseStamped, PoseWithCovarianceStamped or TransformStamped "
            "topic, or 'tf'.",
        ),
    ] = None
    world_frame: Annotated[
        str | None,
        _streams(
            "--world-frame",
            metavar="FRAME",
            help="World frame for tf (auto: map, else odom, else the tf root).",
        ),
    ] = None
    base_frame: Annotated[
        str | None,
        _streams(
            "--base-frame",
            metavar="FRAME",
            help="Frame the pose topic gives the pose of (a PoseStamped or PoseWithCovarianceStamped names none; Odometry its child frame), to find the camera's extrinsic in tf. Default: a localiser's PoseWithCovarianceStamped is the pose of the camera mount's root (base_link), a PoseStamped the camera's own.",
        ),
    ] = None
    extrinsic: Annotated[
        str | None,
        _streams(
            "--extrinsic",
            metavar="X,Y,Z,QX,QY,QZ,QW",
            help="Body -> camera optical frame (instead of tf).",
        ),
    ] = None
    intrinsics: Annotated[
        str | None,
        _streams(
            "--intrinsics",
            metavar="FX,FY,CX,CY",
            help="Camera intrinsics when the bag has no usable CameraInfo.",
        ),
    ] = None
    sync_tolerance_ms: Annotated[
        float | None,
        _streams(
            "--sync-tolerance-ms",
            metavar="MS",
            help="Max colour/depth stamp difference (default: 30).",
        ),
    ] = None
    depth_offset_ms: Annotated[
        float | None,
        _streams(
            "--depth-offset-ms",
            metavar="MS",
            help="Depth is stamped this much later than colour taken at the same time (a "
            "driver's latency; `info` shows the gap): paired on that (default: 0).",
        ),
    ] = None
    max_pose_gap_ms: Annotated[
        float | None,
        _streams(
            "--max-pose-gap-ms",
            metavar="MS",
            help="Max gap between the poses bracketing a frame (default: 250).",
        ),
    ] = None


@dataclass(frozen=True)
class DetectorFlags(OptionGroup):
    model: Annotated[
        str | None,  # text, not Path: Path("") is the current folder, and "" is a mistake
        _detector(
            "--model", "-m", metavar="MODEL.onnx", help="ONNX detector to run on the colour images."
        ),
    ] = None
    model_format: Annotated[
        str,
        _detector(
            "--model-format",
            metavar="FORMAT",
            help=f"Output layout of the model: {choices(MODEL_FORMATS)}.",
        ),
    ] = "auto"
    labels: Annotated[
        str | None,  # text, not Path: Path("") is the current folder, and "" is a mistake
        _detector(
            "--labels",
            metavar="FILE",
            help="Class names: one per line or JSON (else model metadata, else COCO-80).",
        ),
    ] = None
    score_threshold: Annotated[
        float | None,
        _detector(
            "--score-threshold", metavar="SCORE", help="Detector score threshold (default: 0.3)."
        ),
    ] = None
    nms_iou: Annotated[
        float | None,
        _detector("--nms-iou", metavar="IOU", help="Detector NMS IoU (default: 0.45)."),
    ] = None
    threads: Annotated[
        int | None,
        _detector(
            "--threads",
            metavar="N",
            help="onnxruntime intra-op threads (default: 1); spinning is off above 1.",
        ),
    ] = None

    def settings(self) -> dict:
        out = super().settings()
        # the default means "not given" (a config file's value stands); build_settings checks
        out["model_format"] = None if self.model_format == "auto" else self.model_format
        for key in ("model", "labels"):
            out[key] = None if out[key] is None else str(out[key])
        return out


@dataclass(frozen=True)
class RecordedFlags(OptionGroup):
    detections_topic: Annotated[
        str | None,
        _detector(
            "--detections-topic",
            metavar="TOPIC",
            help="vision_msgs/Detection2DArray topic recorded in the bag.",
        ),
    ] = None
    detections: Annotated[
        str | None,  # text, not Path: Path("") is the current folder, and "" is a mistake
        _detector(
            "--detections",
            metavar="FILE.jsonl",
            help="Detections JSON Lines file (from `objtrack detect`).",
        ),
    ] = None

    def settings(self) -> dict:
        out = super().settings()
        out["detections"] = None if self.detections is None else str(self.detections)
        return out


@dataclass(frozen=True)
class MapFlags(OptionGroup):
    preset: Annotated[
        str | None,
        _map(
            "--preset",
            metavar="NAME",
            help="robust (default: holds on real poses) or paper (exactly Choi et al.).",
        ),
    ] = None
    alpha: Annotated[
        float | None,
        _map("--alpha", metavar="A", help="Weight of the class probability in S_obj (paper: 0.4)."),
    ] = None
    dmin: Annotated[
        float | None,
        _map("--dmin", metavar="M", help="S_depth is 0 at this distance, metres (paper: 0.8)."),
    ] = None
    dmax: Annotated[
        float | None,
        _map("--dmax", metavar="M", help="S_depth is 1 at this distance, metres (paper: 3.0)."),
    ] = None
    depth_score: Annotated[
        str | None,
        _map(
            "--depth-score",
            metavar="NAME",
            help="clamp (paper) or plateau (falls again beyond dmax).",
        ),
    ] = None
    lift: Annotated[
        str | None,
        _map(
            "--lift",
            metavar="NAME",
            help=f"Depth of a box: {choices(LIFTS)} (paper: mean, robust: median-inner).",
        ),
    ] = None
    iou: Annotated[
        float | None,
        _map(
            "--iou",
            metavar="IOU",
            help="Association threshold (reproj-iou: 0.9, hybrid and geometric: 0.3, iou3d: 0.25).",
        ),
    ] = None
    k: Annotated[
        int | None,
        _map("--k", metavar="N", help="Nearest stored objects compared (paper: 3, robust: 8)."),
    ] = None
    association: Annotated[
        str | None,
        _map(
            "--association",
            metavar="NAME",
            help=f"{choices(ASSOCIATIONS)} (paper: reproj-iou, robust: geometric).",
        ),
    ] = None
    label_policy: Annotated[
        str | None,
        _map(
            "--label-policy",
            metavar="NAME",
            help=f"{choices(LABEL_POLICIES)} (paper: objectness, robust: vote).",
        ),
    ] = None
    gate: Annotated[
        float | None,
        _map(
            "--gate",
            metavar="M",
            help="3D gate of centroid/hybrid association, and the farthest a geometric one "
            "looks, metres (default: 0.5).",
        ),
    ] = None
    extent: Annotated[
        str | None,
        _map(
            "--extent",
            metavar="NAME",
            help=f"{choices(EXTENTS)}: an object's extent from its box's width and height "
            "(paper) or the 3D box of its depth points (robust).",
        ),
    ] = None
    up: Annotated[
        str | None,
        _map(
            "--up",
            metavar="AXIS",
            help="The world's up: auto (estimated from the first frames; run.json says how), "
            "x, -x, y, -y, z, -z, or ux,uy,uz.",
        ),
    ] = None
    min_detection_rate: Annotated[
        float | None,
        _map(
            "--min-detection-rate",
            metavar="R",
            help="Report objects detected in at least this share of the frames they were "
            "in view (paper: 0, robust: 0.2).",
        ),
    ] = None
    min_observations: Annotated[
        int | None,
        _map(
            "--min-observations",
            metavar="N",
            help="Report objects seen at least this often (paper: 1, robust: 3).",
        ),
    ] = None

    def settings(self) -> dict:
        out = super().settings()
        del out["preset"]  # build_settings takes it apart
        return out


@dataclass(frozen=True)
class ExecutorFlags(OptionGroup):
    """Where the bags run (objtrack_cli/executors.py): this machine's processes or Ray."""

    executor: Annotated[
        str,
        _execution(
            "--executor",
            metavar="NAME",
            help="local (default: --jobs processes here) or ray (one Ray task per bag).",
        ),
    ] = "local"
    ray_address: Annotated[
        str | None,
        _execution(
            "--ray-address",
            metavar="ADDRESS",
            help="Ray cluster to join, host:port or ray://host:10001 (default: RAY_ADDRESS, "
            "else a local Ray instance started for the command with --jobs CPUs).",
        ),
    ] = None
    ray_gpus_per_task: Annotated[
        float,
        _execution(
            "--ray-gpus-per-task",
            metavar="N",
            help="GPUs each task that runs --model asks Ray for (0.25: four share one GPU).",
        ),
    ] = 0.0

    def options(self, jobs: int | None, settings, debug: bool = False):
        """The executors.ExecutorOptions these flags, --jobs and a detector's --threads ask."""
        from objtrack_cli.executors import ExecutorOptions

        model = settings.detection.model is not None
        # a replay of recorded detections runs no network: it asks for no GPU (a config shared
        # by detect and replay runs was refused on a CPU cluster); with the local pool the
        # flag stays a mistake to say
        gpus = self.ray_gpus_per_task
        if not model and self.executor == "ray" and 0 <= gpus < float("inf"):  # a bad value
            gpus = 0.0  # is still refused
        return ExecutorOptions(
            kind=self.executor,
            jobs=jobs,
            address=self.ray_address,
            gpus_per_task=gpus,
            cpus_per_task=max(1, settings.detection.threads or 1) if model else 1,
            debug=debug,
        )


def path_or_url(value: str | None) -> Path | str | None:
    """A path argument that may also be a URL (s3://...), which Path would mangle; a file://
    URL is the local path it names."""
    from objtrack_cli.remote import is_url, plain

    return value if value is None or is_url(value) else Path(plain(value))


def paths_or_urls(values: list[str] | None) -> list[Path | str] | None:
    return None if values is None else [path_or_url(v) for v in values]


def settings_from(config: Path | None, preset: str | None, *groups: OptionGroup):
    """Preset < config file < the groups' flags."""
    from objtrack_cli.config import build_settings

    flags: dict = {}
    for group in groups:
        flags.update(group.settings())
    return build_settings(config, preset, **flags)


# ---------------------------------------------------------------- expansion
def _is_group(annotation) -> bool:
    return inspect.isclass(annotation) and issubclass(annotation, OptionGroup)


def expand_groups(fn: Callable) -> Callable:
    """`fn` with each OptionGroup parameter shown to Typer as the group's own options."""
    sig = inspect.signature(fn, eval_str=True)
    params, groups = [], {}
    for p in sig.parameters.values():
        if not _is_group(p.annotation):
            params.append(p.replace(kind=inspect.Parameter.KEYWORD_ONLY))
            continue
        hints = typing.get_type_hints(p.annotation, include_extras=True)
        groups[p.name] = p.annotation
        for f in dataclasses.fields(p.annotation):
            params.append(
                inspect.Parameter(
                    f.name,
                    inspect.Parameter.KEYWORD_ONLY,
                    default=f.default,
                    annotation=hints[f.name],
                )
            )
    names = [p.name for p in params]
    if len(set(names)) != len(names):
        raise TypeError(f"{fn.__name__}: two options share a name in {names}")

    @functools.wraps(fn)
    def call(**kwargs):
        for pname, cls in groups.items():
            kwargs[pname] = cls(**{f.name: kwargs.pop(f.name) for f in dataclasses.fields(cls)})
        return fn(**kwargs)

    call.__signature__ = sig.replace(parameters=params)
    del call.__wrapped__
    return call
