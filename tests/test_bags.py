"""Reading real and generated bags: every container, the known traps, synchronisation."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import FIXTURES, TUM_K, bag_path, need, tum_frames, write_tum_bag

from objtrack_cli.core.poses import make_transform
from objtrack_cli.errors import BagError, StreamError
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.frames import FrameSource
from objtrack_cli.io.images import decode_color, decode_depth, image_kind
from objtrack_cli.io.streams import StreamOptions


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros2-db3", "ros1"])
def test_tum_frames_come_back_exactly(tmp_path, fmt):
    import cv2

    src = tum_frames(8)
    bag = write_tum_bag(bag_path(tmp_path, fmt), fmt, limit=8)
    with Bag(bag) as b:
        fs = FrameSource(b)
        frames = list(fs)
    assert len(frames) == 8 and not fs.drops
    for f, (stamp, jpeg, depth, t, q) in zip(frames, src, strict=True):
        assert f.stamp_ns == stamp
        want = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert np.array_equal(f.bgr, want)
        assert np.array_equal(
            np.nan_to_num(f.depth), np.nan_to_num(np.where(depth > 0, depth, np.nan))
        )
        assert np.allclose(
            f.T_world_cam, make_transform(t, np.array(q) / np.linalg.norm(q)), atol=1e-9
        )
        assert np.array_equal(f.K, TUM_K)


def test_bare_db3_and_bare_mcap_files(tmp_path):
    ros2 = write_tum_bag(tmp_path / "r2", "ros2-db3", limit=4, pose="pose")
    bare = tmp_path / "bare.db3"
    shutil.copy(next(ros2.glob("*.db3")), bare)
    mc = write_tum_bag(tmp_path / "m2", "ros2-mcap", limit=4)
    for path in (bare, next(mc.glob("*.mcap"))):
        with Bag(path) as b:
            assert len(list(FrameSource(b))) == 4


def test_plain_mcap_from_mcap_ros2_writer(tmp_path):
    """An MCAP written by mcap-ros2-support, not marked as a rosbag2: decoded from its own schemas."""
    from mcap_ros2.writer import Writer as Ros2Writer

    path = tmp_path / "plain.mcap"
    schema_text = "std_msgs/Header header\ngeometry_msgs/Pose pose\n================================================================================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n================================================================================\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n================================================================================\nMSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n================================================================================\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n================================================================================\nMSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
    with path.open("wb") as f:
        w = Ros2Writer(f)
        schema = w.register_msgdef("geometry_msgs/msg/PoseStamped", schema_text)
        for i in range(5):
            msg = {
                "header": {"stamp": {"sec": 10 + i, "nanosec": 5}, "frame_id": "map"},
                "pose": {
                    "position": {"x": 0.1 * i, "y": 2.0, "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                },
            }
            w.write_message(
                "robot_pose", schema, msg, log_time=(10 + i) * 10**9, publish_time=(10 + i) * 10**9
            )
        w.finish()
    with Bag(path) as b:
        assert b.kind == "mcap" and b.topics["robot_pose"].decodable
        msgs = [b.decode(r.topic, r.data) for r in b.messages(["/robot_pose"])]
    assert [m.pose.position.x for m in msgs] == pytest.approx([0.1 * i for i in range(5)], abs=1e-9)
    assert msgs[2].header.stamp.sec == 12


def test_spot_depth_raw_png_and_compressed_depth_agree():
    out = {}
    for name in ("raw", "compressed", "compressedDepth"):
        with Bag(need(FIXTURES / "spot_ctu" / f"{name}.bag")) as b:
            topic = next(t for t in b.topics if "depth" in t)
            msg = b.decode(topic, next(iter(b.messages([topic]))).data)
            out[name] = np.nan_to_num(decode_depth(b.topics[topic].msgtype, msg)) * 1000
    assert np.array_equal(out["raw"], out["compressed"]) and np.array_equal(
        out["raw"], out["compressedDepth"]
    )
    assert out["raw"].max() > 1000


def test_spot_colour_and_qoi_is_named():
    with Bag(need(FIXTURES / "spot_ctu" / "compressed.bag")) as b:
        t = "/spot/camera/hand_color/image/compressed"
        msg = b.decode(t, next(iter(b.messages([t]))).data)
        assert decode_color(b.topics[t].msgtype, msg).shape == (480, 640, 3)
    with Bag(need(FIXTURES / "spot_ctu" / "qoi_compressed.bag")) as b:
        t = next(iter(b.topics))
        msg = b.decode(t, next(iter(b.messages([t]))).data)
        assert image_kind(b.topics[t].msgtype, msg).startswith("unsupported:qoi")
        with pytest.raises(StreamError, match="qoi"):
            FrameSource(b)


@pytest.mark.parametrize("name", ["tf_example.bag", "tf_example"])
def test_evo_tf_resolves_odom_to_base_link(name):
    from objtrack_cli.io.streams import read_tf

    with Bag(need(FIXTURES / "evo" / name)) as b:
        tree = read_tf(b)
        stamps = np.linspace(b.start_ns + 1e9, b.end_ns - 1e9, 20).astype(np.int64)
        T, code = tree.lookup("odom", "base_link", stamps, int(0.5e9), int(0.05e9))
    assert (code == 0).all()
    assert np.linalg.norm(T[-1, :3, 3] - T[0, :3, 3]) > 0.1  # the robot moved
    assert np.allclose(np.linalg.det(T[:, :3, :3]), 1)


def test_nav2_mcap_yields_odometry():
    from objtrack_cli.io.streams import pose_of

    with Bag(need(FIXTURES / "evo" / "nav2_turtlebot.mcap")) as b:
        assert b.topics["/odom"].count == 2639
        poses = [
            pose_of("nav_msgs/msg/Odometry", b.decode("/odom", r.data))
            for r in b.messages(["/odom"])
        ]
    assert poses[0][0] == "odom" and poses[0][1] and len(poses) == 2639


def test_slashless_posestamped_topic_is_a_pose_source(tmp_path):
    with Bag(need(FIXTURES / "evo" / "ROS_example.bag")) as b:
        assert b.resolve("/groundtruth") == "groundtruth"
    # The same topic name in a bag with images: used as the pose source by flag, slash or not.
    bag = write_tum_bag(tmp_path / "p.bag", "ros1", limit=3, pose="pose")
    with Bag(bag) as b:
        fs = FrameSource(b, StreamOptions(pose_topic="/camera_pose"))
        assert fs.streams.pose == "camera_pose" and len(list(fs)) == 3


def test_sync_drops_are_counted_with_reasons(tmp_path):
    bag = write_tum_bag(tmp_path / "late", "ros2-mcap", limit=6, depth_offset_ns=80_000_000)
    with Bag(bag) as b:
        fs = FrameSource(b)
        assert len(fs) == 0 and fs.drops["no depth within 30 ms"] == 6
        fs = FrameSource(b, StreamOptions(sync_tolerance_ms=100))
        assert len(list(fs)) == 6


def test_frames_do_not_decode_rgb_unless_asked(tmp_path):
    bag = write_tum_bag(tmp_path / "lazy", "ros2-mcap", limit=2)
    with Bag(bag) as b:
        frames = list(FrameSource(b))
    assert callable(frames[0]._bgr) and frames[0].depth.dtype == np.float32


def test_info_json(tmp_path):
    from typer.testing import CliRunner

    from objtrack_cli.cli import app

    bag = write_tum_bag(tmp_path / "i", "ros2-mcap", limit=3)
    res = CliRunner().invoke(app, ["info", str(bag), "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["objtrack"]["frames"] == 3 and data["objtrack"]["streams"]["pose"] == "tf"


def test_not_a_bag_errors():
    with pytest.raises(BagError, match="no such file"):
        Bag("/nonexistent/x.bag")
