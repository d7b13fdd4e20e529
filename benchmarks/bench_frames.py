"""Frames/s of the frame iterator against a bare rosbags read + decode loop of the same bag.

python benchmarks/bench_frames.py BAG     (e.g. a bag from `objtrack simulate`, 640x480)
"""

from __future__ import annotations

import sys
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
    path = Path(sys.argv[1])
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
