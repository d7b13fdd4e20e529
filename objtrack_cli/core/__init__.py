"""Pure numpy/scipy core: geometry, objectness, map maintenance. No I/O, no rosbags/cv2/onnx.

from objtrack_cli.core import ObjectMap, Observation, preset
omap = ObjectMap(preset("paper"))
decisions = omap.update(observations, camera)
"""

from objtrack_cli.core.objmap import ObjectMap
from objtrack_cli.core.params import PRESETS, MapParams, preset
from objtrack_cli.core.types import Camera, Decision, Detection, MapObject, Observation

__all__ = [
    "PRESETS",
    "Camera",
    "Decision",
    "Detection",
    "MapObject",
    "MapParams",
    "ObjectMap",
    "Observation",
    "preset",
]
