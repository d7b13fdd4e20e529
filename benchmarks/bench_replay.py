"""`objtrack run` as a whole process against the least any replay must do, on real-sized bags.

python benchmarks/bench_replay.py [--frames 300] [--long 3000] [--repeats 3] [--no-model]

Builds, in a temporary folder, a 640x480 room-loop bag (`objtrack simulate`: JPEG colour,
16UC1 depth registered to colour, odometry, tf, simulated detections recorded as a topic) and
the same bag as a separate depth camera records it (`sim/depthcam.py`: the depth camera's own
K, 2.5 cm beside the colour camera in /tf_static), then prints, all measured interleaved in
one sitting, best of --repeats (each process with a bytecode cache, as installed: see
`as_installed`):
- `objtrack run BAG --detections-topic /detections/sim` (defaults: decisions, objects,
  objtrack.mcap, map.png) as a process, against a bare process that reads the same bag with
  rosbags and decodes every depth image: the ratio (target <= 2.0 on both bags);
- depth registration per frame, against the exact reference;
- `objtrack --help` and `objtrack info` on the small sample bag against `python -c "import
  rosbags"` (targets: --help <= 0.3 s, info <= 2x);
- peak RSS of `run` on --frames and on --long frames (the short bag repeated in time; target
  RSS(long) <= 1.3x RSS(short));
- object positions on the unregistered bag with the fast registration against the exact one
  (target < 1 cm);
- with YOLOX-Nano (../shared/models) live on the unregistered bag, against the detector alone
  on the same images, each a process of its own, alternately (target +15 %).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2] / "shared"
MODEL = SHARED / "models" / "yolox_nano_416" / "yolox_nano_416_coco.onnx"
SAMPLE = Path(__file__).resolve().parents[1] / "sample_data" / "room_loop"  # the small bag
BARE = """
import sys
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from objtrack_cli.io.images import decode_depth
with AnyReader([__import__("pathlib").Path(sys.argv[1])],
               default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
    conns = [c for c in r.connections if c.topic == "/camera/depth/image_raw"]
    for c, _, raw in r.messages(connections=conns):
        decode_depth(c.msgtype, r.deserialize(raw, c.msgtype))
"""


def as_installed(tmp: Path) -> dict[str, str]:
    """The environment the timed processes run in: with a bytecode cache (in `tmp`), as an
    installed wheel has one (pip compiles it). Where PYTHONDONTWRITEBYTECODE is set, as on
    this project's VM, every objtrack process would otherwise compile its ~100 modules from
    source, about 0.1 s that no user pays; the first of the interleaved rounds fills it."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
    return env


def process(args: list[str], env: dict[str, str] | None = None) -> tuple[float, int]:
    """Wall seconds and peak RSS (MiB) of one process."""
    t = time.perf_counter()
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    err = p.stderr.read().decode() if p.stderr else ""
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode:
        raise SystemExit(f"{' '.join(args)} failed ({p.returncode}): {err}")
    return wall, usage.ru_maxrss // 1024


def objtrack(*args) -> list[str]:
    return [sys.executable, "-m", "objtrack_cli", *map(str, args)]


def run_args(bag: Path, out: Path, *extra) -> list[str]:
    return objtrack(
        "run", bag, "--detections-topic", "/detections/sim", "-o", out, "--force", "-q", *extra
    )


def longer(src: Path, out: Path, times: int) -> Path:
    """`src` played `times` times in a row: every stamp (log time and header) shifted by the
    bag's duration per repeat. The map stays the same size; only the bag gets longer."""
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.bagwriter import BagWriter

    def shifted(stamp, dt: int):
        ns = stamp.sec * 1_000_000_000 + stamp.nanosec + dt
        return dataclasses.replace(stamp, sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    with Bag(src) as bag, BagWriter(out, "ros2-mcap") as w:
        span = bag.end_ns - bag.start_ns + 100_000_000
        for t, info in sorted(bag.topics.items()):
            w.add(t, info.msgtype)
        for k in range(times):
            dt = k * span
            for raw in bag.messages(list(bag.topics)):
                if raw.topic == "/tf_static" or raw.topic == "/ground_truth":
                    if k == 0:
                        w.write_raw(raw.topic, raw.log_ns, raw.data)
                    continue
                msg = bag.decode(raw.topic, raw.data)
                if hasattr(msg, "transforms"):
                    for tr in msg.transforms:
                        tr.header.stamp = shifted(tr.header.stamp, dt)
                else:
                    msg.header.stamp = shifted(msg.header.stamp, dt)
                w.write(raw.topic, raw.log_ns + dt, msg)
    return out


def build(tmp: Path, frames: int, long: int) -> dict[str, Path]:
    from objtrack_cli.sim.depthcam import with_depth_camera
    from objtrack_cli.sim.simulate import SimOptions, simulate

    reg = tmp / "registered"
    simulate(reg, "ros2-mcap", SimOptions(seed=3, rate=10.0, duration=frames / 10, drop_rate=0))
    bags = {"registered": reg, "unregistered": with_depth_camera(reg, tmp / "unregistered")}
    bags["long"] = longer(reg, tmp / "long", max(long // frames, 1))
    return bags


def registration_ms(bag: Path) -> tuple[float, float, bool]:
    """Per 640x480 frame, best of 3 over the bag's depth images: the registration objtrack
    uses, the exact reference; and whether holes are filled (the colour camera magnifies)."""
    from objtrack_cli.core.registration import register_depth
    from objtrack_cli.io.bags import Bag
    from objtrack_cli.io.frames import FrameSource
    from objtrack_cli.io.images import decode_depth

    with Bag(bag) as b:
        src = FrameSource(b)
        next(iter(src)).depth  # noqa: B018 - builds the registration
        reg = src.registration
        t = src.streams.depth
        raws = [decode_depth(b.topics[t].msgtype, b.decode(t, m.data)) for m in b.messages([t])]
    fast = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for d in raws:
            reg(d)
        fast = min(fast, (time.perf_counter() - t0) / len(raws))
    t0 = time.perf_counter()
    for d in raws[:5]:
        register_depth(d, reg.Kd, reg.Kc, reg.T_c_d, reg.shape)
    exact = (time.perf_counter() - t0) / 5
    return 1000 * fast, 1000 * exact, reg.fill_holes


def position_error(bag: Path, tmp: Path) -> tuple[int, float, int, int]:
    """Objects matched by id between a run with the fast registration and one with the exact
    reference put in its place: how many, the largest position difference in metres, and how
    many objects each map has."""
    from objtrack_cli.config import build_settings
    from objtrack_cli.core import registration as geometry
    from objtrack_cli.io import frames
    from objtrack_cli.pipeline import OutputOptions, run_bag

    class Exact(geometry.DepthRegistration):
        """The float64 reference, with the same hole filling (which is not an approximation
        of the reference but what registration adds to it): what differs is the arithmetic."""

        def __call__(self, depth):
            out = geometry.register_depth(depth, self.Kd, self.Kc, self.T_c_d, self.shape)
            if self.fill_holes:
                out = np.where(np.isnan(out), np.inf, out).astype(np.float32)
                geometry._fill_one_pixel_holes(out)
                out[np.isinf(out)] = np.nan
            return out

    settings = build_settings(detections_topic="/detections/sim")
    got = {}
    for name, cls in (("fast", geometry.DepthRegistration), ("exact", Exact)):
        frames.DepthRegistration = cls
        try:
            run_bag(bag, tmp / f"pos_{name}", settings, OutputOptions(force=True, plot=False))
        finally:
            frames.DepthRegistration = geometry.DepthRegistration
        objs = json.loads((tmp / f"pos_{name}" / "objects.json").read_text())["objects"]
        got[name] = {(o["id"], o["class"]): np.array(o["position"]) for o in objs}
    common = sorted(set(got["fast"]) & set(got["exact"]))
    worst = max(
        (float(np.linalg.norm(got["fast"][k] - got["exact"][k])) for k in common), default=0.0
    )
    return len(common), worst, len(got["fast"]), len(got["exact"])


ALONE = """
import sys, time
from pathlib import Path
from objtrack_cli.io.bags import Bag
from objtrack_cli.io.detectors import load_detector
from objtrack_cli.io.frames import FrameSource
det = load_detector(Path(sys.argv[2]))
with Bag(Path(sys.argv[1])) as b:
    images = [f.bgr for f in FrameSource(b)]
det(images[0])
t = time.perf_counter()
for img in images:
    det(img)
print((time.perf_counter() - t) / len(images))
"""
LIVE = """
import sys, time
from pathlib import Path
from objtrack_cli.config import build_settings
from objtrack_cli.pipeline import OutputOptions, run_bag
t = time.perf_counter()
s = run_bag(Path(sys.argv[1]), Path(sys.argv[3]), build_settings(model=sys.argv[2]),
            OutputOptions(force=True))
print((time.perf_counter() - t) / s["frames"])
"""


def with_model(bag: Path, tmp: Path, rounds: int) -> None:
    """The run with YOLOX-Nano live against the detector alone on the same images (decoded
    beforehand: preprocess, network, decode in a loop), each a process of its own, one after
    the other for `rounds` rounds: the median of the rounds' ratios. The run's time counts
    from opening the bag (setup, reading, registration, lift, map, writers, map.png), not the
    interpreter's start; the detector's counts its loop only."""
    if not MODEL.exists():
        print(f"YOLOX-Nano: skipped, no model at {MODEL}")
        return

    def seconds(code: str, *args) -> float:
        got = subprocess.run(
            [sys.executable, "-c", code, str(bag), str(MODEL), *map(str, args)],
            check=True,
            capture_output=True,
            text=True,
            env=as_installed(tmp),
        )
        return float(got.stdout.split()[-1])

    alone, live = [], []
    for _ in range(max(rounds, 3)):
        alone.append(seconds(ALONE))
        live.append(seconds(LIVE, tmp / "out_model"))
    ratio = np.array(live) / np.array(alone)
    print(
        f"YOLOX-Nano live on the unregistered bag: run {1000 * np.median(live):.1f} ms/frame, "
        f"the detector alone {1000 * np.median(alone):.1f} ms/frame (medians of {len(ratio)} "
        f"rounds, separate processes): {100 * (np.median(ratio) - 1):+.0f}% on the median of "
        f"the rounds' ratios, {100 * (ratio.min() - 1):+.0f} to {100 * (ratio.max() - 1):+.0f}% "
        "(target +15%; setup and map.png included)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--long", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-model", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="objtrack-bench-replay-") as name:
        tmp = Path(name)
        bags = build(tmp, args.frames, args.long)
        best: dict[str, float] = {}
        rss: dict[str, int] = {}
        jobs = {
            "import rosbags": [sys.executable, "-c", "import rosbags.highlevel"],
            "--help": objtrack("--help"),
            "info": objtrack("info", SAMPLE),
        }
        for kind in ("registered", "unregistered"):
            jobs[f"bare {kind}"] = [sys.executable, "-c", BARE, str(bags[kind])]
            jobs[f"run {kind}"] = run_args(bags[kind], tmp / f"out_{kind}")
        jobs["run long"] = run_args(bags["long"], tmp / "out_long")
        load = os.getloadavg()
        env = as_installed(tmp)
        for _ in range(args.repeats):
            for key, cmd in jobs.items():
                wall, mib = process(cmd, env)
                best[key] = min(best.get(key, np.inf), wall)
                rss[key] = max(rss.get(key, 0), mib)
        n = json.loads((tmp / "out_registered" / "run.json").read_text())["summary"]["frames"]
        n_long = json.loads((tmp / "out_long" / "run.json").read_text())["summary"]["frames"]
        print(
            f"best of {args.repeats}, interleaved, whole processes (python {sys.version.split()[0]}, "
            f"{os.cpu_count()} CPUs; load average {load[0]:.2f} before, "
            f"{os.getloadavg()[0]:.2f} after: other work on a shared machine shows here):"
        )
        for kind in ("registered", "unregistered"):
            run, bare = best[f"run {kind}"], best[f"bare {kind}"]
            print(
                f"  {kind:12s} {n} frames 640x480: run {run:.2f} s, bare read + depth decode "
                f"{bare:.2f} s: run/bare {run / bare:.2f} (target 2.0)"
            )
        imp = best["import rosbags"]
        print(
            f"  start-up: objtrack --help {best['--help']:.2f} s (target 0.3), info "
            f"{best['info']:.2f} s, python -c 'import rosbags' {imp:.2f} s: info/import "
            f"{best['info'] / imp:.2f} (target 2.0)"
        )
        print(
            f"  peak RSS of run: {rss['run registered']} MiB at {n} frames, {rss['run long']} MiB "
            f"at {n_long} frames: {rss['run long'] / rss['run registered']:.2f}x (target 1.3)"
        )
        fast, exact, fill = registration_ms(bags["unregistered"])
        print(
            f"  registration per 640x480 frame: {fast:.2f} ms{' with hole filling' if fill else ''}"
            f" (target 1.5), exact reference {exact:.1f} ms"
        )
        count, worst, n_fast, n_exact = position_error(bags["unregistered"], tmp)
        print(
            f"  unregistered bag, fast vs exact registration (both with hole filling): {count} "
            f"objects matched of {n_fast} and {n_exact}, largest position difference "
            f"{100 * worst:.4f} cm (target 1 cm)"
        )
        if not args.no_model:
            with_model(bags["unregistered"], tmp, args.repeats)


if __name__ == "__main__":
    main()
