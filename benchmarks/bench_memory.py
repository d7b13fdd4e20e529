"""Peak memory of `objtrack run`: a 200 MB detections file, and what a long bag keeps per frame.

python benchmarks/bench_memory.py [--mb 200] [--frames 5000,20000]

Builds, in a temporary folder, RGB-D bags of small (64x48) raw images with odometry, tf
(three transforms at three times the frame rate) and a recorded Detection2DArray topic, so
that the image bytes do not hide what objtrack keeps for each frame; then runs the installed
command in a child process for each case and reads the child's peak RSS (wait4):

1. `run BAG --detections FILE.jsonl` with a JSON Lines file of about --mb megabytes (20
   detections with 80 class probabilities on each frame's line; lines for stamps after the
   bag's end fill the file, as a detector run over a longer recording would). Target: peak
   RSS under 400 MB for 200 MB.
2. `run BAG` (recorded topic) on bags of each --frames length: the peak RSS difference over
   the frame difference is what a run keeps per frame.

To compare with another checkout, run it with PYTHONPATH=/that/checkout (the child runs
`python -m objtrack_cli` with this environment).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

K = np.array([[40.0, 0, 32], [0, 40.0, 24], [0, 0, 1]])
PERIOD_NS = 33_333_333  # 30 Hz


def stamp(i: int) -> int:
    return 10**9 + i * PERIOD_NS


def write_bag(path: Path, frames: int) -> Path:
    from objtrack_cli.io.bagwriter import BagWriter

    img = np.full((48, 64, 3), 100, np.uint8)
    depth = np.full((48, 64), 1500, np.uint16)
    with BagWriter(path, "ros2-mcap") as w:
        for topic, msgtype in (
            ("/cam/color", "sensor_msgs/msg/Image"),
            ("/cam/depth", "sensor_msgs/msg/Image"),
            ("/cam/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/odom", "nav_msgs/msg/Odometry"),
            ("/tf", "tf2_msgs/msg/TFMessage"),
            ("/dets", "vision_msgs/msg/Detection2DArray"),
        ):
            w.add(topic, msgtype)
        for i in range(frames):
            t = stamp(i)
            w.write("/cam/color", t, w.image(t, "cam", img, "rgb8"))
            w.write("/cam/depth", t, w.image(t, "cam", depth, "16UC1"))
            if i % 30 == 0:
                w.write("/cam/camera_info", t, w.camera_info(t, "cam", K, 64, 48))
            a = i * 0.002
            pose = ((np.cos(a), np.sin(a), 0.0), (0.0, 0.0, np.sin(a / 2), np.cos(a / 2)))
            w.write("/odom", t, w.odometry(t, "odom", "base", *pose))
            for k in range(3):  # tf at 90 Hz: three transforms each
                tk = t + k * PERIOD_NS // 3
                w.write(
                    "/tf",
                    tk,
                    w.tf(
                        [
                            w.transform(tk, "odom", "base_footprint", *pose),
                            w.transform(tk, "base_footprint", "base", (0, 0, 0), (0, 0, 0, 1)),
                            w.transform(tk, "base", "cam", (0, 0, 0.5), (-0.5, 0.5, -0.5, 0.5)),
                        ]
                    ),
                )
            w.write("/dets", t, w.detections(t, "cam", [(10, 10, 30, 30, 56, 0.8)]))
    return path


def write_jsonl(path: Path, frames: int, megabytes: float) -> int:
    """Lines for every frame, then lines past the bag's end up to `megabytes`; its size."""
    rng = np.random.default_rng(0)
    target = int(megabytes * 1e6)
    size, i = 0, 0
    with path.open("w") as f:
        while size < target:
            dets = []
            for _ in range(20):
                x, y = rng.uniform(0, 50), rng.uniform(0, 36)
                probs = rng.dirichlet(np.ones(80)).round(5).tolist()
                cid = int(np.argmax(probs))
                dets.append(
                    {
                        "box": [round(x, 2), round(y, 2), round(x + 10, 2), round(y + 10, 2)],
                        "class_id": cid,
                        "score": probs[cid],
                        "probs": probs,
                    }
                )
            line = json.dumps({"stamp_ns": stamp(i), "detections": dets}) + "\n"
            f.write(line)
            size += len(line)
            i += 1
    return size


def peak_rss_mib(args: list[str], cwd: Path) -> tuple[float, float, int]:
    """(peak RSS MiB, seconds, exit code) of `python -m objtrack_cli ARGS` in a child."""
    t = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "objtrack_cli", *args],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read().decode(errors="replace").strip()
    proc.stderr.close()
    code = os.waitstatus_to_exitcode(status)
    if code:
        print(f"  exit {code}: {err[-300:]}")
    return usage.ru_maxrss / 1024, time.perf_counter() - t, code


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mb", type=float, default=200.0)
    ap.add_argument("--frames", default="5000,20000")
    a = ap.parse_args()
    lengths = [int(v) for v in a.frames.split(",")]
    import objtrack_cli

    print(f"objtrack from {Path(objtrack_cli.__file__).parent}")
    with tempfile.TemporaryDirectory(prefix="objtrack-bench-memory-") as tmp:
        tmp = Path(tmp)
        bag = write_bag(tmp / "jsonl_bag", 500)
        dets = tmp / "dets.jsonl"
        size = write_jsonl(dets, 500, a.mb)
        common = ["-q", "--no-plot", "--force"]
        rss, secs, _ = peak_rss_mib(
            ["run", str(bag), "--detections", str(dets), "-o", str(tmp / "o_jsonl"), *common], tmp
        )
        print(
            f"detections file {size / 1e6:.0f} MB (500 frames in the bag): peak RSS "
            f"{rss:.0f} MiB, {secs:.1f} s (target: under 400 MB)"
        )
        peaks = []
        for n in lengths:
            bag = write_bag(tmp / f"long_{n}", n)
            rss, secs, _ = peak_rss_mib(["run", str(bag), "-o", str(tmp / f"o_{n}"), *common], tmp)
            peaks.append((n, rss))
            print(
                f"long bag, {n} frames (tf at 90 Hz, odometry, recorded detections): peak RSS {rss:.0f} MiB, {secs:.1f} s"
            )
        if len(peaks) > 1:
            (n0, r0), (n1, r1) = peaks[0], peaks[-1]
            print(
                f"kept per frame: {(r1 - r0) * 2**20 / (n1 - n0):.0f} bytes ({n0} -> {n1} frames)"
            )


if __name__ == "__main__":
    main()
