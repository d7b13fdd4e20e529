"""Render scenarios with pybullet's TinyRenderer and write them as ordinary robot bags."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from objtrack_cli.core.poses import matrix_to_quat
from objtrack_cli.errors import ConfigError
from objtrack_cli.io.bagwriter import BagWriter
from objtrack_cli.io.labels import COCO80
from objtrack_cli.sim.detector import SimDetectorParams, simulate_detections
from objtrack_cli.sim.scene import OBJECT_CLASSES, SceneBuilder

SCENARIOS = ("paper-approach", "room-loop", "kitchen")
# Camera height (m) and downward pitch (deg) of each scenario, unless SimOptions says otherwise:
# a ground robot's camera looks level; in the kitchen a person-height camera looks down at the
# table, as a hand-held or mobile-manipulator camera would.
SCENARIO_CAMERA = {"paper-approach": (0.4, 0.0), "room-loop": (0.4, 0.0), "kitchen": (1.2, 20.0)}
# Ground robot base (x forward, y left, z up) -> optical frame (x right, y down, z forward).
R_BASE_OPTICAL = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)


@dataclass(frozen=True)
class SimOptions:
    scenario: str = "room-loop"
    seed: int = 0
    objects: int = 0  # 0: the scenario's own count
    width: int = 640
    height: int = 480
    fov_y: float = 45.0
    rate: float = 30.0
    odom_rate: float = 50.0
    duration: float = 0.0  # 0: the scenario's own
    camera_height: float | None = None  # metres; None: the scenario's own (SCENARIO_CAMERA)
    camera_pitch: float | None = None  # degrees down; None: the scenario's own
    noise: bool = True
    odom_drift: float = 0.02  # m per sqrt(s) random walk on x, y
    yaw_drift: float = 0.01  # rad per sqrt(s)
    depth_noise: float = 1.0  # scale of the Kinect-like sigma(z) = 1.2 mm + 1.9 mm (z - 0.4)^2
    depth_offset_ms: float = 5.0
    drop_rate: float = 0.01
    jpeg_quality: int = 90
    raw_rgb: bool = False
    compress: bool = False
    detector: SimDetectorParams = field(default_factory=SimDetectorParams)


def scenario_path(
    opts: SimOptions, rng
) -> tuple[list[tuple[str, float, float, float]], list[tuple[float, float, float]]]:
    """Objects (class, x, y, yaw) and robot base poses (x, y, yaw) at the image rate."""
    dt = 1.0 / opts.rate
    if opts.scenario == "paper-approach":
        target = ("chair", 0.0, 0.0, math.pi / 2)
        objs = [
            target,
            ("tv", -1.4, 0.9, -math.pi / 2),
            ("potted plant", 1.3, 1.0, 0.0),
            ("couch", 0.0, 2.2, math.pi),
            ("bottle", -0.9, -0.2, 0.0),
        ]
        extra = max(opts.objects - len(objs), 0)
        poses = []
        speed = 0.3
        for heading in (-45.0, 0.0, 45.0):
            a = math.radians(heading)
            # Approach direction: from the -y side, rotated by the heading.
            d0, d1 = 3.0, 0.3
            steps = (
                int((d0 - d1) / speed / dt) if not opts.duration else int(opts.duration / 3 / dt)
            )
            for k in range(steps + 1):
                d = d0 - (d0 - d1) * k / max(steps, 1)
                ang = -math.pi / 2 + a
                x, y = d * math.cos(ang), d * math.sin(ang)
                poses.append((x, y, ang + math.pi))
    elif opts.scenario == "kitchen":
        objs, poses = _kitchen(opts, rng, dt)
        extra = 0
    elif opts.scenario == "room-loop":
        n = opts.objects or int(rng.integers(8, 11))
        objs = []
        radius = 2.4
        classes = list(OBJECT_CLASSES)
        for i in range(n):
            ang = 2 * math.pi * i / n + rng.uniform(-0.1, 0.1)
            cls = classes[i % len(classes)] if n <= 40 else classes[int(rng.integers(len(classes)))]
            r = radius + rng.uniform(-0.3, 0.3) if n <= 40 else rng.uniform(1.0, radius + 0.8)
            objs.append(
                (
                    cls,
                    r * math.cos(ang),
                    r * math.sin(ang),
                    ang + math.pi / 2 + rng.uniform(-0.4, 0.4),
                )
            )
        poses = _two_loops(
            opts,
            dt,
            lambda phase, d: (math.cos(phase), math.sin(phase), phase + d * math.pi / 2 - d * 1.0),
        )
    else:
        raise ConfigError(
            f"unknown --scenario {opts.scenario!r}; choose one of {', '.join(SCENARIOS)}"
        )
    if opts.scenario == "paper-approach" and extra:
        for i in range(extra):
            ang = rng.uniform(0, 2 * math.pi)
            objs.append(
                (
                    OBJECT_CLASSES[i % len(OBJECT_CLASSES)],
                    3.5 * math.cos(ang),
                    3.5 * math.sin(ang),
                    ang,
                )
            )
    return objs, poses


def _kitchen(opts: SimOptions, rng, dt: float):
    """A long table with books, cups and a keyboard on it and chairs tucked under it, two
    screens on a counter by the wall; the camera goes twice round the table, once each way.

    Objects are (class, x, y, yaw, z): the things on the table stand on its top (z 0.75). The
    table and the counter are placed by `_place_kitchen`, which knows their shapes."""
    top = 0.75
    jitter = lambda: float(rng.uniform(-0.05, 0.05))  # noqa: E731
    objs = [
        ("book", -0.85 + jitter(), 0.18, float(rng.uniform(-0.5, 0.5)), top),
        ("book", 0.25 + jitter(), -0.2, float(rng.uniform(-0.5, 0.5)), top),
        ("book", 0.95 + jitter(), 0.2, float(rng.uniform(-0.5, 0.5)), top),
        ("cup", -0.45 + jitter(), -0.18, 0.0, top),
        ("cup", 0.6 + jitter(), 0.12, 0.0, top),
        ("cup", 1.05 + jitter(), -0.22, 0.0, top),
        ("keyboard", -0.1 + jitter(), 0.2, float(rng.uniform(-0.2, 0.2)), top),
    ]
    # Chairs tucked under both long sides, backs out (a chair's back is at its local -y).
    for cx in (-0.8, 0.0, 0.8):
        objs.append(("chair", cx + jitter(), 0.58, math.pi, 0.0))
    for cx in (-0.4, 0.4):
        objs.append(("chair", cx + jitter(), -0.58, 0.0, 0.0))
    # Two screens on the counter against the north wall, facing the table (screen at local +y).
    for sx in (-0.7, 0.7):
        objs.append(("tv", sx, 2.75, math.pi, 0.6))

    def place(phase: float, _direction: int) -> tuple[float, float, float]:
        phase -= math.pi / 2  # start south of the table
        x, y = 2.1 * math.cos(phase), 1.45 * math.sin(phase)
        # Look at the table, sweeping a little to each side so things cross the image.
        return x, y, math.atan2(-y, -x) + 0.35 * math.sin(3 * phase)

    return objs, _two_loops(opts, dt, place)


def _two_loops(opts: SimOptions, dt: float, place) -> list[tuple[float, float, float]]:
    """Base poses at the image rate going twice round, once each way (half the duration
    each, 20 s by default): `place(phase, direction)` gives (x, y, heading) at a phase."""
    period = opts.duration / 2 if opts.duration else 20.0
    poses = []
    for k in range(int(2 * period / dt)):
        t = k * dt
        direction = 1 if t < period else -1
        poses.append(place(2 * math.pi * t / period * direction, direction))
    return poses


def _camera(opts: SimOptions) -> tuple[float, float]:
    h, pitch = SCENARIO_CAMERA.get(opts.scenario, (0.4, 0.0))
    return (
        h if opts.camera_height is None else opts.camera_height,
        pitch if opts.camera_pitch is None else opts.camera_pitch,
    )


def _base_optical(pitch_deg: float) -> np.ndarray:
    """Base -> optical rotation of a camera pitched down by `pitch_deg` about the base's y."""
    a = math.radians(pitch_deg)
    Ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    return Ry @ R_BASE_OPTICAL


def _base_to_T(x, y, yaw, h, R_bc: np.ndarray = R_BASE_OPTICAL) -> np.ndarray:
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    R_wb = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    T[:3, :3] = R_wb @ R_bc
    T[:3, 3] = [x, y, h]
    return T


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def simulate(
    out: Path,
    fmt: str,
    opts: SimOptions,
    model: str | None = None,
    progress=None,
    gt_path: Path | None = None,
) -> dict:
    """Render, detect, and write the bag plus its ground-truth sidecar (`gt_path`, by default
    `<bag>.gt.json`)."""
    try:
        p = _quiet_import()
        import pybullet_data
    except ImportError as err:
        raise ConfigError("objtrack simulate needs pybullet: pip install 'objtrack[sim]'") from err
    rng = np.random.default_rng(opts.seed)
    objs, base_poses = scenario_path(opts, rng)
    client = p.connect(p.DIRECT)
    try:
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
        pc = _Client(p, client)
        scene = SceneBuilder(pc)
        half = 4.0 if len(objs) <= 40 else max(4.0, math.sqrt(len(objs)) * 0.6)
        scene.room(half, opts.seed)
        if opts.scenario == "kitchen":
            scene.long_table(0.0, 0.0, 2.6, 0.9)
            scene.counter(0.0, 2.75, 2.6, 0.6, 0.6)
        placed = [scene.add(cls, x, y, yaw, *z) for cls, x, y, yaw, *z in objs]
        # A cup and a book on the table when there is one: small things on big things.
        for o in list(placed):
            if o.class_name == "dining table" and opts.scenario == "room-loop":
                cx, cy = (o.aabb[0][:2] + o.aabb[1][:2]) / 2
                placed.append(scene.add("cup", cx + 0.3, cy, 0.0, z=0.626))
                placed.append(scene.add("book", cx - 0.3, cy + 0.1, 0.3, z=0.626))
        gt_path = Path(gt_path) if gt_path is not None else gt_path_for(out)
        return _render_and_write(pc, scene, base_poses, out, gt_path, fmt, opts, model, progress)
    finally:
        p.disconnect(client)


def _quiet_import():
    """pybullet prints its build time when imported; keep stdout and stderr clean (--json, -q)."""
    import os
    import sys

    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}  # it writes to either, depending on the build
    try:
        with open(os.devnull, "w") as devnull:
            for fd in saved:
                os.dup2(devnull.fileno(), fd)
            import ctypes

            import pybullet

            ctypes.CDLL(None).fflush(None)  # the C library's buffer goes to /dev/null too
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
    return pybullet


class _Client:
    """pybullet calls bound to one physics client."""

    def __init__(self, p, client) -> None:
        self._p, self._c = p, client
        for name in (
            "GEOM_BOX",
            "GEOM_CYLINDER",
            "GEOM_SPHERE",
            "ER_TINY_RENDERER",
            "ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX",
        ):
            setattr(self, name, getattr(p, name))
        self.getQuaternionFromEuler = p.getQuaternionFromEuler

    def __getattr__(self, name):
        fn = getattr(self._p, name)
        return lambda *a, **k: fn(*a, physicsClientId=self._c, **k)


def _render_and_write(
    p,
    scene: SceneBuilder,
    base_poses,
    out: Path,
    gt_path: Path,
    fmt: str,
    opts: SimOptions,
    model,
    progress,
) -> dict:
    W, H = opts.width, opts.height
    f = (H / 2) / math.tan(math.radians(opts.fov_y) / 2)
    K = np.array([[f, 0, W / 2], [0, f, H / 2 - 1], [0, 0, 1.0]])  # TinyRenderer's principal point
    near, far = 0.05, 12.0
    proj = p.computeProjectionMatrixFOV(fov=opts.fov_y, aspect=W / H, nearVal=near, farVal=far)
    rng = np.random.default_rng(opts.seed + 1)
    det_rng = np.random.default_rng(opts.seed + 2)
    dt = 1.0 / opts.rate
    t0 = 1_700_000_000_000_000_000
    names = {o.id: o.class_name for o in scene.objects}
    detector = None
    if model:
        from objtrack_cli.io.detectors import load_detector

        detector = load_detector(model)
    # Odometry: the true base path plus a random-walk drift, at odom_rate.
    n_img = len(base_poses)
    duration = n_img * dt
    n_odom = int(duration * opts.odom_rate) + 2
    odom_t = np.arange(n_odom) / opts.odom_rate
    img_t = np.arange(n_img) * dt
    true_xyyaw = np.array(base_poses)
    interp = np.column_stack([np.interp(odom_t, img_t, true_xyyaw[:, i]) for i in range(3)])
    if opts.noise:
        step = np.sqrt(1.0 / opts.odom_rate)
        drift = np.cumsum(
            rng.normal(0, 1, (n_odom, 3))
            * step
            * np.array([opts.odom_drift, opts.odom_drift, opts.yaw_drift]),
            axis=0,
        )
        drift -= drift[0]
    else:
        drift = np.zeros((n_odom, 3))
    # The drift rotates with the path (dead-reckoning error accumulates in the world).
    odom = interp + drift
    height, pitch = _camera(opts)
    cam_t = (0.05, 0.0, height)
    R_bc = _base_optical(pitch)
    gt_frames = []
    det_topic_model = f"/detections/{Path(model).stem}" if model else None
    with BagWriter(out, fmt, compress=opts.compress) as w:
        rgb_topic = (
            "/camera/color/image_raw" if opts.raw_rgb else "/camera/color/image_raw/compressed"
        )
        w.add(
            rgb_topic,
            "sensor_msgs/msg/Image" if opts.raw_rgb else "sensor_msgs/msg/CompressedImage",
        )
        w.add("/camera/depth/image_raw", "sensor_msgs/msg/Image")
        w.add("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo")
        w.add("/odom", "nav_msgs/msg/Odometry")
        w.add("/tf", "tf2_msgs/msg/TFMessage")
        w.add("/tf_static", "tf2_msgs/msg/TFMessage")
        w.add("/detections/sim", "vision_msgs/msg/Detection2DArray")
        w.add("/ground_truth", "std_msgs/msg/String")
        if det_topic_model:
            w.add(det_topic_model, "vision_msgs/msg/Detection2DArray")
        q_opt = matrix_to_quat(R_bc)
        w.write(
            "/tf_static",
            t0,
            w.tf([w.transform(t0, "base_link", "camera_color_optical_frame", cam_t, q_opt)]),
        )
        gt_objects = [
            {
                "id": o.id,
                "class": o.class_name,
                "aabb": o.aabb.round(4).tolist(),
                "center": ((o.aabb[0] + o.aabb[1]) / 2).round(4).tolist(),
            }
            for o in scene.objects
        ]
        w.write(
            "/ground_truth",
            t0,
            w.string(
                json.dumps(
                    {
                        "written_by": "objtrack simulate",
                        "world_frame": "odom",
                        "objects": gt_objects,
                    }
                )
            ),
        )
        odom_i = 0
        for k, (x, y, yaw) in enumerate(base_poses):
            stamp = t0 + round(img_t[k] * 1e9)
            while odom_i < n_odom and odom_t[odom_i] <= img_t[k] + 1e-9:
                ot = t0 + round(odom_t[odom_i] * 1e9)
                ox, oy, oyaw = odom[odom_i]
                q = _yaw_quat(oyaw)
                w.write("/odom", ot, w.odometry(ot, "odom", "base_link", (ox, oy, 0.0), q))
                w.write("/tf", ot, w.tf([w.transform(ot, "odom", "base_link", (ox, oy, 0.0), q)]))
                odom_i += 1
            # True camera pose for rendering.
            c, s = math.cos(yaw), math.sin(yaw)
            T = _base_to_T(x + c * cam_t[0], y + s * cam_t[0], yaw, cam_t[2], R_bc)
            R = T[:3, :3]
            eye = T[:3, 3]
            view = p.computeViewMatrix(
                cameraEyePosition=eye.tolist(),
                cameraTargetPosition=(eye + R[:, 2]).tolist(),
                cameraUpVector=(-R[:, 1]).tolist(),
            )
            _, _, rgba, zbuf, seg = p.getCameraImage(
                W, H, viewMatrix=view, projectionMatrix=proj, renderer=p.ER_TINY_RENDERER, shadow=0
            )
            rgba = np.asarray(rgba, np.uint8).reshape(H, W, 4)
            zbuf = np.asarray(zbuf, np.float32).reshape(H, W)
            seg = np.asarray(seg, np.int64).reshape(H, W)
            depth = far * near / (far - (far - near) * zbuf)
            depth[zbuf >= 1.0] = np.nan
            obj_seg = np.zeros((H, W), np.int32)
            for body, oid in scene.body_to_object.items():
                obj_seg[(seg & ((1 << 24) - 1)) == body] = oid
            visible = sorted(int(v) for v in np.unique(obj_seg) if v)
            gt_frames.append(
                {"stamp_ns": stamp, "visible": visible, "camera_pose": T.round(6).tolist()}
            )
            if opts.noise and rng.random() < opts.drop_rate:
                continue  # a dropped frame: nothing recorded
            bgr = np.ascontiguousarray(rgba[..., 2::-1])
            noisy = depth.copy()
            if opts.noise:
                sigma = (0.0012 + 0.0019 * (np.nan_to_num(depth) - 0.4) ** 2) * opts.depth_noise
                noisy = depth + rng.normal(0, 1, depth.shape).astype(np.float32) * sigma.astype(
                    np.float32
                )
            mm = np.nan_to_num(np.round(noisy * 1000), nan=0).clip(0, 65535).astype(np.uint16)
            if opts.raw_rgb:
                w.write(
                    rgb_topic,
                    stamp,
                    w.image(stamp, "camera_color_optical_frame", bgr[..., ::-1], "rgb8"),
                )
            else:
                w.write(
                    rgb_topic,
                    stamp,
                    w.compressed(
                        stamp,
                        "camera_color_optical_frame",
                        bgr,
                        "rgb8; jpeg compressed bgr8",
                        opts.jpeg_quality,
                    ),
                )
            ds = stamp + (int(opts.depth_offset_ms * 1e6 + rng.normal(0, 1e6)) if opts.noise else 0)
            w.write(
                "/camera/depth/image_raw",
                ds,
                w.image(ds, "camera_color_optical_frame", mm, "16UC1"),
            )
            w.write(
                "/camera/color/camera_info",
                stamp,
                w.camera_info(stamp, "camera_color_optical_frame", K, W, H),
            )
            sim = simulate_detections(obj_seg, depth, names, opts.detector, det_rng, list(COCO80))
            w.write(
                "/detections/sim",
                stamp,
                w.detections(
                    stamp, "camera_color_optical_frame", [(*d[:4], d[4], d[5]) for d in sim]
                ),
            )
            if detector is not None:
                real = detector(bgr)
                w.write(
                    det_topic_model,
                    stamp,
                    w.detections(
                        stamp,
                        "camera_color_optical_frame",
                        [(*d.box, d.class_name, d.score) for d in real],
                        names=detector.class_names,
                    ),
                )
            if progress:
                progress(k + 1, n_img)
    gt = {
        "written_by": "objtrack simulate",
        "world_frame": "odom",
        "note": "world = odom at t0; odometry drifts from it when noise is on",
        "scenario": opts.scenario,
        "options": {k: v for k, v in asdict(opts).items()},
        "intrinsics": {"fx": f, "fy": f, "cx": W / 2, "cy": H / 2 - 1},
        "objects": gt_objects,
        "frames": gt_frames,
    }
    gt_path.write_text(json.dumps(gt, indent=1) + "\n")
    return {
        "bag": str(out),
        "ground_truth": str(gt_path),
        "frames": n_img,
        "objects": len(gt_objects),
    }


def gt_path_for(bag: Path) -> Path:
    bag = Path(bag)
    return bag.with_name(bag.name + ".gt.json")
