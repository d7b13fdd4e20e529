"""Pure numpy/scipy core: geometry, objectness, map maintenance. No I/O, no rosbags/cv2/onnx.

from objtrack_cli.core import ObjectMap, Observation, preset
omap = ObjectMap(preset("paper"))
decisions = omap.update(observations, camera)

The names below load on first use (PEP 562): `objtrack --help` and `objtrack info` read the
parameter registries in core/params.py without paying for scipy, which the map needs.
"""

from __future__ import annotations

from importlib import import_module

_EXPORTS = {
    "ObjectMap": "objtrack_cli.core.objmap",
    "PRESETS": "objtrack_cli.core.params",
    "MapParams": "objtrack_cli.core.params",
    "preset": "objtrack_cli.core.params",
    "Camera": "objtrack_cli.core.types",
    "Decision": "objtrack_cli.core.types",
    "Detection": "objtrack_cli.core.types",
    "MapObject": "objtrack_cli.core.types",
    "Observation": "objtrack_cli.core.types",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'objtrack_cli.core' has no attribute {name!r}")
