"""Run settings: a preset, then a TOML file, then flags (each overriding the one before)."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from objtrack_cli.core.params import MapParams, preset
from objtrack_cli.errors import ConfigError
from objtrack_cli.io.frames import StreamOptions

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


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
    try:
        text = p.read_text()
    except OSError as err:
        raise ConfigError(f"--config {p}: cannot read ({err.strerror})") from err
    except UnicodeDecodeError as err:
        raise ConfigError(f"--config {p}: not a text file ({err})") from err
    if p.suffix == ".json" or text.lstrip().startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ConfigError(f"--config {p}: invalid JSON ({err})") from err
        if not isinstance(data, dict):
            raise ConfigError(f"--config {p}: expected a JSON object of settings")
        if isinstance(data.get("parameters"), dict) and "summary" in data:  # a run.json
            data = data["parameters"]
        return _drop_nulls(data)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"--config {p}: invalid TOML ({err})") from err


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
        if key in _SECTIONS and isinstance(value, dict):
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
                raise ConfigError(f"--config {p}: unknown key '{key}'")
            out[section][key] = value
    return out


def _typed(cls, key: str, value, source: str):
    for f in fields(cls):
        if f.name == key:
            kind = str(f.type)
            try:
                if "tuple" in kind and value is not None:
                    if isinstance(value, str):
                        value = [float(v) for v in value.split(",")]
                    return tuple(float(v) for v in value)
                if kind.startswith("float") and value is not None:
                    if isinstance(value, bool):
                        raise TypeError
                    return float(value)
                if kind.startswith("int") and value is not None:
                    if isinstance(value, bool) or (
                        isinstance(value, float) and not value.is_integer()
                    ):
                        raise TypeError
                    return int(value)
                if kind.startswith("bool") and not isinstance(value, bool):
                    raise TypeError
                if kind.startswith("str") and value is not None and not isinstance(value, str):
                    raise TypeError
            except (TypeError, ValueError):
                raise ConfigError(f"{source}: '{key}' must be {kind}, got {value!r}") from None
            return value
    raise ConfigError(f"{source}: unknown key '{key}'")


def build_settings(
    config: str | Path | None = None, preset_name: str | None = None, **flags
) -> RunSettings:
    """Preset < config file < flags. Flags whose value is None are 'not given'."""
    file = load_toml(config) if config else _no_settings()
    name = preset_name or file["top"].get("preset") or "robust"
    params = preset(name)
    streams = StreamOptions()
    detection = DetectionOptions()
    src = f"--config {config}" if config else "flags"
    merged = {s: dict(file[s]) for s in _SECTIONS}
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
    changes = {k: _typed(MapParams, k, v, src) for k, v in merged["map"].items()}
    params = params.with_(**changes) if changes else params.validate()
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
        streams, **{k: _typed(StreamOptions, k, v, src) for k, v in merged["streams"].items()}
    )
    detection = replace(
        detection,
        **{k: _typed(DetectionOptions, k, v, src) for k, v in merged["detection"].items()},
    )
    if streams.sync_tolerance_ms <= 0 or streams.max_pose_gap_ms <= 0 or streams.pose_slack_ms < 0:
        raise ConfigError(
            "sync_tolerance_ms and max_pose_gap_ms must be positive, pose_slack_ms >= 0"
        )
    if detection.match_tolerance_ms < 0:
        raise ConfigError("match_tolerance_ms must be >= 0")
    if not 0 <= detection.score_threshold <= 1 or not 0 < detection.nms_iou <= 1:
        raise ConfigError("score_threshold must be in [0, 1] and nms_iou in (0, 1]")
    if detection.threads < 1:
        raise ConfigError("threads must be >= 1")
    if streams.intrinsics is not None and len(streams.intrinsics) != 4:
        raise ConfigError("intrinsics must be fx,fy,cx,cy")
    if streams.extrinsic is not None and len(streams.extrinsic) != 7:
        raise ConfigError("extrinsic must be x,y,z,qx,qy,qz,qw")
    given = [k for k in ("model", "detections_topic", "detections") if getattr(detection, k)]
    if len(given) > 1:
        raise ConfigError(
            f"give one detection source, not {' and '.join('--' + g.replace('_', '-') for g in given)}"
        )
    return RunSettings(name, params, streams, detection)
