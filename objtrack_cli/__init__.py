"""objtrack: which objects an RGB-D robot saw, where they are, and what they are.

    from objtrack_cli.core import ObjectMap, preset
    omap = ObjectMap(preset("paper"))
    observations, decisions = omap.observe(detections, depth_m, camera)

The command line (`objtrack run BAG`) wires a bag reader, a detector and this map.
"""

__version__ = "0.1.0"
