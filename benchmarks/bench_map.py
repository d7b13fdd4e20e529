"""Per-detection map update time against map size: the paper (reproj-iou, and iou3d) and the
robust default (geometric association on 3D boxes, and the older hybrid).

python benchmarks/bench_map.py [--sizes 100,1000,10000,100000] [--reps 300] [--per-frame 4]
                               [--repeats 3]

Two layouts of the stored objects, because the nearest-neighbour search behaves differently:
- building: objects on floors of a building (about one per 2 m^2, heights 0-2 m per floor);
  each frame looks at a stored object from 1-4 m away and detects it and the stored objects
  around it that are in view (up to --per-frame), each either re-observed with a few
  centimetres of noise (70%, the common case in a run) or displaced into a new object (30%);
- sparse: objects scattered through a volume hundreds of metres wide, and every detection
  falls in a small region in front of a fixed camera, far from all of them: the neighbours
  a detection meets are the objects earlier detections made there (a dense cluster).
Timed is one `ObjectMap.update` call per frame, as `run` makes them; reported is that time
divided by the frame's detections. Observations carry a 3D box and ~100 surface points, so the
robust preset's box association, fusion and per-frame view count are included.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

from objtrack_cli.core import Camera, Detection, ObjectMap, Observation, preset

K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
W, H = 640, 480


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-from-camera pose with the optical axis from eye to target, image y down."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def observation(p: np.ndarray, size: float, cam: Camera, i: int, rng) -> Observation | None:
    """What a detector + lift would give for an object of `size` metres at world point p."""
    pc = cam.T_world_cam[:3, :3].T @ (p - cam.T_world_cam[:3, 3])
    if pc[2] < 0.3:
        return None
    u, v = K[0, 0] * pc[0] / pc[2] + K[0, 2], K[1, 1] * pc[1] / pc[2] + K[1, 2]
    half = K[0, 0] * size / (2 * pc[2])
    box = (u - half, v - half, u + half, v + half)
    det = Detection(box, 56, "chair", float(rng.uniform(0.3, 0.95)))
    return _with_box(Observation(det, p, float(pc[2]), (size, size), i, i, box), size, rng)


def _with_box(obs: Observation, size: float, rng) -> Observation:
    """The 3D box and surface points the `points` extent lifts (a front face, ~100 points):
    what the robust preset's association and fusion work on."""
    half = np.full(3, size / 2) * rng.uniform(0.8, 1.2, 3)
    obs.lo, obs.hi = obs.position - half, obs.position + half
    obs.points = obs.position + rng.uniform(-1, 1, (100, 3)) * half
    obs.coverage, obs.n_points = 0.6, 100
    return obs


def layout(kind: str, n: int, rng) -> np.ndarray:
    if kind == "building":
        side = np.sqrt(2.0 * n / 3)  # three floors, one object per 2 m^2
        floor = rng.integers(0, 3, n) * 3.0
        return np.column_stack(
            [rng.uniform(0, side, n), rng.uniform(0, side, n), floor + rng.uniform(0, 2, n)]
        )
    side = max(10.0, np.sqrt(n) * 1.5)
    return np.column_stack(
        [rng.uniform(-side, side, n), rng.uniform(-side, side, n), rng.uniform(0.5, 30, n)]
    )


def bench(
    name: str, assoc: str, kind: str, n: int, reps: int, per_frame: int
) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    omap = ObjectMap(preset(name).with_(association=assoc))
    pts = layout(kind, n, rng)
    # The harness's own neighbour lookup; a per-frame O(n) scan here would evict the map's
    # memory from the caches in proportion to n and inflate the growth figure.
    layout_tree = cKDTree(pts)
    overview = Camera(K, W, H, np.eye(4))
    for i, p in enumerate(pts):
        det = Detection((0, 0, 10, 10), 56, "chair", 0.5)
        obs = _with_box(Observation(det, p, 2.0, (0.4, 0.4), i, i, det.box), 0.4, rng)
        omap._insert(obs, 0.5, 0.5, 0.5, overview)
    times = []
    i = n
    while len(times) < reps:
        i += 1
        if kind == "building":
            target = pts[rng.integers(n)]
            eye = target + np.append(rng.normal(size=2), 0.3)
            eye = target + (eye - target) / np.linalg.norm(eye - target) * rng.uniform(1, 4)
            cam = Camera(K, W, H, look_at(eye, target))
            near = layout_tree.query(target, k=min(3 * per_frame, n))[1]
            seen = [pts[j] for j in near]
            moved = rng.uniform(size=len(seen)) < 0.3
            seen = [
                q + (rng.uniform(-1, 1, 3) if m else rng.normal(0, 0.03, 3))
                for q, m in zip(seen, moved, strict=True)
            ]
        else:
            cam = Camera(K, W, H, np.eye(4))
            seen = [np.array([*rng.uniform(-1, 1, 2), rng.uniform(1, 5)]) for _ in range(per_frame)]
        frame = [o for q in seen if (o := observation(q, 0.4, cam, i, rng)) is not None]
        frame = [
            o for o in frame if o.box[0] >= 0 and o.box[2] <= W and o.box[1] >= 0 and o.box[3] <= H
        ]
        frame = frame[:per_frame]
        if not frame:
            continue
        t = time.perf_counter()
        omap.update(frame, cam, frame_index=i, stamp_ns=i)
        times.append((time.perf_counter() - t) / len(frame))
    t = np.array(times) * 1e6
    return float(np.median(t)), float(np.percentile(t, 99))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,1000,10000,100000")
    ap.add_argument("--reps", type=int, default=300, help="timed frames per case")
    ap.add_argument("--per-frame", type=int, default=4, help="detections per frame")
    ap.add_argument(
        "--repeats", type=int, default=3, help="runs per case; the lowest median is reported"
    )
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    print(
        f"{'preset':7s} {'association':11s} {'layout':8s} {'objects':>8s} "
        f"{'median us':>9s} {'p99 us':>8s}"
    )
    res = {}
    runs = [
        ("paper", "reproj-iou"),
        ("paper", "iou3d"),
        ("robust", "geometric"),
        ("robust", "hybrid"),
    ]
    for kind in ("building", "sparse"):
        for name, assoc in runs:
            for n in sizes:
                # A shared VM's noise only ever adds time: report the quietest run.
                med, p99 = min(
                    bench(name, assoc, kind, n, args.reps, args.per_frame)
                    for _ in range(max(1, args.repeats))
                )
                res[(name, assoc, kind, n)] = med
                print(f"{name:7s} {assoc:11s} {kind:8s} {n:8d} {med:9.1f} {p99:8.1f}")
    big, ref = sizes[-1], 1000 if 1000 in sizes else sizes[0]
    for kind in ("building", "sparse"):
        for name, native, other in (
            ("paper", "reproj-iou", "iou3d"),
            ("robust", "geometric", "hybrid"),
        ):
            growth = res[(name, native, kind, big)] / res[(name, native, kind, ref)]
            ratio = res[(name, other, kind, big)] / res[(name, native, kind, big)]
            print(
                f"{kind:8s} {name:6s}: growth {ref} -> {big} objects {growth:.2f}x; "
                f"{other} / {native} at {big}: {ratio:.2f}x"
            )


if __name__ == "__main__":
    main()
