"""Per-detection map update time against map size, for both presets and reproj-iou vs iou3d.

python benchmarks/bench_map.py [--sizes 100,1000,10000,100000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from objtrack_cli.core import Camera, Detection, ObjectMap, Observation, preset


def fill(omap: ObjectMap, n: int, rng) -> None:
    cam = Camera(np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), 640, 480, np.eye(4))
    side = max(10.0, np.sqrt(n) * 1.5)
    pts = np.column_stack(
        [rng.uniform(-side, side, n), rng.uniform(-side, side, n), rng.uniform(0.5, 30, n)]
    )
    for i, p in enumerate(pts):
        det = Detection((0, 0, 10, 10), 0, "chair", 0.5)
        obs = Observation(det, p, float(p[2]), (0.4, 0.4), i, i, (0, 0, 10, 10))
        omap._insert(obs, 0.5, 0.5, 0.5, cam)


def bench(name: str, assoc: str, n: int, reps: int = 300) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    params = preset(name).with_(association=assoc, merge_duplicates=False)
    omap = ObjectMap(params)
    fill(omap, n, rng)
    cam = Camera(np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), 640, 480, np.eye(4))
    times = []
    for i in range(reps):
        z = rng.uniform(1, 5)
        x, y = rng.uniform(-1, 1, 2)
        u, v = 320 + 500 * x / z, 240 + 500 * y / z
        det = Detection((u - 40, v - 40, u + 40, v + 40), 0, "chair", float(rng.uniform(0.3, 0.9)))
        obs = Observation(det, np.array([x, y, z]), z, (80 * z / 500, 80 * z / 500), i, i, det.box)
        t = time.perf_counter()
        omap.update([obs], cam, frame_index=i, stamp_ns=i)
        times.append(time.perf_counter() - t)
    t = np.array(times) * 1e6
    return float(np.median(t)), float(np.percentile(t, 99))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="100,1000,10000,100000")
    sizes = [int(s) for s in ap.parse_args().sizes.split(",")]
    print(f"{'preset':8s} {'association':12s} {'objects':>8s} {'median us':>10s} {'p99 us':>8s}")
    res = {}
    for name, native in (("paper", "reproj-iou"), ("robust", "hybrid")):
        for assoc in (native, "iou3d"):
            for n in sizes:
                med, p99 = bench(name, assoc, n)
                res[(name, assoc, n)] = med
                print(f"{name:8s} {assoc:12s} {n:8d} {med:10.1f} {p99:8.1f}")
    for name, native in (("paper", "reproj-iou"), ("robust", "hybrid")):
        if 1000 in sizes and sizes[-1] > 1000:
            print(
                f"{name}: growth {sizes[-1]} / 1000 objects = {res[(name, native, sizes[-1])] / res[(name, native, 1000)]:.2f}x"
            )
        print(
            f"{name}: iou3d / {native} at {sizes[-1]} objects = {res[(name, 'iou3d', sizes[-1])] / res[(name, native, sizes[-1])]:.2f}x"
        )


if __name__ == "__main__":
    main()
