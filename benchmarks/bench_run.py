"""Frames per second of `objtrack run` on a 640x480 bag, and what the pipeline adds to a detector.

python benchmarks/bench_run.py [--frames 300] [--repeats 3]

Renders a 640x480 room-loop bag (JPEG colour, 16UC1 depth, simulated detections recorded as a
vision_msgs topic) into a temporary folder, then times the whole `run` job (read, decode,
sync, lift, map, decisions.jsonl, objtrack.mcap, objects.json, run.json, map.png):
- replaying the recorded detections (target >= 100 frames/s: the map and writers are not
  the bottleneck);
- with the real YOLOX-Nano model (../shared/models/), against the detector's own time per
  frame on the same images, run serially (preprocess, network, decode) in a loop (target:
  run adds at most 15%). In the run, reading, image decoding and the detector's
  preprocessing of the next frames run in one thread, the network in a second, and the
  lift, map and writers of the frame before on the main thread, all at once.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from objtrack_cli.config import build_settings
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.detectors import load_detector
from objtrack_cli.io.frames import FrameSource
from objtrack_cli.pipeline import OutputOptions, run_bag
from objtrack_cli.sim.simulate import SimOptions, simulate

SHARED = Path(__file__).resolve().parents[2] / "shared"
MODEL = SHARED / "models" / "yolox_nano_416" / "yolox_nano_416_coco.onnx"


def timed_run(bag: Path, out: Path, settings, repeats: int) -> tuple[float, dict, dict]:
    """Best wall time of `repeats` runs, its summary, and its run.json."""
    best, summary, run = np.inf, {}, {}
    for _ in range(repeats):
        t = time.perf_counter()
        got = run_bag(bag, out, settings, OutputOptions(force=True))
        wall = time.perf_counter() - t
        if wall < best:
            best, summary = wall, got
            run = json.loads((out / "run.json").read_text())
    n = summary["frames"]
    stages = run["timings_s"]
    print(
        "  stages: "
        + ", ".join(
            f"{k[:-2]} {v:.2f} s"
            if k in ("setup_s", "plot_s")
            else f"{k[:-2]} {1000 * v / n:.2f} ms/frame"
            for k, v in stages.items()
        )
    )
    return best, summary, run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames to render (at 10 Hz)")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="objtrack-bench-run-") as tmp:
        bag = Path(tmp) / "room_640"
        simulate(
            bag, "ros2-mcap", SimOptions(seed=3, rate=10.0, duration=args.frames / 10, drop_rate=0)
        )
        replay = build_settings(detections_topic="/detections/sim")
        secs, summary, _ = timed_run(bag, Path(tmp) / "out_replay", replay, args.repeats)
        n = summary["frames"]
        print(
            f"replay recorded detections: {n} frames 640x480 in {secs:.2f} s = "
            f"{n / secs:.1f} frames/s ({summary['detections']} detections, "
            f"{summary['objects']} objects)"
        )
        if not MODEL.exists():
            print(f"YOLOX-Nano: skipped, no model at {MODEL}")
            return
        # The detector alone on the same images, decoded beforehand (best of --repeats).
        det = load_detector(MODEL)
        with Bag(bag) as b:
            images = [f.bgr for f in FrameSource(b, replay.streams)]
        det(images[0])
        det_s = np.inf
        for _ in range(args.repeats):
            t = time.perf_counter()
            for img in images:
                det(img)
            det_s = min(det_s, (time.perf_counter() - t) / len(images))
        with_model = build_settings(model=str(MODEL))
        secs, summary, run = timed_run(bag, Path(tmp) / "out_model", with_model, args.repeats)
        n = summary["frames"]
        per = secs / n
        t = run["timings_s"]
        d = run["detector_timing_s"]
        print(
            f"YOLOX-Nano alone (same images, decoded beforehand): {1000 * det_s:.1f} ms/frame\n"
            f"objtrack run with it: {1000 * per:.1f} ms/frame overall ({n / secs:.1f} frames/s, "
            f"start-up and map.png included): {100 * (per / det_s - 1):+.0f}% on the detector alone\n"
            f"  network thread, per frame: network and decoding {1000 * t['detect_s'] / n:.1f} ms\n"
            f"  main thread, per frame: lift and map {1000 * t['map_s'] / n:.2f} ms, writers "
            f"{1000 * t['write_s'] / n:.2f} ms, waiting for a frame and its detections "
            f"{1000 * t['read_s'] / n:.2f} ms\n"
            f"  read-ahead thread, per frame: the detector's preprocessing {1000 * d['pre'] / n:.2f} ms "
            f"(besides reading the bag and decoding the images)\n"
            f"  once per run: start-up {t['setup_s']:.2f} s, map.png {t['plot_s']:.2f} s"
        )
        print(f"(python {sys.version.split()[0]}, single process)")


if __name__ == "__main__":
    main()
