"""Lift + map time per frame on real frames: the TUM fr1/rpy desk with real YOLOX-Nano boxes.

python benchmarks/bench_lift.py [--repeats 3] [--sim]

Builds the fr1/rpy ROS2 bag from ../shared/data/tum_fr1_rpy (../shared/tools/fr1_bags.py) in a
temporary folder, runs YOLOX-Nano once on its 345 frames (640x480), keeps the decoded depth and
the detections in memory (without that data or model, or with --sim: a rendered 640x480 room
bag, `objtrack simulate`, 300 frames, with its simulated detections), then times, per frame, what `run` does between the detector and the
writers: `lift_detections` (the depth in each box -> observations) and `ObjectMap.update`, for
the paper and the default preset. Prints the median and mean per frame, detections per frame,
and the time per detection. Best of --repeats passes (a shared VM only ever adds time).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from collections import Counter
from contextlib import closing
from pathlib import Path

import numpy as np

from objtrack_cli.config import build_settings
from objtrack_cli.core.lift import lift_detections
from objtrack_cli.core.objmap import ObjectMap
from objtrack_cli.core.params import preset
from objtrack_cli.pipeline import frames_with_detections, opened, settle_up

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
FR1 = SHARED / "data" / "tum_fr1_rpy"
YOLOX = SHARED / "models" / "yolox_nano_416" / "yolox_nano_416_coco.onnx"


def frames(tmp: Path):
    subprocess.run(
        [sys.executable, str(SHARED / "tools" / "fr1_bags.py"), str(FR1), str(tmp)],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    return frames_of(tmp / "fr1_rpy_ros2", build_settings(model=str(YOLOX)))


def frames_of(bag: Path, settings):
    """The bag's frames (index, stamp, camera, depth, detections), its classes and up."""
    out = []
    with (
        opened(bag, settings) as (_, src, dets),
        closing(frames_with_detections(src, dets, Counter())) as it,
    ):
        up, stream = settle_up(preset("robust"), it)
        for f, d in stream:
            out.append((f.index, f.stamp_ns, f.camera, f.depth.copy(), d))
    return out, dets.class_names, up.vector


def sim_frames(tmp: Path):
    """A rendered room bag's frames and its recorded (simulated) detections."""
    from objtrack_cli.sim.simulate import SimOptions, simulate

    simulate(tmp / "sim", "ros2-mcap", SimOptions(seed=3, rate=10.0, duration=30.0, drop_rate=0))
    return frames_of(tmp / "sim", build_settings(detections_topic="/detections/sim"))


def time_preset(name: str, cached, names, up) -> tuple[float, float, float, float]:
    params = preset(name)
    omap = ObjectMap(params, names, up=up)
    lift_t, map_t = [], []
    for index, stamp, cam, depth, dets in cached:
        t0 = time.perf_counter()
        obs, why = lift_detections(dets, depth, cam, params, index, stamp, up)
        t1 = time.perf_counter()
        omap.update(obs, cam, frame_index=index, stamp_ns=stamp, reasons=why, depth=depth)
        t2 = time.perf_counter()
        lift_t.append(t1 - t0)
        map_t.append(t2 - t1)
    total = np.array(lift_t) + np.array(map_t)
    return (
        float(np.median(total) * 1e3),
        float(np.mean(total) * 1e3),
        float(np.mean(lift_t) * 1e3),
        float(np.mean(map_t) * 1e3),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sim", action="store_true", help="the rendered bag even with TUM data")
    args = ap.parse_args()
    sim = args.sim or not (FR1.exists() and YOLOX.exists())
    if sim and not args.sim:
        print(f"no {FR1} or {YOLOX}: a rendered bag instead")
    with tempfile.TemporaryDirectory(prefix="objtrack-lift-") as tmp:
        cached, names, up = (sim_frames if sim else frames)(Path(tmp))
    n_det = sum(len(c[4]) for c in cached) / len(cached)
    what = "simulated detections" if sim else "YOLOX-Nano, score >= 0.3"
    print(f"{len(cached)} frames, {n_det:.1f} detections per frame ({what})")
    print(
        f"{'preset':8s} {'median ms':>9s} {'mean ms':>8s} {'lift ms':>8s} {'map ms':>7s} {'us/det':>7s}"
    )
    for name in ("paper", "robust"):
        med, mean, lift, mp = min(time_preset(name, cached, names, up) for _ in range(args.repeats))
        print(f"{name:8s} {med:9.2f} {mean:8.2f} {lift:8.2f} {mp:7.2f} {1e3 * mean / n_det:7.0f}")


if __name__ == "__main__":
    main()
