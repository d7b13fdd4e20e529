"""A bag whose depth is registered to colour, rewritten as a separate depth camera records it.

Kinect and RealSense drivers publish, by default, depth from the depth camera itself: its own
intrinsics in a CameraInfo beside the depth topic, its own optical frame, and a few
centimetres of extrinsic to the colour camera in /tf_static. This builds such a bag from one
with registered depth (a rendered one, or the TUM sequence) so that registration can be
tested and measured on it: every message is copied unchanged except the depth images, which
are forward-projected into the depth camera (`register_depth`, the exact method).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from objtrack_cli.core.poses import invert, matrix_to_quat
from objtrack_cli.core.registration import register_depth
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.bagwriter import BagWriter
from objtrack_cli.io.images import decode_depth
from objtrack_cli.io.streams import INFO_TYPE, intrinsics_of

DEPTH_FRAME = "camera_depth_optical_frame"


def _kinect_extrinsic() -> np.ndarray:
    """Depth camera 2.5 cm to the colour camera's left, 2 mm up, turned by about half a degree."""
    a, b = np.radians(0.4), np.radians(-0.3)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    T = np.eye(4)
    T[:3, :3] = Ry @ Rx
    T[:3, 3] = (-0.025, -0.002, 0.001)
    return T


@dataclass(frozen=True)
class DepthCamera:
    """Intrinsics and size of the depth camera; `T_color_depth` maps its points into the
    colour camera frame (the /tf_static transform colour frame -> depth frame)."""

    K: np.ndarray = field(
        default_factory=lambda: np.array([[570.3, 0, 314.5], [0, 570.3, 235.5], [0, 0, 1.0]])
    )
    width: int = 640
    height: int = 480
    T_color_depth: np.ndarray = field(default_factory=_kinect_extrinsic)


def with_depth_camera(src: Path, out: Path, camera: DepthCamera | None = None) -> Path:
    """Copy ROS2 bag `src` to `out` (ROS2 MCAP) with its depth seen by `camera`."""
    camera = camera or DepthCamera()
    T_d_c = invert(camera.T_color_depth)
    with Bag(src) as bag:
        depth_topic = next(
            t for t in bag.topics if "depth" in t and "Image" in bag.topics[t].msgtype
        )
        info_topic = depth_topic.rsplit("/", 1)[0] + "/camera_info"
        colour_infos = bag.topics_of(INFO_TYPE)
        first = next(iter(bag.messages(colour_infos[:1])))
        Kc, _, _, _, colour_frame = intrinsics_of(bag.decode(first.topic, first.data))
        with BagWriter(out, "ros2-mcap") as wr:
            for t, info in sorted(bag.topics.items()):
                wr.add(t, info.msgtype)
            wr.add(info_topic, INFO_TYPE)
            wr.add("/tf_static", "tf2_msgs/msg/TFMessage")
            T = camera.T_color_depth
            q = matrix_to_quat(T[:3, :3])
            start = bag.start_ns
            wr.write(
                "/tf_static",
                start,
                wr.tf([wr.transform(start, colour_frame, DEPTH_FRAME, T[:3, 3], q)]),
            )
            for raw in bag.messages(list(bag.topics)):
                if raw.topic != depth_topic:
                    wr.write_raw(raw.topic, raw.log_ns, raw.data)
                    continue
                msg = bag.decode(raw.topic, raw.data)
                depth = decode_depth(bag.topics[raw.topic].msgtype, msg)
                seen = register_depth(depth, Kc, camera.K, T_d_c, (camera.height, camera.width))
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                if msg.encoding.lower() == "32fc1":
                    img, enc = seen, "32FC1"
                else:
                    mm = np.nan_to_num(np.round(seen * 1000), nan=0).clip(0, 65535)
                    img, enc = mm.astype(np.uint16), "16UC1"
                wr.write(raw.topic, raw.log_ns, wr.image(stamp, DEPTH_FRAME, img, enc))
                wr.write(
                    info_topic,
                    raw.log_ns,
                    wr.camera_info(stamp, DEPTH_FRAME, camera.K, camera.width, camera.height),
                )
    return out
