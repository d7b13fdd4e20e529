"""Write RGB-D robot bags with rosbags' writers: ROS1 .bag, ROS2 sqlite3 or ROS2 MCAP.

Used by `objtrack simulate` and by the tests that build bags from real data.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from objtrack_cli.errors import OutputError
from objtrack_cli.io.bags import default_typestore
from objtrack_cli.io.labels import COCO80

FORMATS = ("ros2-mcap", "ros2-db3", "ros1")


class BagWriter:
    """Context manager: `add` a topic once, then `write(topic, stamp_ns, msg)`."""

    def __init__(self, path: str | Path, fmt: str = "ros2-mcap", *, compress: bool = False) -> None:
        if fmt not in FORMATS:
            raise OutputError(f"unknown bag format {fmt!r}; choose one of {', '.join(FORMATS)}")
        self.path = Path(path)
        self.fmt = fmt
        self.ros1 = fmt == "ros1"
        self.store = default_typestore(self.ros1)
        self.T = self.store.types
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self._w = Writer(self.path)
            if compress:
                self._w.set_compression(Writer.CompressionFormat.LZ4)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer
            from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

            plugin = StoragePlugin.MCAP if fmt == "ros2-mcap" else StoragePlugin.SQLITE3
            self._w = Writer(self.path, version=9, storage_plugin=plugin)
            if compress:
                self._w.set_compression(
                    CompressionMode.STORAGE if fmt == "ros2-mcap" else CompressionMode.MESSAGE,
                    CompressionFormat.ZSTD,
                )
        self._conns = {}

    def __enter__(self) -> BagWriter:
        self._w.open()
        return self

    def __exit__(self, *exc) -> None:
        self._w.close()

    def add(self, topic: str, msgtype: str) -> None:
        if topic not in self._conns:
            self._conns[topic] = self._w.add_connection(topic, msgtype, typestore=self.store)

    def write(self, topic: str, stamp_ns: int, msg) -> None:
        conn = self._conns[topic]
        if self.ros1:
            data = self.store.serialize_ros1(msg, conn.msgtype)
        else:
            data = self.store.serialize_cdr(msg, conn.msgtype)
        self._w.write(conn, int(stamp_ns), data)

    def write_raw(self, topic: str, stamp_ns: int, data: bytes | memoryview) -> None:
        """Already serialised bytes (copying a message from a bag of the same format)."""
        self._w.write(self._conns[topic], int(stamp_ns), bytes(data))

    # ------------------------------------------------------------ message builders
    def header(self, stamp_ns: int, frame_id: str):
        T = self.T
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        if self.ros1:
            return T["std_msgs/msg/Header"](
                seq=0,
                stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                frame_id=frame_id,
            )
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
        )

    def image(self, stamp_ns: int, frame_id: str, array: np.ndarray, encoding: str):
        h, w = array.shape[:2]
        data = np.ascontiguousarray(array).view(np.uint8).reshape(-1)
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(stamp_ns, frame_id),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=data.size // h,
            data=data,
        )

    def compressed(
        self, stamp_ns: int, frame_id: str, array: np.ndarray, fmt: str, quality: int = 90
    ):
        """JPEG ('rgb8; jpeg compressed bgr8') for colour, PNG ('16UC1; png compressed') for depth."""
        if "jpeg" in fmt:
            ok, buf = cv2.imencode(".jpg", array, [cv2.IMWRITE_JPEG_QUALITY, quality])
        else:
            ok, buf = cv2.imencode(".png", array)
        if not ok:
            raise OutputError(f"cannot encode image as {fmt}")
        return self.T["sensor_msgs/msg/CompressedImage"](
            header=self.header(stamp_ns, frame_id), format=fmt, data=buf.reshape(-1)
        )

    def camera_info(self, stamp_ns: int, frame_id: str, K: np.ndarray, width: int, height: int):
        T = self.T
        P = np.zeros(12)
        P[:3] = K[0]
        P[4:7] = K[1]
        P[8:11] = K[2]
        roi = T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        fields = dict(
            header=self.header(stamp_ns, frame_id),
            height=height,
            width=width,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        mats = dict(d=np.zeros(5), k=np.asarray(K, float).reshape(-1), r=np.eye(3).reshape(-1), p=P)
        if self.ros1:
            mats = {key.upper(): v for key, v in mats.items()}
        return T["sensor_msgs/msg/CameraInfo"](**fields, **mats)

    def _pose(self, t, q):
        T = self.T
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
            ),
        )

    def odometry(self, stamp_ns: int, frame_id: str, child: str, t, q):
        T = self.T
        zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        return T["nav_msgs/msg/Odometry"](
            header=self.header(stamp_ns, frame_id),
            child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=self._pose(t, q), covariance=np.zeros(36)
            ),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
                covariance=np.zeros(36),
            ),
        )

    def pose_stamped(self, stamp_ns: int, frame_id: str, t, q):
        return self.T["geometry_msgs/msg/PoseStamped"](
            header=self.header(stamp_ns, frame_id), pose=self._pose(t, q)
        )

    def transform(self, stamp_ns: int, parent: str, child: str, t, q):
        T = self.T
        return T["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp_ns, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](
                    x=float(t[0]), y=float(t[1]), z=float(t[2])
                ),
                rotation=T["geometry_msgs/msg/Quaternion"](
                    x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
                ),
            ),
        )

    def tf(self, transforms: list):
        return self.T["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def detections(
        self, stamp_ns: int, frame_id: str, dets: list[tuple], names: Sequence[str] = COCO80
    ):
        """vision_msgs/Detection2DArray from (x1, y1, x2, y2, class_id_or_name, score) tuples.

        ROS 2 carries the class as a string; ROS1's hypothesis id is an integer, so a class
        name is written as its index in `names` (COCO-80 by default, as readers assume)."""
        T = self.T
        out = []
        cov = np.zeros(36)
        for x1, y1, x2, y2, cls, score in dets:
            pose = T["geometry_msgs/msg/PoseWithCovariance"](
                pose=self._pose((0, 0, 0), (0, 0, 0, 1)), covariance=cov
            )
            cx, cy, sx, sy = (x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1
            if self.ros1:
                hyp = T["vision_msgs/msg/ObjectHypothesisWithPose"](
                    id=_class_id(cls, names), score=float(score), pose=pose
                )
                center = T["geometry_msgs/msg/Pose2D"](x=float(cx), y=float(cy), theta=0.0)
                img = T["sensor_msgs/msg/Image"](
                    header=self.header(stamp_ns, frame_id),
                    height=0,
                    width=0,
                    encoding="",
                    is_bigendian=0,
                    step=0,
                    data=np.zeros(0, np.uint8),
                )
                det = T["vision_msgs/msg/Detection2D"](
                    header=self.header(stamp_ns, frame_id),
                    results=[hyp],
                    bbox=T["vision_msgs/msg/BoundingBox2D"](
                        center=center, size_x=float(sx), size_y=float(sy)
                    ),
                    source_img=img,
                )
            else:
                hyp = T["vision_msgs/msg/ObjectHypothesisWithPose"](
                    hypothesis=T["vision_msgs/msg/ObjectHypothesis"](
                        class_id=str(cls), score=float(score)
                    ),
                    pose=pose,
                )
                center = T["vision_msgs/msg/Pose2D"](
                    position=T["vision_msgs/msg/Point2D"](x=float(cx), y=float(cy)), theta=0.0
                )
                det = T["vision_msgs/msg/Detection2D"](
                    header=self.header(stamp_ns, frame_id),
                    results=[hyp],
                    bbox=T["vision_msgs/msg/BoundingBox2D"](
                        center=center, size_x=float(sx), size_y=float(sy)
                    ),
                    id="",
                )
            out.append(det)
        return T["vision_msgs/msg/Detection2DArray"](
            header=self.header(stamp_ns, frame_id), detections=out
        )

    def string(self, text: str):
        return self.T["std_msgs/msg/String"](data=text)


def _class_id(cls: int | str, names: Sequence[str]) -> int:
    if isinstance(cls, (int, np.integer)) or str(cls).lstrip("-").isdigit():
        return int(cls)
    try:
        return list(names).index(cls)
    except ValueError:
        raise OutputError(
            f"class {cls!r} has no id among the {len(names)} class names; a ROS1 detection "
            "needs an integer id"
        ) from None
