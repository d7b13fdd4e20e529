"""Shared fixtures: the installed objtrack, paths into ../shared (skipped with a reason where
absent) and bag builders.

The tests exercise objtrack as installed: `python -m pytest` from the checkout puts the
checkout first on sys.path, where `import objtrack_cli` would find the source tree instead
of the installed package (and miss a file the wheel lacks). It is taken off here, before
anything imports objtrack_cli; with an editable install the package is the checkout anyway.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(os.path.abspath(p or ".")).resolve() != ROOT]
# (only under pytest: a benchmark may import the bag builders below after objtrack_cli)
assert "_pytest" not in sys.modules or "objtrack_cli" not in sys.modules, (
    "objtrack_cli was imported before tests/conftest.py"
)

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from objtrack_cli.io.bagwriter import BagWriter  # noqa: E402

SHARED = ROOT.parent / "shared"
TUM = SHARED / "data" / "tum_fr3_cabinet"
FIXTURES = SHARED / "fixtures" / "bags"
MODELS = SHARED / "models"
YOLOX = MODELS / "yolox_nano_416" / "yolox_nano_416_coco.onnx"
PICODET = MODELS / "picodet_s_320" / "picodet_s_320_coco.onnx"
TUM_K = np.array([[535.4, 0, 320.1], [0, 539.2, 247.6], [0, 0, 1.0]])


def run_checked(bag, out, *extra, code=0):
    """`objtrack run BAG -o OUT -q --no-plot EXTRA`: the exit `code` and no traceback; a failure
    leaves no OUT and says so in one line; a success gives its run.json."""
    import json

    from typer.testing import CliRunner

    from objtrack_cli.cli import app

    args = ["run", str(bag), "-o", str(out), "-q", "--no-plot", *map(str, extra)]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    if code:
        assert not out.exists() and res.output.strip().count("\n") == 0, res.output
        return None
    return json.loads((out / "run.json").read_text())


def fails(args, code: int, *words: str, out: Path | None = None):
    """Run the CLI expecting exit `code`, the given words, no traceback and no `out` left."""
    from typer.testing import CliRunner

    from objtrack_cli.cli import app

    res = CliRunner().invoke(app, [str(a) for a in args])
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    for w in words:
        assert w in res.output, res.output
    if out is not None:
        assert not out.exists()
    return res


def objtrack_command() -> list[str]:
    """The installed `objtrack` console script (beside this Python), as a user runs it."""
    script = shutil.which("objtrack", path=str(Path(sys.executable).parent))
    if script is None:
        pytest.fail(f"no objtrack console script beside {sys.executable}: is objtrack installed?")
    return [script]


def objtrack(*args, cwd: Path, timeout: float = 300, env: dict | None = None, **kw):
    """Run the installed command (outside the checkout: `cwd` is a test folder)."""
    return subprocess.run(
        [*objtrack_command(), *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "COLUMNS": "80", **(env or {})},
        **kw,
    )


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"{path} is absent (../shared is not beside the project)")
    return path


def tum_frames(limit: int | None = None):
    """(stamp_ns, jpeg bytes, depth metres float32, t, q) of the real TUM sequence."""
    need(TUM)
    rows = [
        line.split()
        for line in (TUM / "truth_cam_poses.txt").read_text().splitlines()
        if line.strip()
    ]
    out = []
    for i, row in enumerate(rows[:limit]):
        stamp = round(float(row[0]) * 1e9)
        jpeg = (TUM / "raw_imgs" / f"{i:04d}_rgb_raw.jpg").read_bytes()
        raw = cv2.imread(str(TUM / "depth_imgs" / f"{i:04d}_depth_raw.png"), cv2.IMREAD_UNCHANGED)
        depth = raw.astype(np.float32) / np.float32(5000.0)
        out.append((stamp, jpeg, depth, [float(v) for v in row[1:4]], [float(v) for v in row[4:8]]))
    return out


def write_tum_bag(
    path: Path,
    fmt: str,
    limit: int | None = None,
    depth_offset_ns: int = 10_000_000,
    pose: str = "tf",
) -> Path:
    """A bag as a Kinect robot would record it: JPEG colour, 32FC1 depth, CameraInfo, tf or a pose topic."""
    frames = tum_frames(limit)
    cam = "openni_rgb_optical_frame"
    with BagWriter(path, fmt) as w:
        w.add("/camera/rgb/image_color/compressed", "sensor_msgs/msg/CompressedImage")
        w.add("/camera/depth/image", "sensor_msgs/msg/Image")
        w.add("/camera/rgb/camera_info", "sensor_msgs/msg/CameraInfo")
        if pose == "tf":
            w.add("/tf", "tf2_msgs/msg/TFMessage")
        else:
            w.add("camera_pose", "geometry_msgs/msg/PoseStamped")
        for stamp, jpeg, depth, t, q in frames:
            if pose == "tf":
                w.write("/tf", stamp, w.tf([w.transform(stamp, "world", cam, t, q)]))
            else:
                w.write("camera_pose", stamp, w.pose_stamped(stamp, "world", t, q))
            msg = w.T["sensor_msgs/msg/CompressedImage"](
                header=w.header(stamp, cam),
                format="rgb8; jpeg compressed bgr8",
                data=np.frombuffer(jpeg, np.uint8),
            )
            w.write("/camera/rgb/image_color/compressed", stamp, msg)
            w.write("/camera/rgb/camera_info", stamp, w.camera_info(stamp, cam, TUM_K, 640, 480))
            ds = stamp + depth_offset_ns
            w.write("/camera/depth/image", ds, w.image(ds, cam, depth, "32FC1"))
    return path


def bag_path(tmp_path: Path, fmt: str, name: str = "bag") -> Path:
    return tmp_path / (f"{name}.bag" if fmt == "ros1" else name)


@pytest.fixture(scope="session")
def tum_bag(tmp_path_factory) -> Path:
    """The whole real TUM sequence as a ROS2 MCAP bag (built once per test session)."""
    return write_tum_bag(tmp_path_factory.mktemp("tum") / "tum_cabinet", "ros2-mcap")
