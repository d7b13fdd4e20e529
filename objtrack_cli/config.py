"""Run settings: a preset, then a TOML file, then flags (each overriding the one before)."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from objtrack_cli.core.params import MapParams, preset
from objtrack_cli.errors import ConfigError
from objtrack_cli.io.streams import StreamOptions
from objtrack_cli.numbers import INT64_MAX, BadNumber, number, numbers

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


# The detector output layouts (io/detectors.py reads each); auto reads the graph.
MODEL_FORMATS = ("auto", "yolox", "ultralytics", "yolov5", "rcnn", "picodet")


@dataclass(frozen=True)
class DetectionOptions:
    model: str | None = None
    model_format: str = "auto"
    labels: str | None = None
    score_threshold: float = 0.3
    nms_iou: float = 0.45
    threads: int = 1
    detections_topic: str | None = None
    detections: str | None = None  # JSON Lines file
    match_tolerance_ms: float = 25.0  # recorded detections: nearest stamp within this of the frame


@dataclass(frozen=True)
class RunSettings:
    preset: str = "robust"
    params: MapParams = field(default_factory=preset)
    streams: StreamOptions = field(default_factory=StreamOptions)
    detection: DetectionOptions = field(default_factory=DetectionOptions)

    def to_dict(self) -> dict:
        def plain(obj):
            return {f.name: getattr(obj, f.name) for f in fields(obj)}

        return {
            "preset": self.preset,
            "map": self.params.to_dict(),
            "streams": plain(self.streams),
            "detection": plain(self.detection),
        }


_SECTIONS = {"map": MapParams, "streams": StreamOptions, "detection": DetectionOptions}


def _no_settings() -> dict[str, dict]:
    return {"top": {}, **{name: {} for name in _SECTIONS}}


def _section_of(key: str) -> str | None:
    for name, cls in _SECTIONS.items():
        if key in {f.name for f in fields(cls)}:
            return name
    return None


# Written into run.json beside the settings (what a None setting resolved to), not a setting.
DERIVED = {"map": {"iou_effective"}}
SOURCES = ("model", "detections_topic", "detections")  # one detection source at a time


def _read(p: Path) -> dict:
    """A TOML file, or JSON: the run.json of an earlier run (its parameters) or the same
    tables as JSON (null: not set)."""
    from objtrack_cli.io.labels import read_text

    text = read_text(p, "--config")  # UTF-8 with or without a byte order mark, or UTF-16
    if p.suffix == ".json" or text.lstrip().startswith("{"):
        try:
            data = json.loads(text)
        except (ValueError, RecursionError) as err:  # ValueError: a 5000-digit number too
            raise ConfigError(f"--config {p}: invalid JSON ({err})") from err
        if not isinstance(data, dict):
            raise ConfigError(f"--config {p}: expected a JSON object of settings")
        if isinstance(data.get("parameters"), dict) and "summary" in data:  # a run.json
            data = data["parameters"]
        return _drop_nulls(data)
    try:
        return tomllib.loads(text)
    except (ValueError, RecursionError) as err:  # TOMLDecodeError, a 5000-digit number, nesting
        why = "nested too deep" if isinstance(err, RecursionError) else err
        raise ConfigError(f"--config {p}: invalid TOML ({why})") from err


def _drop_nulls(data: dict) -> dict:
    return {
        k: _drop_nulls(v) if isinstance(v, dict) else v for k, v in data.items() if v is not None
    }


def load_toml(path: str | Path) -> dict[str, dict]:
    """Keys may sit at top level or in [map], [streams], [detection] tables (TOML or JSON)."""
    p = Path(path)
    data = _read(p)
    out = _no_settings()
    out["derived"] = {}
    for key, value in data.items():
        if key in _SECTIONS and not isinstance(value, dict):
            raise ConfigError(
                f"--config {p}: '{key}' must be a table of settings ([{key}]), got {value!r}"[:300]
            )
        if key in _SECTIONS:
            valid = {f.name for f in fields(_SECTIONS[key])}
            for k, v in value.items():
                if k in DERIVED.get(key, ()):
                    out["derived"][f"{key}.{k}"] = v
                    continue
                if k not in valid:
                    raise ConfigError(f"--config {p}: unknown key '{key}.{k}'")
                out[key][k] = v
        elif key == "preset":
            out["top"]["preset"] = value
        else:
            section = _section_of(key)
            if section is None:
                if key.replace("-", "_") in COMMAND_LINE_ONLY:
                    raise ConfigError(
                        f"--config {p}: '{key}' is a command-line flag only (--{key.replace('_', '-')}); "
                        "a config file holds the map, stream and detection settings"
                    )
                raise ConfigError(f"--config {p}: unknown key '{key}'")
            out[section][key] = value
    return out


# What a config file does not hold: how and where a command runs, not what it computes.
COMMAND_LINE_ONLY = frozenset(
    (
        "jobs", "executor", "strict", "no_plot", "with_images", "out", "output", "format",
        "force", "quiet", "json", "ray_address", "debug",
    )
)  # fmt: skip

# Ranges of the stream and detection settings, checked where a value enters (the map's are
# MapParams.validate's). Tolerances are milliseconds that must fit int64 nanoseconds.
_LIMITS: dict[str, dict] = {
    "sync_tolerance_ms": {"above": 0.0, "at_most": INT64_MAX / 1e6},
    "depth_offset_ms": {"at_least": -3.6e6, "at_most": 3.6e6},  # within an hour
    "max_pose_gap_ms": {"above": 0.0, "at_most": INT64_MAX / 1e6},
    "pose_slack_ms": {"at_least": 0.0, "at_most": INT64_MAX / 1e6},
    "match_tolerance_ms": {"at_least": 0.0, "at_most": INT64_MAX / 1e6},
    "score_threshold": {"at_least": 0.0, "at_most": 1.0},
    "nms_iou": {"above": 0.0, "at_most": 1.0},
    "threads": {"at_least": 1, "at_most": 1024},
}


def _typed(cls, key: str, value, source: str, flag: bool = False):
    """A setting's value as its field's type, its numbers checked by objtrack_cli.numbers.
    `flag`: `source` is the flag itself, whose value may be text ('fx,fy,cx,cy')."""
    for f in fields(cls):
        if f.name == key:
            kind = str(f.type)
            what = source if flag else f"{source}: '{key}'"
            if value is None:
                if "None" in kind:
                    return None
                raise ConfigError(f"{what} must be {kind}, got null")
            try:
                if kind.startswith("tuple"):
                    return _vector(key, value, what)
                if kind.startswith(("float", "int")):
                    return number(
                        value, what, integer=kind.startswith("int"), **_LIMITS.get(key, {})
                    )
                if kind.startswith("bool") and not isinstance(value, bool):
                    raise BadNumber(f"{what} must be true or false, got {value!r}")
                if kind.startswith("str") and not isinstance(value, str):
                    raise BadNumber(f"{what} must be text, got {value!r}")
                if kind.startswith("str") and not value.strip():
                    # "" is no topic, file or frame: a path of "" is the current folder, a
                    # topic of "" silently meant "choose one", neither what was asked
                    raise BadNumber(f"{what} is empty: give a value or leave it out")
            except BadNumber as err:
                raise ConfigError(str(err)) from None
            return value
    raise ConfigError(f"{source}: unknown key '{key}'")


def _vector(key: str, value, what: str) -> tuple[float, ...]:
    """intrinsics fx,fy,cx,cy (focal lengths positive) or extrinsic x,y,z,qx,qy,qz,qw (a
    quaternion that is not zero); a flag's text 'a,b,c' or a list."""
    if key == "intrinsics":
        from objtrack_cli.io.streams import MAX_CENTRE_OFF, MAX_FOCAL_PX, MIN_FOCAL_PX

        fx, fy, cx, cy = numbers(value, 4, f"{what} (fx,fy,cx,cy)", text=True)
        for name, v in (("fx", fx), ("fy", fy)):  # in pixels, as a CameraInfo's K
            number(v, f"{what}: {name} (pixels)", at_least=MIN_FOCAL_PX, at_most=MAX_FOCAL_PX)
        for name, v, f in (("cx", cx, fx), ("cy", cy, fy)):
            number(abs(v) / f, f"{what}: {name} / f{name[1]}", at_most=MAX_CENTRE_OFF)
        return (fx, fy, cx, cy)
    if key == "extrinsic":
        v = numbers(value, 7, f"{what} (x,y,z,qx,qy,qz,qw)", text=True)
        if math.hypot(*v[3:]) < 1e-9:
            raise BadNumber(
                f"{what}: the quaternion {v[3:]} is zero and describes no rotation; "
                "the identity is 0,0,0,1"
            )
        return v
    return numbers(value, None, what, text=True)


def build_settings(
    config: str | Path | None = None, preset_name: str | None = None, **flags
) -> RunSettings:
    """Preset < config file < flags. Flags whose value is None are 'not given'."""
    file = load_toml(config) if config else _no_settings()
    src = f"--config {config}" if config else "flags"
    name = preset_name if preset_name is not None else file["top"].get("preset", "robust")
    if not isinstance(name, str):
        raise ConfigError(f"{src}: 'preset' must be text (robust or paper), got {name!r}")
    try:
        params = preset(name)
    except ConfigError as err:  # the file's preset is named with the file (a flag is itself)
        raise (ConfigError(f"{src}: {err}") if preset_name is None and config else err) from None
    streams = StreamOptions()
    detection = DetectionOptions()
    merged = {s: dict(file[s]) for s in _SECTIONS}
    given_as_flag: set[str] = set()
    if any(
        flags.get(k) is not None for k in SOURCES
    ):  # a source given as a flag replaces the file's
        for k in SOURCES:
            merged["detection"].pop(k, None)
    for key, value in flags.items():
        if value is None:
            continue
        section = _section_of(key)
        if section is None:
            raise ConfigError(f"unknown setting '{key}'")
        merged[section][key] = value
        given_as_flag.add(key)

    def typed(cls, key: str, value):
        # A flag is named as typed (--sync-tolerance-ms), a file's key with the file.
        if key in given_as_flag:
            return _typed(cls, key, value, "--" + key.replace("_", "-"), flag=True)
        return _typed(cls, key, value, src)

    changes = {k: typed(MapParams, k, v) for k, v in merged["map"].items()}
    try:
        params = params.with_(**changes) if changes else params.validate()
    except ConfigError as err:  # a value the file gave is named with the file
        if config and err.key in file["map"] and err.key not in given_as_flag:
            raise ConfigError(f"{src}: {err}") from None
        raise
    derived = file["derived"].get("map.iou_effective") if "derived" in file else None
    if derived is not None:  # it must agree with the file's own settings (flags may differ)
        own = {k: _typed(MapParams, k, v, src) for k, v in file["map"].items()}
        expected = preset(name).with_(**own).iou_threshold
        if derived != expected:
            raise ConfigError(
                f"{src}: 'map.iou_effective' is {derived} but the file's settings give "
                f"{expected}; it follows from 'iou' and 'association': set 'iou' instead"
            )
    streams = replace(
        streams, **{k: typed(StreamOptions, k, v) for k, v in merged["streams"].items()}
    )
    detection = replace(
        detection,
        **{k: typed(DetectionOptions, k, v) for k, v in merged["detection"].items()},
    )
    if detection.model_format not in MODEL_FORMATS:
        where = (
            "--model-format"
            if "model_format" in given_as_flag or not config
            else f"{src}: 'model_format'"
        )
        raise ConfigError(
            f"{where} must be one of {', '.join(MODEL_FORMATS)}; got {detection.model_format!r}"
        )
    if streams.intrinsics is not None and streams.camera_info_topic:
        raise ConfigError(
            "give --intrinsics or --camera-info-topic, not both: the intrinsics would replace "
            "the topic's K while run.json names the topic"
        )
    given = [k for k in ("model", "detections_topic", "detections") if getattr(detection, k)]
    if len(given) > 1:
        raise ConfigError(
            f"give one detection source, not {' and '.join('--' + g.replace('_', '-') for g in given)}"
        )
    return RunSettings(name, params, streams, detection)
