"""Pure numpy core: geometry, objectness, map maintenance. No I/O, no rosbags/onnx.

Two library calls where numpy has none: scipy's Hungarian assignment (evaluation) and
OpenCV's connected components (core/surface.py: 3.5x scipy.ndimage's labelling per box,
and 0.3 s less import), each imported on first use.

from objtrack_cli.core import ObjectMap, Observation, preset
omap = ObjectMap(preset("paper"))
decisions = omap.update(observations, camera)

The names below load on first use (PEP 562): `objtrack --help` and `objtrack info` read the
parameter registries in core/params.py without importing the map and its geometry.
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
