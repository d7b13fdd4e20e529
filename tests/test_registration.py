"""Depth registration (fast against the exact reference), stamp pairing, K fixed up front,
what the frame and pipeline modules import, and map.png drawn in a child process."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, tum_frames, write_tum_bag

from objtrack_cli.core.lift import lift_detections
from objtrack_cli.core.params import preset
from objtrack_cli.core.poses import make_transform
from objtrack_cli.core.registration import DepthRegistration, _fill_one_pixel_holes, register_depth
from objtrack_cli.core.sync import SyncError, pair_nearest
from objtrack_cli.core.types import Detection
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.bagwriter import BagWriter
from objtrack_cli.io.frames import FrameSource
from objtrack_cli.sim.depthcam import DepthCamera, with_depth_camera

H, W = 480, 640
KC = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])


def _scene(seed: int = 0, missing: float = 0.15) -> np.ndarray:
    """A wall with a box in front of it and some readings missing, in the depth camera."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    depth = (2.0 + 0.4 * np.sin(xx / 60) + 0.2 * np.cos(yy / 40)).astype(np.float32)
    depth[150:260, 250:380] = 0.9
    depth[rng.random((H, W)) < missing] = np.nan
    return depth


def _extrinsic(t=(-0.025, 0.003, 0.002), rpy=(0.01, -0.02, 0.005)) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("xyz", rpy).as_quat()
    return make_transform(t, q)


@pytest.mark.parametrize("fd", [570.3, 525.0])
def test_fast_registration_agrees_with_the_exact_one(fd):
    """Where the colour camera does not magnify, no hole is filled: the fast registration is
    the exact one but for float32 rounding at a few pixel boundaries."""
    Kd = np.array([[fd, 0, 314.5], [0, fd, 235.5], [0, 0, 1]])
    T = _extrinsic()
    depth = _scene()
    reg = DepthRegistration(Kd, KC, T, (H, W), (H, W))
    assert not reg.fill_holes
    exact = register_depth(depth, Kd, KC, T, (H, W))
    fast = reg(depth)
    assert fast.shape == (H, W) and fast.dtype == np.float32
    assert (np.isnan(exact) != np.isnan(fast)).mean() < 1e-4
    both = np.isfinite(exact) & np.isfinite(fast)
    assert both.sum() > 0.7 * H * W
    assert (np.abs(exact - fast)[both] > 1e-5 * exact[both]).mean() < 1e-4


def test_one_pixel_holes_are_filled_when_the_colour_camera_magnifies():
    Kd = np.array([[480.0, 0, 319.5], [0, 480.0, 239.5], [0, 0, 1]])  # wider than colour
    T = _extrinsic()
    depth = _scene(missing=0)  # every reading present ...
    depth[20:60, 20:60] = np.nan  # ... but for a large patch with none
    reg = DepthRegistration(Kd, KC, T, (H, W), (H, W))
    assert reg.fill_holes
    exact = register_depth(depth, Kd, KC, T, (H, W))
    fast = reg(depth)
    wall = (slice(100, 400), slice(100, 600))
    assert np.isnan(exact[wall]).mean() > 0.05  # forward projection leaves regular holes
    assert np.isnan(fast[wall]).mean() < 0.01
    # a filled pixel lies within the readings around it (its 3x3 window in the exact image)
    filled = np.isnan(exact) & np.isfinite(fast)
    win = np.lib.stride_tricks.sliding_window_view(np.pad(exact, 1, constant_values=np.nan), (3, 3))
    lo = np.where(np.isnan(win), np.inf, win).min(axis=(2, 3))
    hi = np.where(np.isnan(win), -np.inf, win).max(axis=(2, 3))
    ok = (fast >= lo * 0.95) & (fast <= hi * 1.05)
    assert filled.sum() > 10_000 and ok[filled].all()
    # the patch without readings stays empty: nothing is filled where the exact image has no
    # depth in a whole 5x5 window (1-pixel gaps never make one)
    e = np.lib.stride_tricks.sliding_window_view(np.pad(np.isnan(exact), 2), (5, 5)).all(
        axis=(2, 3)
    )
    assert e.sum() > 500 and np.isnan(fast[e]).all()
    # readings the exact method gives are kept as they are
    both = np.isfinite(exact)
    assert (np.abs(exact - fast)[both] > 1e-5 * exact[both]).mean() < 1e-4


def test_registration_reuses_no_output_and_serves_threads_one_at_a_time():
    """Its scratch arrays are reused from frame to frame: what it returns is the caller's, and
    two threads registering at once get what each would alone."""
    import threading

    Kd = np.array([[480.0, 0, 319.5], [0, 480.0, 239.5], [0, 0, 1]])
    reg = DepthRegistration(Kd, KC, _extrinsic(), (H, W), (H, W))
    a, b = _scene(1), _scene(2)
    ra, rb = reg(a), reg(b)
    assert not np.shares_memory(ra, rb) and not np.array_equal(ra, rb, equal_nan=True)
    assert np.array_equal(ra, reg(a), equal_nan=True)
    bad = []

    def work(depth, want):
        for _ in range(15):
            if not np.array_equal(reg(depth), want, equal_nan=True):
                bad.append(1)

    threads = [threading.Thread(target=work, args=(d, r)) for d, r in ((a, ra), (b, rb))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not bad


def test_readings_at_the_near_plane_and_rays_behind_the_colour_camera_land_nowhere():
    """Depth readings a few millimetres from the camera, and a depth camera turned so far that
    part of its rays point behind the colour camera (and none reaches its image): as with the
    exact reference, they give no depth."""
    Kd = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    depth = _scene(3)
    depth[300:340, 100:200] = 0.004  # inside the near plane
    for T in (_extrinsic(), _extrinsic(t=(0.3, 0.0, 0.0), rpy=(0.0, 1.2, 0.0))):
        exact = register_depth(depth, Kd, KC, T, (H, W))
        fast = DepthRegistration(Kd, KC, T, (H, W), (H, W), fill_holes=False)(depth)
        assert (np.isnan(exact) != np.isnan(fast)).mean() < 1e-4
        assert not (fast <= 0.05).any()
        both = np.isfinite(exact) & np.isfinite(fast)
        assert (np.abs(exact - fast)[both] > 1e-5 * exact[both]).sum() <= 1e-4 * H * W
    assert (np.isnan(DepthRegistration(Kd, KC, T, (H, W), (H, W)).rz)).any()  # rays behind


def _lift_difference(frames, boxes_for) -> tuple[int, float]:
    """Lift the same detections on fast and exact registration: how many, largest distance."""
    params = preset("robust")
    n, worst = 0, 0.0
    for f, raw, reg in frames:
        exact = register_depth(raw, reg.Kd, reg.Kc, reg.T_c_d, reg.shape)
        if reg.fill_holes:  # the same hole filling on both: what is compared is the arithmetic
            exact = np.where(np.isnan(exact), np.inf, exact).astype(np.float32)
            _fill_one_pixel_holes(exact)
            exact[np.isinf(exact)] = np.nan
        dets = boxes_for(f)
        fast_obs, _ = lift_detections(dets, f.depth, f.camera, params)
        exact_obs, _ = lift_detections(dets, exact, f.camera, params)
        for a, b in zip(fast_obs, exact_obs, strict=True):
            assert (a is None) == (b is None)
            if a is not None:
                n += 1
                worst = max(worst, float(np.linalg.norm(a.position - b.position)))
    return n, worst


def _frames_with_raw(bag_path):
    """Frames of an unregistered bag, each with its unregistered depth and the registration."""
    from objtrack_cli.io.images import decode_depth

    out = []
    with Bag(bag_path) as b:
        src = FrameSource(b)
        assert any("registered into the colour camera" in n for n in src.streams.notes)
        topic = src.streams.depth
        raws = [
            decode_depth(b.topics[topic].msgtype, b.decode(topic, m.data))
            for m in b.messages([topic])
        ]
        for f in src:
            assert isinstance(f.depth, np.ndarray) and f.depth.shape == (f.height, f.width)
            reg = src.registration
            out.append((f, raws[src.plan[f.index][2]], reg))
    return out


def test_unregistered_tum_lifts_within_a_centimetre_of_the_exact_registration(tmp_path):
    """The real TUM cabinet as a Kinect records it by default (depth camera 2.5 cm aside)."""
    src = write_tum_bag(tmp_path / "tum", "ros2-mcap", limit=8)
    bag = with_depth_camera(src, tmp_path / "tum_depthcam")
    frames = _frames_with_raw(bag)
    assert len(frames) == 8

    def grid(f):
        return [
            Detection((x, y, x + s, y + s), 0, "thing", 0.9)
            for s in (40, 120)
            for x in range(20, f.width - s, 90)
            for y in range(20, f.height - s, 90)
        ]

    n, worst = _lift_difference(frames, grid)
    assert n > 100 and worst < 0.01


def test_unregistered_simulated_bag_lifts_within_a_centimetre(tmp_path):
    """A rendered bag (the colour camera magnifies: holes filled), with its recorded detections."""
    pytest.importorskip("pybullet")
    from objtrack_cli.io.recorded import from_topic
    from objtrack_cli.sim.simulate import SimOptions, simulate

    reg_bag = tmp_path / "sim"
    simulate(reg_bag, "ros2-mcap", SimOptions(seed=2, rate=5.0, duration=3.0, drop_rate=0))
    bag = with_depth_camera(reg_bag, tmp_path / "sim_depthcam", DepthCamera())
    frames = _frames_with_raw(bag)
    assert frames[0][2].fill_holes
    with Bag(bag) as b:
        rec = from_topic(b, "/detections/sim", None)
    n, worst = _lift_difference(frames, lambda f: rec.for_stamp(f.stamp_ns, 1_000_000) or [])
    assert n > 5 and worst < 0.01


# ---------------------------------------------------------------- pairing
def test_pairing_takes_the_nearest_depth_once_closest_first():
    rgb = np.array([100, 200, 300, 300, 400], np.int64)
    depth = np.array([205, 110, 290, 600], np.int64)
    got = pair_nearest(rgb, depth, 30)
    assert got.rgb_index.tolist() == [0, 1, 2] and got.depth_index.tolist() == [1, 0, 2]
    assert got.repeated == 1 and got.unmatched == 1  # 300 twice; 400 has nothing within 30
    # a depth between two colour stamps goes to the nearer; the other takes the next nearest
    got = pair_nearest(np.array([0, 10]), np.array([6, -5]), 15)
    assert got.rgb_index.tolist() == [0, 1] and got.depth_index.tolist() == [1, 0]
    got = pair_nearest(np.array([0, 10]), np.array([6]), 15)
    assert got.rgb_index.tolist() == [1] and got.unmatched == 1
    empty = pair_nearest(np.zeros(0, np.int64), np.zeros(0, np.int64), 5)
    assert empty.rgb_index.size == 0 and empty.unmatched == 0


def test_pairing_reaches_every_depth_within_the_tolerance():
    """Depth at -20 and -5 ms, colour at -4 and +5 ms, 30 ms apart at most: -5 goes to -4 (the
    closest pair), and +5 takes -20, the second depth before it (only one was looked at)."""
    ms = 1_000_000
    got = pair_nearest(np.array([-4, 5]) * ms, np.array([-20, -5]) * ms, 30 * ms)
    assert got.rgb_index.tolist() == [0, 1] and got.depth_index.tolist() == [1, 0]
    assert got.unmatched == 0


def test_pairing_matches_a_brute_force_of_its_rule():
    """Every pair within the tolerance, closest first (ties by colour then depth index), each
    stamp once: on random jittered streams with drops."""
    rng = np.random.default_rng(5)
    for _ in range(600):  # repeated stamps on both sides, colour unsorted
        rgb = rng.integers(0, 80, rng.integers(0, 14))
        depth = rng.integers(0, 80, rng.integers(0, 14))
        tol = int(rng.integers(0, 40))
        first = {}
        for i, r in enumerate(rgb.tolist()):
            first.setdefault(r, i)  # a repeated colour stamp is skipped
        pairs = sorted(
            (abs(int(d) - r), i, j)
            for r, i in first.items()
            for j, d in enumerate(depth)
            if abs(int(d) - r) <= tol
        )
        used_r, used_d, want = set(), set(), {}
        for _dt, i, j in pairs:
            if i not in used_r and j not in used_d:
                used_r.add(i)
                used_d.add(j)
                want[i] = j
        got = pair_nearest(rgb, depth, tol)
        assert dict(zip(got.rgb_index.tolist(), got.depth_index.tolist(), strict=True)) == want


def test_pairing_with_a_huge_tolerance_is_the_nearest_pairing():
    """A minute of tolerance at 30 Hz (every depth within reach of every frame) pairs as a
    small one does when each frame has its own depth 5 ms away."""
    rgb = np.arange(2000, dtype=np.int64) * 33_333_333
    depth = rgb[::-1] + 5_000_000
    small, huge = pair_nearest(rgb, depth, 30_000_000), pair_nearest(rgb, depth, 60 * 10**9)
    assert huge.depth_index.tolist() == small.depth_index.tolist() == list(range(1999, -1, -1))


def test_pairing_rejects_what_it_cannot_pair():
    with pytest.raises(SyncError, match="integer nanoseconds"):
        pair_nearest(np.array([0.5]), np.array([1]), 5)
    with pytest.raises(SyncError, match="1-D"):
        pair_nearest(np.zeros((2, 2), np.int64), np.array([1]), 5)
    with pytest.raises(SyncError, match="negative"):
        pair_nearest(np.array([1]), np.array([1]), -1)


# ---------------------------------------------------------------- K fixed before any frame
def test_info_and_run_agree_on_a_camera_info_of_another_resolution(tmp_path):
    """CameraInfo describes 1280x960, the images are 640x480: K is scaled once, before any
    frame, so that `info` (which reads no frame) and `run.json` report the same K."""
    from typer.testing import CliRunner

    from objtrack_cli.cli import app

    frames = tum_frames(4)
    path = tmp_path / "big_info"
    cam = "cam"
    with BagWriter(path, "ros2-mcap") as w:
        for topic, t in (
            ("/camera/rgb/image_color/compressed", "sensor_msgs/msg/CompressedImage"),
            ("/camera/depth/image", "sensor_msgs/msg/Image"),
            ("/camera/rgb/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/tf", "tf2_msgs/msg/TFMessage"),
        ):
            w.add(topic, t)
        K2 = np.array([[1070.8, 0, 640.7], [0, 1078.4, 495.7], [0, 0, 1.0]])
        for stamp, jpeg, depth, t, q in frames:
            w.write("/tf", stamp, w.tf([w.transform(stamp, "world", cam, t, q)]))
            msg = w.T["sensor_msgs/msg/CompressedImage"](
                header=w.header(stamp, cam),
                format="rgb8; jpeg compressed bgr8",
                data=np.frombuffer(jpeg, np.uint8),
            )
            w.write("/camera/rgb/image_color/compressed", stamp, msg)
            w.write("/camera/rgb/camera_info", stamp, w.camera_info(stamp, cam, K2, 1280, 960))
            w.write("/camera/depth/image", stamp, w.image(stamp, cam, depth, "32FC1"))
    with Bag(path) as b:
        before = FrameSource(b).report()
    res = CliRunner().invoke(app, ["info", str(path), "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)["objtrack"]
    dets = tmp_path / "none.jsonl"
    dets.write_text("")
    out = tmp_path / "out"
    res = CliRunner().invoke(
        app, ["run", str(path), "--detections", str(dets), "-o", str(out), "-q"]
    )
    assert res.exit_code == 0, res.output
    run = json.loads((out / "run.json").read_text())["sync"]
    assert info["intrinsics"] == run["intrinsics"] == before["intrinsics"]
    assert run["intrinsics"]["fx"] == pytest.approx(535.4) and run["image_size"] == [640, 480]
    assert any("intrinsics scaled" in n for n in info["streams"]["notes"])


# ---------------------------------------------------------------- imports, map.png
def test_frames_bags_and_pipeline_import_no_plotting_detector_or_mcap_library():
    code = (
        "import sys, objtrack_cli.io.frames, objtrack_cli.io.bags, objtrack_cli.pipeline;"
        "bad=[m for m in ('matplotlib','onnxruntime','foxglove','pybullet') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stdout + res.stderr


def test_map_png_from_the_child_process_or_drawn_here_when_it_is_gone(tmp_path):
    from objtrack_cli.plot_process import MapPlotter
    from objtrack_cli.plots import save_map_png

    traj = [[0.0, 0.0, 0.0], [1.0, 0.5, 0.0], [2.0, 0.0, 0.0]]
    save_map_png(tmp_path / "here.png", traj, [], title="t", frame="world")
    child = MapPlotter()
    child.save(tmp_path / "child.png", traj, [], title="t", frame="world")
    gone = MapPlotter()
    gone.proc.kill()
    gone.proc.wait()
    gone.save(tmp_path / "gone.png", traj, [], title="t", frame="world")
    here = (tmp_path / "here.png").read_bytes()
    assert (tmp_path / "child.png").read_bytes() == here == (tmp_path / "gone.png").read_bytes()


def test_a_low_resolution_depth_camera_covers_the_colour_image():
    """Kinect v2's depth into its HD colour magnifies 2.9x, Azure Kinect's 1.8-3.6x: forward
    projection alone leaves a lattice of points (40 % of the pixels at 2.5x) and most boxes
    without depth. Each point also covers its k x k footprint, the nearer surface winning."""
    hd, wd = 192, 256
    Kd = np.array([[210.0, 0, 127.5], [0, 210.0, 95.5], [0, 0, 1]])  # 525 / 2.5
    T = _extrinsic()
    _, xx = np.mgrid[0:hd, 0:wd]
    depth = (2.0 + 0.3 * np.sin(xx / 30)).astype(np.float32)
    depth[60:110, 100:160] = 0.9  # a box in front of the wall
    reg = DepthRegistration(Kd, KC, T, (hd, wd), (H, W))
    assert reg.splat == 3
    fast = reg(depth)
    exact = register_depth(depth, Kd, KC, T, (H, W))
    inner = (slice(40, 440), slice(40, 600))
    assert np.isnan(exact[inner]).mean() > 0.5 and np.isfinite(fast[inner]).mean() > 0.99
    # within the box's image and away from its edges: the box's depth, not the wall's
    box = np.isfinite(exact) & (np.abs(exact - 0.9) < 0.05)
    rows, cols = np.nonzero(box)
    core = (slice(rows.min() + 4, rows.max() - 4), slice(cols.min() + 4, cols.max() - 4))
    assert np.allclose(fast[core], 0.9, atol=0.05)
    # readings the exact method gives are kept, but where a nearer footprint covers them
    both = np.isfinite(exact)
    assert (fast[both] <= exact[both] * (1 + 1e-5)).all()
    assert (np.abs(exact - fast)[both] > 1e-5 * exact[both]).mean() < 0.02
