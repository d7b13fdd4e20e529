"""Camera calibration and mounting as real drivers record them: rectified topics (P, not K),
RealSense's depth topic names, a depth CameraInfo of another resolution, the depth camera's
own distortion, pose topics without a child frame, and a moving camera mount."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from objtrack_cli.core.types import Detection
from objtrack_cli.errors import StreamError
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.bagwriter import BagWriter
from objtrack_cli.io.frames import FrameSource
from objtrack_cli.io.streams import StreamOptions

W, H = 64, 48
K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
T0 = 10**18
DT = 33_333_333
OPTICAL = (-0.5, 0.5, -0.5, 0.5)  # camera_link (x forward) -> optical frame (z forward)


def camera_info(
    w: BagWriter, stamp: int, frame: str, K=K, size=(W, H), D=None, P=None, roi=None, binning=1
):
    msg = w.camera_info(stamp, frame, K, *size)
    if roi is not None:
        msg.roi.x_offset, msg.roi.y_offset, msg.roi.width, msg.roi.height = roi
    msg.binning_x = msg.binning_y = binning
    if D is not None:
        msg.d, msg.distortion_model = np.asarray(D, float), "plumb_bob"
    if P is not None:
        msg.p = np.asarray(P, float).reshape(-1)
    return msg


def rgbd_bag(
    path: Path,
    rgb="/camera/color/image_raw",
    depth="/camera/depth/image_raw",
    rgb_frame="cam",
    depth_frame="cam",
    rgb_info: dict | None = None,
    depth_info: dict | None = None,
    mounts=(),
    odom_child="cam",
    n=6,
    extra=None,
    dt=DT,
    no_depth=(),
    depth_lag=0,
    depth_pixels=(np.uint16, 2000, "16UC1"),  # dtype, value, encoding
    colour_info=True,
) -> Path:
    """A tiny ROS 2 MCAP bag: colour, 16UC1 depth at 2 m, the colour CameraInfo beside the
    colour topic (and a depth one beside the depth topic when `depth_info` is given), /odom,
    and `mounts` (parent, child, xyz, xyzw) in /tf_static."""
    ns = lambda t: t.rsplit("/", 1)[0]  # noqa: E731
    with BagWriter(path, "ros2-mcap") as w:
        w.add(rgb, "sensor_msgs/msg/Image")
        w.add(depth, "sensor_msgs/msg/Image")
        if colour_info:
            w.add(ns(rgb) + "/camera_info", "sensor_msgs/msg/CameraInfo")
        if depth_info is not None:
            w.add(ns(depth) + "/camera_info", "sensor_msgs/msg/CameraInfo")
        w.add("/tf_static", "tf2_msgs/msg/TFMessage")
        if mounts:
            w.write("/tf_static", T0, w.tf([w.transform(T0, *m) for m in mounts]))
        if odom_child:
            w.add("/odom", "nav_msgs/msg/Odometry")
            for k in range(-2, n + 3):
                s = T0 + k * dt
                w.write(
                    "/odom", s, w.odometry(s, "odom", odom_child, (0.01 * k, 0, 0), (0, 0, 0, 1))
                )
        for k in range(n):
            s = T0 + k * dt
            cw, ch = (rgb_info or {}).get("image_size", (W, H))
            w.write(rgb, s, w.image(s, rgb_frame, np.full((ch, cw, 3), 90, np.uint8), "bgr8"))
            dsize = (depth_info or {}).get("image_size", (cw, ch))
            dtype, value, encoding = depth_pixels
            img = np.full(dsize[::-1], value, dtype)
            if k not in no_depth:
                d = s + depth_lag  # a driver stamping depth late
                w.write(depth, d, w.image(d, depth_frame, img, encoding))
            kw = {k: v for k, v in (rgb_info or {}).items() if k != "image_size"}
            if colour_info:
                w.write(ns(rgb) + "/camera_info", s, camera_info(w, s, rgb_frame, **kw))
            if depth_info is not None:
                kw = {k: v for k, v in depth_info.items() if k != "image_size"}
                w.write(ns(depth) + "/camera_info", s, camera_info(w, s, depth_frame, **kw))
        if extra:
            extra(w)
    return path


def source(path: Path, **options) -> FrameSource:
    return FrameSource(Bag(path), StreamOptions(**options))


def test_a_rectified_colour_topic_is_not_undistorted_again_and_projects_with_p(tmp_path):
    """image_proc's image_rect_color shares the raw camera's CameraInfo: its D is the raw
    lens's, its camera matrix is P."""
    P = [[48.0, 0, 31, 0], [0, 48.0, 23, 0], [0, 0, 1, 0]]
    bag = rgbd_bag(
        tmp_path / "rect",
        rgb="/camera/rgb/image_rect_color",
        depth="/camera/depth_registered/image_rect",
        rgb_info={"D": [-0.28, 0.07, 0, 0, 0], "P": P},
    )
    fs = source(bag)
    assert np.allclose(fs.K, np.asarray(P)[:, :3])
    assert fs.undistortion is None
    assert any("rectified images: the camera matrix is P" in n for n in fs.streams.notes)
    frame = next(iter(fs))
    box = (2.0, 2.0, 20.0, 16.0)
    assert frame.undistorted([Detection(box, 41, "cup", 0.9)])[0].box == box
    # The same CameraInfo on a raw topic is the raw camera's: K, and its distortion honoured.
    raw = source(rgbd_bag(tmp_path / "raw", rgb_info={"D": [-0.28, 0.07, 0, 0, 0], "P": P}))
    assert np.allclose(raw.K, K) and raw.undistortion is not None


def test_a_camera_info_with_only_p_filled_is_used(tmp_path):
    bag = rgbd_bag(
        tmp_path / "p", rgb_info={"K": np.zeros((3, 3)), "P": np.hstack([K, np.zeros((3, 1))])}
    )
    fs = source(bag)
    assert np.allclose(fs.K, K)
    assert any("K is unusable: the camera matrix is taken from P" in n for n in fs.streams.notes)


KD = np.array([[45.0, 0, 31.5], [0, 45.0, 23.5], [0, 0, 1]])  # a depth camera's own, wider K
REALSENSE = [
    ("camera_link", "camera_color_optical_frame", (0, 0, 0), OPTICAL),
    ("camera_link", "camera_depth_optical_frame", (0, 0.015, 0), OPTICAL),
]


def test_realsense_depth_topic_names_find_their_camera_info_and_are_registered(tmp_path):
    """realsense2_camera's defaults: colour .../color/image_raw, depth .../depth/image_rect_raw,
    each with its camera_info beside it, both optical frames under camera_link."""
    bag = rgbd_bag(
        tmp_path / "rs",
        rgb="/camera/camera/color/image_raw",
        depth="/camera/camera/depth/image_rect_raw",
        rgb_frame="camera_color_optical_frame",
        depth_frame="camera_depth_optical_frame",
        depth_info={"K": KD},
        mounts=REALSENSE,
        odom_child="camera_link",
    )
    fs = source(bag)
    assert fs.depth_extrinsic is not None
    Kd, T = fs.depth_extrinsic
    assert np.allclose(Kd, KD) and np.allclose(np.abs(T[:3, 3]).max(), 0.015)


@pytest.mark.parametrize("why", ["name", "same camera"])
def test_depth_the_driver_registered_is_not_registered_again(tmp_path, why):
    """Depth labelled with the depth camera's frame but registered by the driver: said by the
    topic's name (openni's depth_registered, realsense2's aligned_depth_to_color), or by a depth
    CameraInfo that is the colour camera's (OpenNI hardware registration, TUM RGB-D's bags)."""
    depth = "/camera/depth_registered/image_raw" if why == "name" else "/camera/depth/image_raw"
    bag = rgbd_bag(
        tmp_path / why,
        depth=depth,
        rgb_frame="camera_color_optical_frame",
        depth_frame="camera_depth_optical_frame",
        depth_info={"K": KD if why == "name" else K},
        mounts=REALSENSE,
        odom_child="camera_link",
    )
    fs = source(bag)
    assert fs.depth_extrinsic is None
    said = "by its name (depth_registered)" if why == "name" else "describes the colour camera"
    assert any(said in n for n in fs.streams.notes), fs.streams.notes


def test_an_unregistered_depth_without_its_camera_info_is_a_warning_that_says_why(tmp_path):
    bag = rgbd_bag(
        tmp_path / "rs",
        depth="/camera/depth/image_rect_raw",
        rgb_frame="camera_color_optical_frame",
        depth_frame="camera_depth_optical_frame",
        mounts=REALSENSE,
        odom_child="camera_link",
    )
    notes = source(bag).streams.notes
    assert any(
        n.startswith("warning: depth frame") and "no CameraInfo topic lies beside" in n
        for n in notes
    ), notes


def _two_cameras(path: Path, baseline: float, depth_info: dict) -> Path:
    """A colour and a depth camera side by side under camera_link, `baseline` metres apart
    along x, the depth camera with its own CameraInfo (`depth_info`)."""
    mounts = [
        ("camera_link", "rgb_optical", (0, 0, 0), (0, 0, 0, 1)),
        ("camera_link", "depth_optical", (baseline, 0, 0), (0, 0, 0, 1)),
    ]
    return rgbd_bag(
        path,
        rgb_frame="rgb_optical",
        depth_frame="depth_optical",
        depth_info=depth_info,
        mounts=mounts,
        odom_child="camera_link",
    )


def test_a_depth_camera_info_of_another_resolution_is_scaled_to_the_depth_images(tmp_path):
    """A CameraInfo recorded at 128x96 for 64x48 depth images (a binned republish): every depth
    pixel of two identical cameras at one place must land on the colour image."""
    full = np.array([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]])
    bag = _two_cameras(tmp_path / "binned", 0.0, {"K": full, "size": (128, 96)})
    fs = source(bag)
    assert np.allclose(fs.depth_extrinsic[0], [[50, 0, 31.75], [0, 50, 23.75], [0, 0, 1]])
    assert any("depth intrinsics scaled by 0.5" in n for n in fs.streams.notes)
    assert np.isfinite(next(iter(fs)).depth).all()


def test_the_depth_cameras_own_distortion_is_a_warning(tmp_path):
    bag = _two_cameras(tmp_path / "dd", 0.02, {"K": KD, "D": [-0.35, 0.12, 0, 0, 0]})
    fs = source(bag)
    assert fs.depth_extrinsic is not None
    assert any("warning:" in n and "lens distortion" in n for n in fs.streams.notes)


def _localiser_bag(path: Path, msgtype: str, static_world: bool = False) -> Path:
    """A robot whose pose comes as `msgtype` in map (no child frame), with the camera 1.2 m up
    on base_link, looking along the robot's x (and, with `static_world`, a map -> base_link
    in tf_static too, as a careless launch file publishes it)."""
    short = msgtype.rsplit("/", 1)[1]

    def poses(w: BagWriter) -> None:
        w.add("/robot_pose", msgtype)
        for k in range(-2, 9):
            s = T0 + k * DT
            pose = w._pose((0, 0, 0), (0, 0, 0, 1))
            if short == "PoseWithCovarianceStamped":
                body = w.T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=pose, covariance=np.zeros(36)
                )
            else:
                body = pose
            w.write("/robot_pose", s, w.T[msgtype](header=w.header(s, "map"), pose=body))

    return rgbd_bag(
        path,
        rgb_frame="cam_optical",
        depth_frame="cam_optical",
        mounts=[("base_link", "cam_optical", (0.1, 0, 1.2), OPTICAL)]
        + ([("map", "base_link", (0, 0, 0), (0, 0, 0, 1))] if static_world else []),
        odom_child=None,
        extra=poses,
    )


@pytest.mark.parametrize("static_world", [False, True])
def test_a_localisers_pose_is_the_robots_and_the_camera_mount_applies(tmp_path, static_world):
    """amcl's PoseWithCovarianceStamped gives base_link's pose: the camera is 1.2 m above it,
    looking along x, not on the floor looking up; a static map frame above base_link is the
    world, not the mount."""
    kind = "geometry_msgs/msg/PoseWithCovarianceStamped"
    fs = source(_localiser_bag(tmp_path / "amcl", kind, static_world))
    T = next(iter(fs)).T_world_cam
    assert np.allclose(T[:3, 3], [0.1, 0, 1.2]) and np.allclose(T[:3, 2], [1, 0, 0])
    assert any("taken as the pose of 'base_link'" in n for n in fs.streams.notes)


def test_a_pose_stamped_without_child_frame_on_a_mounted_camera_is_a_warning(tmp_path):
    """A PoseStamped may be the robot's or (visual SLAM) the camera's own: kept as the
    camera's, with a warning that names the mount's root and the flag."""
    bag = _localiser_bag(tmp_path / "ps", "geometry_msgs/msg/PoseStamped")
    fs = source(bag)
    assert np.allclose(next(iter(fs)).T_world_cam[:3, 3], 0)
    assert any(n.startswith("warning:") and "--base-frame base_link" in n for n in fs.streams.notes)
    mounted = source(bag, base_frame="base_link")
    assert np.allclose(next(iter(mounted)).T_world_cam[:3, 3], [0.1, 0, 1.2])


def test_a_moving_mount_whose_tf_stops_is_not_held_at_its_last_sample(tmp_path):
    """A pan joint base_link -> cam published for the first 3 frames only: later frames have
    no camera pose, as with tf for the base, rather than the joint's last angle."""

    def pan(w: BagWriter) -> None:
        w.add("/tf", "tf2_msgs/msg/TFMessage")
        for k in range(3):
            s = T0 + k * DT
            w.write(
                "/tf",
                s,
                w.tf([w.transform(s, "base_link", "cam", (0, 0, 0.5), (0, 0, 0.1 * k, 1))]),
            )

    fs = source(
        rgbd_bag(tmp_path / "pan", n=10, odom_child="base_link", extra=pan), pose_topic="/odom"
    )
    assert len(fs) == 3
    assert sum(fs.drops.values()) == 7


def _odom_in_map_bag(path: Path) -> Path:
    """/odom in odom, and tf's map -> odom 5 m along x (a localiser's correction)."""

    def map_odom(w: BagWriter) -> None:
        w.add("/tf", "tf2_msgs/msg/TFMessage")
        for k in range(-2, 9):
            s = T0 + k * DT
            w.write("/tf", s, w.tf([w.transform(s, "map", "odom", (5, 0, 0), (0, 0, 0, 1))]))

    return rgbd_bag(path, odom_child="cam", extra=map_odom)


def test_world_frame_with_a_pose_topic_moves_the_poses_through_tf(tmp_path):
    bag = _odom_in_map_bag(tmp_path / "w")
    odom = source(bag, pose_topic="/odom")
    assert odom.streams.world_frame == "odom"
    assert np.isclose(next(iter(odom)).T_world_cam[0, 3], 0.0)
    in_map = source(bag, pose_topic="/odom", world_frame="map")
    assert in_map.streams.world_frame == "map" and in_map.streams.pose_frame == "odom"
    assert np.isclose(next(iter(in_map)).T_world_cam[0, 3], 5.0)


def test_world_frame_without_a_tf_chain_to_the_pose_frame_is_refused(tmp_path):
    bag = rgbd_bag(tmp_path / "w")
    with pytest.raises(StreamError, match="--world-frame map: tf has no chain from map to odom"):
        source(bag, pose_topic="/odom", world_frame="map")


@pytest.mark.parametrize("binning", [1, 2])
def test_a_region_of_interest_moves_the_principal_point(tmp_path, binning):
    """Images cut to the CameraInfo's ROI (the bottom-right quarter of a 64x48 sensor), and
    binned 2x2 on top: K describes the full sensor, so the principal point moves into the ROI
    (and binning halves it), it is not scaled as a whole."""
    size = (32 // binning, 24 // binning)
    info = {"roi": (32, 24, 32, 24), "binning": binning, "image_size": size}
    fs = source(rgbd_bag(tmp_path / "roi", rgb_info=info))
    f, c = 50.0 / binning, (0.0 + 0.5) / binning - 0.5
    assert np.allclose(fs.K, [[f, 0, c], [0, f, c], [0, 0, 1]])
    assert any("region of interest 32x24 at (32, 24)" in n for n in fs.streams.notes)


def _frames_with_detections(tmp_path, detection_frames, **bag):
    """{frame index: has detections} of a 60 Hz bag read through `opened` (as run, compare
    and detect read it), with detections lines at the given frames, and its problems."""
    import json

    from objtrack_cli.config import build_settings
    from objtrack_cli.pipeline import opened

    dt = 16_666_667
    path = rgbd_bag(tmp_path / "fast", n=8, dt=dt, **bag)
    box = {"box": [10, 10, 30, 30], "class_id": 56, "class": "chair", "score": 0.9}
    lines = [{"stamp_ns": T0 + round(k * dt), "detections": [box]} for k in detection_frames]
    dets = tmp_path / "d.jsonl"
    dets.write_text("".join(json.dumps(line) + "\n" for line in lines))
    with opened(path, build_settings(detections=str(dets))) as (_, source, got):
        have = {f.index: got.fn(f, None) is not None for f in source}
        return [have[k] for k in sorted(have)], got.recorded.problems


def test_a_run_gives_each_frame_only_its_own_recorded_detections(tmp_path):
    """A detector at half a 60 Hz camera's rate: the frames between get none instead of a
    neighbour's 17 ms away."""
    have, problems = _frames_with_detections(tmp_path, range(0, 8, 2))
    assert have == [True, False] * 4 and not problems


def test_a_dropped_frames_detections_go_to_no_neighbour(tmp_path):
    """Frame 2 has no depth (dropped before the map): its detections are not lent to frame 1
    or 3, which have none of their own."""
    have, _ = _frames_with_detections(tmp_path, range(0, 8, 2), no_depth={2})
    assert have == [True, False, False, True, False, True, False]


def test_detections_faster_than_the_camera_are_counted_not_doubled(tmp_path):
    """Two detections stamps per frame (a detector at twice the camera's rate, half a frame
    apart): each frame takes its nearer one, the others are counted as left over."""
    have, problems = _frames_with_detections(tmp_path, [k / 2 for k in range(16)])
    assert have == [True] * 8
    assert problems["detection stamps left over (their frame took a nearer one)"] == 8


def test_a_localised_robot_with_a_pan_head(tmp_path):
    """amcl places base_link at x = 3 in map; tf moves only the head: base_link -> pan (1 m up,
    turned 90 degrees), pan -> camera (0.1 m forward, 0.2 m up). The camera is at (3, 0.1, 1.2)
    looking along y: the mount goes through the moving joint, and tf's root base_link is not
    taken for the world (a map in the robot's own frame)."""

    def head(w: BagWriter) -> None:
        kind = "geometry_msgs/msg/PoseWithCovarianceStamped"
        w.add("/robot_pose", kind)
        w.add("/tf", "tf2_msgs/msg/TFMessage")
        turn = (0, 0, 0.7071068, 0.7071068)
        for k in range(-2, 9):
            s = T0 + k * DT
            pose = w._pose((3, 0, 0), (0, 0, 0, 1))
            body = w.T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
            w.write("/robot_pose", s, w.T[kind](header=w.header(s, "map"), pose=body))
            w.write("/tf", s, w.tf([w.transform(s, "base_link", "pan", (0, 0, 1.0), turn)]))

    bag = rgbd_bag(
        tmp_path / "pan",
        rgb_frame="cam_optical",
        depth_frame="cam_optical",
        mounts=[("pan", "cam_optical", (0.1, 0, 0.2), OPTICAL)],
        odom_child=None,
        extra=head,
    )
    fs = source(bag)
    assert (fs.streams.pose, fs.streams.world_frame, fs.streams.body_frame) == (
        "/robot_pose",
        "map",
        "base_link",
    )
    T = next(iter(fs)).T_world_cam
    assert np.allclose(T[:3, 3], [3, 0.1, 1.2], atol=1e-6) and np.allclose(T[:3, 2], [0, 1, 0])
    assert any("through the moving joint(s) base_link -> pan" in n for n in fs.streams.notes)


def test_a_region_of_interest_on_full_size_images_is_not_used(tmp_path):
    """A CameraInfo that sets an ROI for images of the full size (it describes a region, or
    the driver fills it wrongly): K stays the sensor's, not scaled by the ROI's size."""
    fs = source(rgbd_bag(tmp_path / "full", rgb_info={"roi": (16, 12, 32, 24)}))
    assert np.allclose(fs.K, K)
    assert any("set, but the images are 64x48: not used" in n for n in fs.streams.notes)


def test_a_depth_camera_info_of_another_aspect_ratio_is_a_warning_not_a_stop(tmp_path):
    """Depth images of 64x36 with a CameraInfo for 64x48: no scale fits, and no flag could
    give the depth camera's K; the run goes on with depth taken as registered, saying why."""
    bag = _two_cameras(tmp_path / "aspect", 0.02, {"K": KD, "image_size": (64, 36)})
    fs = source(bag)
    assert fs.depth_extrinsic is None and len(fs) == 6
    assert any(
        n.startswith("warning:") and "64x36 (another aspect ratio)" in n for n in fs.streams.notes
    ), fs.streams.notes


@pytest.mark.parametrize(
    "topic, namespace, rectified",
    [
        ("/camera/rgb/image_color", "camera/rgb", False),
        ("/camera/rgb/image_color/compressed", "camera/rgb", False),
        ("/camera/camera/depth/image_rect_raw", "camera/camera/depth", True),
        ("/camera/depth_registered/image_rect/compressedDepth", "camera/depth_registered", True),
        ("/kinect2/qhd/image_color_rect", "kinect2/qhd", True),
        ("/imager_front/image_raw", "imager_front", False),  # a namespace named image*: kept
        ("/image", "", False),
    ],
)
def test_topic_names_give_the_camera_namespace_and_whether_rectified(topic, namespace, rectified):
    from objtrack_cli.io.streams import is_rectified, topic_namespace

    assert (topic_namespace(topic), is_rectified(topic)) == (namespace, rectified)


def test_ros1_tf_of_the_tf_package_is_read_as_tf2(tmp_path):
    """Recordings from before tf2 (the TUM RGB-D benchmark's own .bag files) carry /tf as
    tf/tfMessage, tf2_msgs/TFMessage's twin: it is the bag's only pose source, and was
    ignored ("no pose source")."""
    from rosbags.typesys import get_types_from_msg

    bag = tmp_path / "old_tf.bag"
    with BagWriter(bag, "ros1") as w:
        w.store.register(
            get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf/msg/tfMessage")
        )
        w.add("/camera/rgb/image_color", "sensor_msgs/msg/Image")
        w.add("/camera/depth/image", "sensor_msgs/msg/Image")
        w.add("/camera/rgb/camera_info", "sensor_msgs/msg/CameraInfo")
        w.add("/tf", "tf/msg/tfMessage")
        for i in range(6):
            s = T0 + i * DT
            tf = w.T["tf/msg/tfMessage"](
                transforms=[w.transform(s, "world", "cam", (0.1 * i, 0, 0), (0, 0, 0, 1))]
            )
            w.write("/tf", s, tf)
            w.write(
                "/camera/rgb/image_color",
                s,
                w.image(s, "cam", np.zeros((H, W, 3), np.uint8), "rgb8"),
            )
            w.write(
                "/camera/depth/image",
                s,
                w.image(s, "cam", np.full((H, W), 2000, np.uint16), "16UC1"),
            )
            w.write("/camera/rgb/camera_info", s, camera_info(w, s, "cam"))
    with Bag(bag) as b:
        src = FrameSource(b)
        assert src.streams.world_frame == "world" and len(src) == 6
        poses = [f.T_world_cam[0, 3] for f in src]
    assert poses == pytest.approx([0.1 * i for i in range(6)])


def test_a_steady_depth_stamp_latency_is_reported_and_can_be_paired_on(tmp_path):
    """Colour and depth taken together, depth stamped 18 ms late at 30 Hz: the nearest depth
    stamp is the previous image's (15 ms before), the same on every frame, so nothing is
    dropped and nothing looked wrong. The gap and the flag that pairs on it are said, and
    --depth-offset-ms 18 pairs each colour image with its own depth."""
    bag = rgbd_bag(tmp_path / "lag", n=14, depth_lag=18_000_000)
    fs = source(bag)
    gap = fs.report()["depth_gap_ms"]
    assert gap["median"] == pytest.approx(-15.333, abs=1e-3) and gap["steady"]
    assert any("--depth-offset-ms 18.0" in n for n in fs.streams.notes), fs.streams.notes
    fixed = source(bag, depth_offset_ms=18.0)
    assert list(fixed.plan.depth_stamps - fixed.plan.stamps) == [18_000_000] * 14
    assert fixed.report()["depth_gap_ms"]["median"] == 18.0
    # a lag well within half a period: paired right as stamped, nothing to suggest
    assert not source(rgbd_bag(tmp_path / "lag10", n=14, depth_lag=10_000_000)).report()[
        "depth_gap_ms"
    ]["steady"]
    assert not any("steady" in n for n in fixed.streams.notes)
    # no lag: no note, and the pairs are the images taken together
    plain = source(rgbd_bag(tmp_path / "plain", n=14))
    assert not plain.report()["depth_gap_ms"]["steady"]
    assert not any("steady" in n for n in plain.streams.notes)


@pytest.mark.parametrize(
    ("pixels", "says"),
    [
        ((np.float32, 2000.0, "32FC1"), "median of 2000 m: are they millimetres"),
        ((np.uint16, 2, "16UC1"), "median of 2.0 mm: are they metres"),
    ],
)
def test_depth_in_another_unit_is_said(tmp_path, pixels, says):
    """Millimetres in a 32FC1 image (cv_bridge's toCvCopy to 32FC1 does not scale) read as
    depth beyond any range, metres in a 16UC1 one as the camera's own glass: every detection
    is skipped, and the map is empty with no word about why."""
    fs = source(rgbd_bag(tmp_path / "unit", depth_pixels=pixels))
    assert any(n.startswith("warning:") and says in n for n in fs.streams.notes), fs.streams.notes
    assert not any("median" in n for n in source(rgbd_bag(tmp_path / "ok")).streams.notes)


def test_depth_naming_no_frame_beside_another_cameras_info_is_warned(tmp_path):
    """Depth images with an empty frame_id are taken as registered; a depth CameraInfo beside
    them with another K says they come from another camera."""
    other = np.array([[40.0, 0, 32], [0, 40.0, 24], [0, 0, 1]])
    bag = rgbd_bag(tmp_path / "nf", depth_frame="", depth_info={"K": other})
    notes = source(bag).streams.notes
    assert any("name no frame" in n and "fx 40.0 against 50.0" in n for n in notes), notes
    same = rgbd_bag(tmp_path / "same", depth_frame="", depth_info={})
    assert not any("name no frame" in n for n in source(same).streams.notes)


def test_a_run_that_can_use_none_of_its_detections_says_why(tmp_path):
    """A dead depth stream (every pixel 0: emitter off, sensor unplugged) skips every
    detection: the summary says so instead of reporting an empty room."""
    import json

    from typer.testing import CliRunner

    from objtrack_cli.cli import app

    bag = rgbd_bag(tmp_path / "dead", n=12, depth_pixels=(np.uint16, 0, "16UC1"))
    dets = tmp_path / "d.jsonl"
    box = {"box": [10, 10, 40, 30], "class_id": 56, "class": "chair", "score": 0.9}
    dets.write_text(
        "".join(
            json.dumps({"stamp_ns": T0 + k * DT, "detections": [box]}) + "\n" for k in range(12)
        )
    )
    res = CliRunner().invoke(
        app, ["run", str(bag), "--detections", str(dets), "-o", str(tmp_path / "o"), "--no-plot"]
    )
    assert res.exit_code == 0, res.output
    assert "12 of 12 detections could not be used: 12 x no valid depth in box" in " ".join(
        res.output.split()
    )
    run = json.loads((tmp_path / "o" / "run.json").read_text())
    assert any("could not be used" in w for w in run["summary"]["warnings"])


def test_detections_stamped_by_the_detectors_clock_are_said(tmp_path):
    """A detector node that stamps its messages with now(), each 25 ms after its image at
    30 Hz: the nearest stamp is the next image's (8 ms away), so every frame got the boxes of
    the one before, silently. The lag is said from the image before (a detection cannot come
    first)."""
    import json

    from objtrack_cli.config import build_settings
    from objtrack_cli.pipeline import opened

    path = rgbd_bag(tmp_path / "lag", n=12)
    box = {"box": [10, 10, 30, 30], "class_id": 56, "class": "chair", "score": 0.9}

    def problems(lag_ns: int) -> dict:
        dets = tmp_path / f"d{lag_ns}.jsonl"
        lines = [{"stamp_ns": T0 + k * DT + lag_ns, "detections": [box]} for k in range(12)]
        dets.write_text("".join(json.dumps(line) + "\n" for line in lines))
        with opened(path, build_settings(detections=str(dets))) as (_, _, got):
            return dict(got.recorded.problems)

    late = problems(25_000_000)  # over half a frame period: each paired with the next image
    said = [(why, n) for why, n in late.items() if "steady 25.0 ms after the latest image" in why]
    assert len(said) == 1 and said[0][1] >= 11, late
    assert problems(0) == {}
    assert "paired with the next image" in said[0][0]
    # 10 ms (or 43, 77...): paired with the image before, said to be right only for 10 ms
    (small,) = problems(10_000_000)
    assert "steady 10.0 ms after" in small and "its own only if that is its lag" in small


def test_a_bag_of_two_runs_whose_clock_went_back_is_warned(tmp_path):
    """Frames recorded after the run but stamped 2 s before its start (a simulator restarted
    under the recorder, a clock reset): the stamps go back, and frames of the two runs would
    take each other's poses. Said once, for the colour topic."""

    def twice(w: BagWriter) -> None:
        for k in range(12):
            s = T0 - 2 * 10**9 + k * DT
            later = T0 + 10 * 10**9 + k * DT  # logged after the first run, stamped as it
            w.write(
                "/camera/color/image_raw",
                later,
                w.image(s, "cam", np.full((H, W, 3), 90, np.uint8), "bgr8"),
            )

    notes = source(rgbd_bag(tmp_path / "two", n=12, extra=twice)).streams.notes
    back = [n for n in notes if "header stamps go back" in n]
    assert len(back) == 1 and "/camera/color/image_raw" in back[0] and "two runs" in back[0]
    assert not any("go back" in n for n in source(rgbd_bag(tmp_path / "one")).streams.notes)


def test_sim_time_from_zero_keeps_its_first_instant(tmp_path):
    """A simulator's clock starts at 0 (header stamps 0, 33 ms, ...; the recorder logs wall
    time): the frame, pose and detections stamped 0 are the first instant, not unset headers
    given their wall-clock receive time (the first frame came last, and objects.json mixed the
    two clocks)."""
    from objtrack_cli.config import build_settings
    from objtrack_cli.pipeline import opened

    wall = 1_700_000_000 * 10**9
    bag = tmp_path / "sim"
    with BagWriter(bag, "ros2-mcap") as w:
        for topic, kind in (
            ("/camera/color/image_raw", "sensor_msgs/msg/Image"),
            ("/camera/depth/image_raw", "sensor_msgs/msg/Image"),
            ("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/odom", "nav_msgs/msg/Odometry"),
            ("/detections", "vision_msgs/msg/Detection2DArray"),
        ):
            w.add(topic, kind)
        for k in range(12):
            s, log = k * DT, wall + k * DT
            w.write("/odom", log, w.odometry(s, "odom", "cam", (0.01 * k, 0, 0), (0, 0, 0, 1)))
            colour = np.full((H, W, 3), 90, np.uint8)
            w.write("/camera/color/image_raw", log, w.image(s, "cam", colour, "bgr8"))
            depth = np.full((H, W), 2000, np.uint16)
            w.write("/camera/depth/image_raw", log, w.image(s, "cam", depth, "16UC1"))
            w.write("/camera/color/camera_info", log, camera_info(w, s, "cam"))
            w.write("/detections", log, w.detections(s, "cam", [(10, 10, 30, 30, "chair", 0.9)]))
    with opened(bag, build_settings(detections_topic="/detections")) as (_, src, dets):
        assert list(src.plan.stamps) == [k * DT for k in range(12)]
        assert all(dets.fn(f, None) for f in src) and not dets.recorded.problems


def test_most_frames_dropped_is_a_warning_naming_the_flag(tmp_path):
    """The reasons were only in info and run.json: a run of 3 frames out of 12 said nothing."""
    from objtrack_cli.pipeline import mostly_dropped

    fs = source(rgbd_bag(tmp_path / "gappy", n=12, no_depth=set(range(1, 10))))
    (said,) = mostly_dropped(len(fs), fs.drops)
    assert said.startswith("9 of 12 frames dropped, 9 x no depth within 30 ms")
    assert "--sync-tolerance-ms" in said
    assert mostly_dropped(len(fs) + 20, fs.drops) == []


def test_the_depth_cameras_info_is_not_taken_for_the_colour_camera(tmp_path):
    """No colour CameraInfo recorded, only the depth camera's (another K, another frame): it
    was "the only CameraInfo topic" for the colour images, then found to "describe the colour
    camera" (compared with itself), so neither K nor registration was right."""
    other = np.array([[40.0, 0, 32], [0, 40.0, 24], [0, 0, 1]])
    bag = rgbd_bag(
        tmp_path / "noinfo", depth_frame="depth", depth_info={"K": other}, colour_info=False
    )
    with pytest.raises(StreamError, match=r"no CameraInfo of the colour camera.*'depth'"):
        source(bag)
    assert source(bag, intrinsics=(50.0, 50.0, 32.0, 24.0)).K[0, 0] == 50.0
    # registered depth whose CameraInfo is in the colour frame: still the only one, and used
    same = rgbd_bag(tmp_path / "reg", depth_info={}, colour_info=False)
    assert source(same).K[0, 0] == 50.0


def _with_detections(tmp_path, name, frame, rear=False, garbled=False):
    """rgbd_bag plus a Detection2DArray per frame in `frame` (and with `rear` a second
    camera's image topic in frame 'rear'); `garbled`: the messages that hold a detection are
    bytes no layout fits (Foxy's vision_msgs read as Humble's), the empty ones decode."""

    def extra(w: BagWriter) -> None:
        w.add("/detections", "vision_msgs/msg/Detection2DArray")
        if rear:
            w.add("/rear/image_raw", "sensor_msgs/msg/Image")
        for k in range(12):
            s = T0 + k * DT
            if rear:
                w.write(
                    "/rear/image_raw", s, w.image(s, "rear", np.zeros((H, W, 3), np.uint8), "bgr8")
                )
            dets = [(10, 10, 30, 30, "chair", 0.9)] if k % 3 else []
            if garbled and dets:
                w.write_raw("/detections", s, b"\0\1\0\0" + bytes([k]) + bytes(range(7, 250)) * 3)
            else:
                w.write("/detections", s, w.detections(s, frame, dets))

    return rgbd_bag(tmp_path / name, n=12, extra=extra)


def test_recorded_detections_for_another_camera_of_the_bag_are_refused(tmp_path):
    """A detector on the rear camera, stamped as the front images: the boxes were lifted into
    the front camera's depth. A frame no image topic has is only noted in the detections'
    description (detector nodes name their own frames)."""
    from objtrack_cli.config import build_settings
    from objtrack_cli.errors import DetectorError
    from objtrack_cli.pipeline import opened

    settings = build_settings(detections_topic="/detections")
    bag = _with_detections(tmp_path, "rear", "rear", rear=True)
    with (
        pytest.raises(DetectorError, match=r"another camera than the colour images'.*'rear'"),
        opened(bag, settings),
    ):
        pass
    bag = _with_detections(tmp_path, "own", "yolo_frame")
    with opened(bag, settings) as (_, _, dets):
        assert not dets.recorded.problems  # nothing wrong: said in run.json, not warned
        assert "its frame 'yolo_frame', taken as the colour camera's" in dets.describe
    with opened(_with_detections(tmp_path, "same", "cam", rear=True), settings) as (_, _, dets):
        assert not dets.recorded.problems


def test_a_detections_topic_whose_every_detection_fails_to_decode_is_refused(tmp_path):
    """Frames with nothing detected decode under any layout; when all the others fail, the
    run made an empty map with exit 0 instead of saying why."""
    from objtrack_cli.config import build_settings
    from objtrack_cli.errors import DetectorError
    from objtrack_cli.pipeline import opened

    bag = _with_detections(tmp_path, "foxy", "cam", garbled=True)
    with (
        pytest.raises(
            DetectorError, match=r"8 of its 12 messages do not decode.*hold no detection"
        ),
        opened(bag, build_settings(detections_topic="/detections")),
    ):
        pass


def test_registered_depth_of_another_aspect_ratio_is_warned(tmp_path):
    """Depth taken as registered (one frame for both streams) is resized to colour; 80x48
    depth beside 64x48 colour is stretched, every depth pixel read at the wrong place."""
    wide = rgbd_bag(tmp_path / "wide", depth_info={"image_size": (80, 48)})
    notes = source(wide).streams.notes
    assert any("depth images are 80x48, the colour images 64x48" in n for n in notes), notes
    half = rgbd_bag(tmp_path / "half", depth_info={"image_size": (32, 24)})
    notes = source(half).streams.notes
    assert not any("aspect" in n or "another camera" in n for n in notes), notes


def test_a_camera_stamped_with_its_body_frame_is_warned(tmp_path):
    """Images in a URDF link's frame (x forward, z up) instead of its optical frame: read as
    optical, the camera looks straight up in odom (z up by REP 103) all run long, and every
    object is placed wrong. With the optical rotation in the mount, nothing is said."""
    body = rgbd_bag(
        tmp_path / "body", odom_child="base", mounts=[("base", "cam", (0, 0, 1), (0, 0, 0, 1))]
    )
    up = [n for n in source(body).streams.notes if "looks up" in n]
    assert len(up) == 1 and "body frame" in up[0] and "'cam'" in up[0]
    # a visual odometry's world is its first camera (identity at the first frame): not z-up
    assert not any("looks up" in n for n in source(rgbd_bag(tmp_path / "vo")).streams.notes)
    optical = rgbd_bag(
        tmp_path / "optical", odom_child="base", mounts=[("base", "cam", (0, 0, 0), OPTICAL)]
    )
    assert not any("looks up" in n for n in source(optical).streams.notes)


def test_images_on_another_clock_than_the_poses_say_both_spans(tmp_path):
    """A camera stamping with its own hardware clock (RealSense without global time): no
    image falls within the poses, and "no pose at stamp" alone did not say why."""

    def odom_elsewhere(w: BagWriter) -> None:
        w.add("/odom", "nav_msgs/msg/Odometry")
        for k in range(8):
            s = T0 + 10**12 + k * DT  # 1000 s later
            w.write("/odom", s, w.odometry(s, "odom", "cam", (0.01 * k, 0, 0), (0, 0, 0, 1)))

    fs = source(rgbd_bag(tmp_path / "clock", odom_child=None, extra=odom_elsewhere))
    (said,) = [n for n in fs.streams.notes if "no image falls within the poses" in n]
    assert f"the images are stamped {T0 / 1e9:.3f}-" in said
    assert f"the poses {(T0 + 10**12) / 1e9:.3f}-" in said and len(fs) == 0


def test_depth_in_the_colour_frame_beside_another_cameras_info_is_warned(tmp_path):
    """A driver stamping every stream with one frame: depth naming the colour frame is taken
    as registered, but its own CameraInfo (another K) says it is another camera."""
    other = np.array([[40.0, 0, 32], [0, 40.0, 24], [0, 0, 1]])
    notes = source(rgbd_bag(tmp_path / "one", depth_info={"K": other})).streams.notes
    assert any("name the colour frame 'cam'" in n and "fx 40.0" in n for n in notes), notes


def test_depth_aligned_to_an_infrared_camera_is_not_taken_as_registered_to_colour(tmp_path):
    """realsense2's aligned_depth_to_infra1 is registered to the left IR camera: only
    depth_registered and aligned_depth_to_color say colour; this one goes through tf."""
    other = np.array([[40.0, 0, 32], [0, 40.0, 24], [0, 0, 1]])
    bag = rgbd_bag(
        tmp_path / "ir",
        depth="/camera/aligned_depth_to_infra1/image_raw",
        depth_frame="ir",
        depth_info={"K": other},
        mounts=[("cam", "ir", (0.05, 0, 0), (0, 0, 0, 1))],
    )
    notes = source(bag).streams.notes
    assert any("registered into the colour camera (cam) through tf" in n for n in notes), notes
    assert not any("by its name" in n for n in notes)


def test_a_detections_topic_published_twice_is_used_once(tmp_path):
    """A detector node launched twice (or a relay recorded beside its source): every message
    twice, byte for byte, and every frame got every box twice (a duplicate object)."""
    from objtrack_cli.config import build_settings
    from objtrack_cli.pipeline import opened

    def twice(w: BagWriter) -> None:
        w.add("/detections", "vision_msgs/msg/Detection2DArray")
        for k in range(12):
            s = T0 + k * DT
            msg = w.detections(s, "cam", [(10, 10, 30, 30, "chair", 0.9)])
            w.write("/detections", s + 1_000_000, msg)
            w.write("/detections", s + 4_000_000, msg)

    bag = rgbd_bag(tmp_path / "twice", n=12, extra=twice)
    with opened(bag, build_settings(detections_topic="/detections")) as (_, src, dets):
        assert [len(dets.fn(f, None)) for f in src] == [1] * 12
        assert dets.recorded.problems == {
            "detection messages repeated exactly (two publishers?): used once": 12
        }


def test_one_transform_from_two_publishers_that_disagree_is_warned(tmp_path):
    """Wheel odometry and an EKF both broadcasting odom -> cam, 0.3 m apart: the series
    zig-zags between two tracks (60 m/s steps) and every pose between them is wrong."""

    def second(w: BagWriter) -> None:
        w.add("/tf", "tf2_msgs/msg/TFMessage")
        for k in range(12):
            s = T0 + k * DT + 5_000_000
            w.write(
                "/tf",
                s,
                w.tf([w.transform(s, "odom", "ekf", (0.3 + 0.01 * k, 0, 0), (0, 0, 0, 1))]),
            )
            w.write(
                "/tf",
                s + 1,
                w.tf([w.transform(s, "odom", "cam", (0.3 + 0.01 * k, 0, 0), (0, 0, 0, 1))]),
            )

    def first(w: BagWriter) -> None:
        w.add("/tf", "tf2_msgs/msg/TFMessage")
        for k in range(12):
            s = T0 + k * DT
            w.write("/tf", s, w.tf([w.transform(s, "odom", "cam", (0.01 * k, 0, 0), (0, 0, 0, 1))]))

    def both(w: BagWriter) -> None:
        first(w)
        second(w)

    notes = source(rgbd_bag(tmp_path / "two", odom_child=None, extra=both)).streams.notes
    jumps = [n for n in notes if "jumps faster than 10 m/s" in n]
    assert len(jumps) == 1 and "tf odom -> cam" in jumps[0], notes
    one = source(rgbd_bag(tmp_path / "one", odom_child=None, extra=first)).streams.notes
    assert not any("jumps" in n for n in one)


def test_a_16_bit_grey_png_is_depth_whatever_its_format_string_says(tmp_path):
    """A hand-written publisher's CompressedImage with format 'png' (no encoding named): auto
    found no depth, and --depth-topic was refused as 'a colour image topic (png)'. The PNG
    header says 16-bit grey: depth."""
    import cv2

    bag = tmp_path / "png"
    with BagWriter(bag, "ros2-mcap") as w:
        w.add("/camera/color/image_raw", "sensor_msgs/msg/Image")
        w.add("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo")
        w.add("/camera/depth/image_raw/compressed", "sensor_msgs/msg/CompressedImage")
        w.add("/odom", "nav_msgs/msg/Odometry")
        png = cv2.imencode(".png", np.full((H, W), 2000, np.uint16))[1]
        for k in range(6):
            s = T0 + k * DT
            w.write("/odom", s, w.odometry(s, "odom", "cam", (0.01 * k, 0, 0), (0, 0, 0, 1)))
            w.write(
                "/camera/color/image_raw",
                s,
                w.image(s, "cam", np.zeros((H, W, 3), np.uint8), "bgr8"),
            )
            w.write("/camera/color/camera_info", s, camera_info(w, s, "cam"))
            msg = w.T["sensor_msgs/msg/CompressedImage"](
                header=w.header(s, "cam"), format="png", data=png
            )
            w.write("/camera/depth/image_raw/compressed", s, msg)
    fs = source(bag)
    assert fs.streams.depth == "/camera/depth/image_raw/compressed" and len(fs) == 6
    assert np.allclose(next(iter(fs)).depth, 2.0)


def test_a_missing_mount_in_a_bag_without_tf_static_says_it_may_be_a_later_part(tmp_path):
    """`rosbag record --split` parts after the first hold no /tf_static (latched once, in the
    first): "pass --extrinsic" alone sent the user the wrong way."""
    bag = rgbd_bag(tmp_path / "part", odom_child="base")
    with pytest.raises(StreamError, match="no /tf_static: a later part of a split recording"):
        source(bag)


def test_an_infrared_mono16_stream_is_not_taken_for_depth(tmp_path):
    """mono16 reads as millimetres; on a topic named as an infrared camera's it holds
    intensities: "the only depth image topic" made a map of nonsense (every box skipped)."""
    bag = rgbd_bag(
        tmp_path / "ir", depth="/camera/ir/image_raw", depth_pixels=(np.uint16, 300, "mono16")
    )
    with pytest.raises(StreamError, match="no depth image topic found"):
        source(bag)
    assert source(bag, depth_topic="/camera/ir/image_raw").streams.depth == "/camera/ir/image_raw"


def test_recorded_boxes_in_normalised_coordinates_are_said(tmp_path):
    """Some detector wrappers publish boxes in 0..1 of the image: each is under a pixel, every
    detection is skipped for no depth, and nothing named the cause."""
    from objtrack_cli.config import build_settings
    from objtrack_cli.pipeline import opened

    def normalised(w: BagWriter) -> None:
        w.add("/detections", "vision_msgs/msg/Detection2DArray")
        for k in range(12):
            s = T0 + k * DT
            w.write("/detections", s, w.detections(s, "cam", [(0.1, 0.2, 0.4, 0.6, "chair", 0.9)]))

    bag = rgbd_bag(tmp_path / "norm", n=12, extra=normalised)
    with opened(bag, build_settings(detections_topic="/detections")) as (_, _, dets):
        (why,) = dets.recorded.problems
        assert "normalised coordinates?" in why and dets.recorded.problems[why] == 12


def test_odometry_of_a_frame_tf_does_not_know_names_the_mount_it_does(tmp_path):
    """Odometry of base_footprint, the camera mounted on base_link, the joint between them not
    recorded: the fix is --base-frame base_link, not an extrinsic typed by hand."""
    bag = rgbd_bag(
        tmp_path / "foot",
        odom_child="base_footprint",
        mounts=[("base_link", "cam", (0, 0, 1), OPTICAL)],
    )
    with pytest.raises(StreamError, match="pass --base-frame base_link"):
        source(bag)


def test_depth_at_half_the_colour_rate_is_said_without_a_flag(tmp_path):
    """Colour at 30 Hz, depth at 15 Hz (a RealSense saving bandwidth): half the colour images
    have no depth by design; no flag helps, and none is suggested."""
    from objtrack_cli.pipeline import mostly_dropped

    fs = source(rgbd_bag(tmp_path / "half", n=12, no_depth=set(range(1, 12, 2))))
    assert fs.depth_slower
    (said,) = mostly_dropped(len(fs) - 1, fs.drops, fs.counts["depth"], fs.depth_slower)
    assert "depth images for" in said and "--" not in said


def test_unstamped_detections_of_a_static_scene_are_not_taken_for_duplicates(tmp_path):
    """A detector that leaves the header unset publishes the same bytes whenever its output
    repeats (a parked robot): those are frames, not a second publisher."""
    from objtrack_cli.config import build_settings
    from objtrack_cli.pipeline import opened

    def unstamped(w: BagWriter) -> None:
        w.add("/detections", "vision_msgs/msg/Detection2DArray")
        for k in range(12):
            msg = w.detections(0, "", [(10, 10, 30, 30, "chair", 0.9)])
            msg.detections[0].header = w.header(0, "")
            w.write("/detections", T0 + k * DT, msg)

    bag = rgbd_bag(tmp_path / "static", n=12, extra=unstamped)
    with opened(bag, build_settings(detections_topic="/detections")) as (_, src, dets):
        assert [len(dets.fn(f, None) or []) for f in src] == [1] * 12
        assert not any("repeated" in why for why in dets.recorded.problems)


def test_dropped_pose_messages_are_not_counted_as_frames(tmp_path):
    """40 junk /odom messages beside 12 frames, all used: "40 of 52 frames dropped" counted
    pose messages as frames."""
    from objtrack_cli.pipeline import mostly_dropped

    drops = Counter({"undecodable pose message": 40})
    assert mostly_dropped(12, drops, 12, False, 12) == []
    drops["no depth within 30 ms"] = 20
    (said,) = mostly_dropped(12, drops, 12, False, 32)
    assert said.startswith("20 of 32 frames dropped, 20 x no depth within 30 ms")


def test_a_fast_vehicle_is_no_zig_zag():
    """A drone at 15 m/s, poses at 50 Hz: every step is 0.3 m in 20 ms, but none is taken back."""
    from objtrack_cli.core.poses import PoseSeries
    from objtrack_cli.io.frames import _jumps

    n = 50
    fast = PoseSeries.from_samples(
        [k * 20_000_000 for k in range(n)], [(0.3 * k, 0, 0) for k in range(n)], [(0, 0, 0, 1)] * n
    )
    assert _jumps(fast) == ""
    zig = PoseSeries.from_samples(
        [k * 10_000_000 for k in range(n)],
        [(0.3 * (k % 2), 0, 0) for k in range(n)],
        [(0, 0, 0, 1)] * n,
    )
    assert "jumps faster than 10 m/s" in _jumps(zig)
