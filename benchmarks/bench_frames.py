"""Frames/s of the frame iterator against a bare rosbags read + decode loop of the same bag.

python benchmarks/bench_frames.py [BAG]

BAG: any RGB-D bag; without one, a 640x480 room-loop bag of 300 frames (JPEG colour, 16UC1
depth, odometry, tf) is rendered by `objtrack simulate` into a temporary folder, once as ROS2
MCAP and once as ROS2 sqlite3. Bag opening is included in both timings.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from objtrack_cli.io.bags import Bag
from objtrack_cli.io.frames import FrameSource
from objtrack_cli.io.images import decode_color, decode_depth


def bare(path) -> tuple[int, float]:
    from rosbags.highlevel import AnyReader

    from objtrack_cli.io.bags import default_typestore

    t = time.perf_counter()
    n = 0
    with AnyReader([path], default_typestore=default_typestore()) as r:
        conns = [
            c
            for c in r.connections
            if c.msgtype.startswith("sensor_msgs/msg/") and "Image" in c.msgtype
        ]
        for c, _, raw in r.messages(connections=conns):
            msg = r.deserialize(raw, c.msgtype)
            (decode_depth if "depth" in c.topic else decode_color)(c.msgtype, msg)
            n += "depth" not in c.topic
    return n, time.perf_counter() - t


def ours(path, rgb: bool) -> tuple[int, float]:
    t = time.perf_counter()
    n = 0
    with Bag(path) as b:
        for f in FrameSource(b):
            _ = f.depth
            if rgb:
                _ = f.bgr
            n += 1
    return n, time.perf_counter() - t


def main() -> None:
    if len(sys.argv) > 1:
        measure(Path(sys.argv[1]))
        return
    from objtrack_cli.sim.simulate import SimOptions, simulate

    with tempfile.TemporaryDirectory(prefix="objtrack-bench-frames-") as tmp:
        for fmt in ("ros2-mcap", "ros2-db3"):
            bag = Path(tmp) / fmt
            simulate(bag, fmt, SimOptions(seed=5, rate=10.0, duration=30.0, drop_rate=0))
            print(f"{fmt}, 640x480, 300 frames:")
            measure(bag)


def measure(path: Path) -> None:
    nb, tb = bare(path)
    n1, t1 = ours(path, True)
    n2, t2 = ours(path, False)
    print(f"bare rosbags loop: {nb / tb:.1f} frames/s")
    print(
        f"iterator with RGB: {n1 / t1:.1f} frames/s  (time ratio {t1 / tb:.2f}x of the bare loop)"
    )
    print(f"iterator, depth+pose only: {n2 / t2:.1f} frames/s  (time ratio {t2 / tb:.2f}x)")


if __name__ == "__main__":
    main()
