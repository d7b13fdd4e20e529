"""Why the default preset is what it is: each of its parts, measured.

python benchmarks/ablate_preset.py [--seeds 3] [--drifts 0.02,0.05,0.1] [--tum DIR]

Renders room-loop bags at several odometry drifts (m per sqrt(s); yaw drift scales with it)
into a temporary folder, with the simulated detector and (when ../shared/models/ is there)
the real YOLOX-Nano run on the rendered frames, then maps each with the paper preset, the
default (robust) preset, and the default with one part changed. Prints class-aware F1, F1,
duplicates and OMQ (means over seeds) per drift and detector. With
the TUM fr3 cabinet sequence beside the project (../shared/data/), also runs the real
YOLOX-Nano detector on it and prints how many map objects each variant makes of its one
cabinet (needs ../shared/models/).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from objtrack_cli.compare import collect, run_setting
from objtrack_cli.config import build_settings
from objtrack_cli.core.params import preset
from objtrack_cli.evaluation import load_gt
from objtrack_cli.sim.simulate import SimOptions, simulate

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"

ROBUST = preset("robust")
PAPER = preset("paper")
VARIANTS = {
    "paper": PAPER,
    "robust (default)": ROBUST,
    "  lift mean": ROBUST.with_(lift="mean"),
    "  reproj-iou 0.9": ROBUST.with_(association="reproj-iou", iou=None),
    "  centroid gate": ROBUST.with_(association="centroid", iou=None),
    "  iou3d": ROBUST.with_(association="iou3d", iou=None),
    "  gate scale 0.5": ROBUST.with_(gate_scale=0.5),
    "  k 5": ROBUST.with_(k=5),
    "  any class": ROBUST.with_(class_compatible=False),
    "  no fusion": ROBUST.with_(fuse_position=False),
    "  merge dups": ROBUST.with_(merge_duplicates=True),
    "  report seen once": ROBUST.with_(min_observations=1),
    "  size ratio 2.5": ROBUST.with_(max_size_ratio=2.5),
    "  size ratio 4": ROBUST.with_(max_size_ratio=4.0),
    "  label objectness": ROBUST.with_(label_policy="objectness"),
    "  label maxprob": ROBUST.with_(label_policy="maxprob"),
    "  label latest": ROBUST.with_(label_policy="latest"),
    "  label bayes": ROBUST.with_(label_policy="bayes"),
    "  plateau S_depth": ROBUST.with_(depth_score="plateau", label_policy="objectness"),
}


def sim_bags(
    tmp: Path, seeds: int, drifts: list[float], model: Path | None, objects: int = 0
) -> dict[float, list[Path]]:
    out: dict[float, list[Path]] = {}
    for drift in drifts:
        for seed in range(seeds):
            bag = tmp / f"room_d{drift}_s{seed}"
            opts = SimOptions(
                scenario="room-loop",
                seed=100 + seed,
                objects=objects,
                width=320,
                height=240,
                rate=5.0,
                duration=24.0,
                odom_drift=drift,
                yaw_drift=drift / 2,
            )
            simulate(bag, "ros2-mcap", opts, str(model) if model else None)
            out.setdefault(drift, []).append(bag)
            print(f"rendered {bag.name}", file=sys.stderr)
    return out


def score_sim(bags: dict[float, list[Path]], gate: float, topic: str) -> None:
    print(f"\nsimulated room-loop, detections from {topic}, means over seeds")
    settings = build_settings(detections_topic=topic)
    metrics = ("class_f1", "f1", "duplicates", "omq")
    results: dict[tuple[str, float], list[dict]] = {}
    for drift, paths in bags.items():
        for bag in paths:
            frames, names, _ = collect(bag, settings, {"mean", "median-inner"})
            gt = load_gt(Path(f"{bag}.gt.json"))
            for name, params in VARIANTS.items():
                row = run_setting(frames, params, names, gt, gate)
                results.setdefault((name, drift), []).append(row)
    drifts = list(bags)
    head = "".join(f"  drift {d:<22g}" for d in drifts)
    print(f"{'variant':18s}{head}")
    print(f"{'':18s}" + "  cF1   F1    dup   OMQ    " * len(drifts))
    for name in VARIANTS:
        cells = []
        for d in drifts:
            rows = results[(name, d)]
            m = {k: float(np.mean([r[k] for r in rows])) for k in metrics}
            cells.append(
                f"  {m['class_f1']:.2f}  {m['f1']:.2f}  {m['duplicates']:5.1f} {m['omq']:.2f}  "
            )
        print(f"{name:18s}" + "".join(cells))


def score_tum(tum: Path, tmp: Path) -> None:
    model = SHARED / "models" / "yolox_nano_416" / "yolox_nano_416_coco.onnx"
    if not model.exists():
        print(f"TUM: skipped, no model at {model}")
        return
    sys.path.insert(0, str(ROOT / "tests"))
    from conftest import write_tum_bag  # the same TUM -> bag conversion the tests use

    bag = write_tum_bag(tmp / "tum_cabinet", "ros2-db3")  # reads ../shared/data itself
    settings = build_settings(model=str(model))
    frames, names, info = collect(bag, settings, {"mean", "median-inner"})
    print(f"\nTUM fr3 cabinet, real YOLOX-Nano detections, {info['frames']} frames:")
    print(f"{'variant':18s} objects  seen>=3  largest object's observations")
    from objtrack_cli.core.objmap import ObjectMap

    for name, params in VARIANTS.items():
        omap = ObjectMap(params, names)
        for f in frames:
            omap.update(f.observations[params.lift], f.camera, frame_index=f.index)
        objs = omap.snapshot()  # as reported (min_observations applied)
        seen = sum(o.n_obs >= 3 for o in objs)
        top = max((o.n_obs for o in objs), default=0)
        print(f"{name:18s} {len(objs):7d}  {seen:7d}  {top}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--drifts", default="0.02,0.05,0.1")
    ap.add_argument("--gate", type=float, default=0.5)
    ap.add_argument(
        "--objects", type=int, default=0, help="objects in the room (24: cluttered, 0.6 m apart)"
    )
    ap.add_argument("--tum", type=Path, default=SHARED / "data" / "tum_fr3_cabinet")
    ap.add_argument(
        "--no-model", action="store_true", help="skip the real detector on the simulated bags"
    )
    args = ap.parse_args()
    drifts = [float(v) for v in args.drifts.split(",")]
    model = SHARED / "models" / "yolox_nano_416" / "yolox_nano_416_coco.onnx"
    model = model if model.exists() and not args.no_model else None
    with tempfile.TemporaryDirectory(prefix="objtrack-ablate-") as tmp:
        bags = sim_bags(Path(tmp), args.seeds, drifts, model, args.objects)
        score_sim(bags, args.gate, "/detections/sim")
        if model:
            score_sim(bags, args.gate, f"/detections/{model.stem}")
        if args.tum.exists():
            score_tum(args.tum, Path(tmp))
        else:
            print(f"TUM: skipped, {args.tum} not found")


if __name__ == "__main__":
    main()
