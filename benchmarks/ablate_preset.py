"""Why the default preset is what it is: each of its parts, measured on real and simulated data.

python benchmarks/ablate_preset.py [--cases fr1-yolox,fr1-picodet,fr1-unreg,cabinet,room,kitchen]
                                   [--seeds 2] [--cache DIR] [--variants NAME,...]

Cases (each skipped, with a line saying why, when what it needs is absent):
- fr1-yolox, fr1-picodet: the real TUM fr1/rpy desk sequence (../shared/data/tum_fr1_rpy, 345
  frames, hand-checked 3D ground truth, difficult objects don't care) turned into a ROS2 bag
  with ../shared/tools/fr1_bags.py, and the real YOLOX-Nano / PicoDet-S run on it;
- fr1-unreg: the same bag with its depth as a separate depth camera records it (sim/depthcam.py:
  Kinect-like K, 2.5 cm of extrinsic in /tf_static), so objtrack registers it; YOLOX-Nano;
- cabinet: the real TUM fr3 cabinet with real YOLOX-Nano: one physical cabinet, so 1 object is
  right (no boxes; "objects" is the figure);
- room: simulated room-loop bags (seeds x odometry drifts 0.02, 0.05 m/sqrt(s)), detections
  from the simulated detector and from the real YOLOX-Nano run on the rendered frames;
- kitchen: simulated kitchen bags (a long table with books, cups and a keyboard on it, chairs
  tucked under it, screens on a counter), both detectors.
Each variant is the default with one part changed (or the paper, or the previous default).
Prints, per case, F1, class-aware F1, class accuracy, duplicates and BenchBot OMQ (means over
the bags of a case), then one summary table. `--cache DIR` keeps the read, detected and
lifted frames between runs (delete it after changing the lift).
"""

from __future__ import annotations

import argparse
import pickle
import subprocess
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
YOLOX = SHARED / "models" / "yolox_nano_416" / "yolox_nano_416_coco.onnx"
PICODET = SHARED / "models" / "picodet_s_320" / "picodet_s_320_coco.onnx"
FR1 = SHARED / "data" / "tum_fr1_rpy"
CABINET = SHARED / "data" / "tum_fr3_cabinet"

D = preset("robust")
# the robust preset before 3D boxes: the size extent, hybrid association, k 3, no rate, seen twice
PREVIOUS = D.with_(
    extent="size", association="hybrid", k=3, min_detection_rate=0.0, min_observations=2
)
VARIANTS = {
    "paper": preset("paper"),
    "previous default": PREVIOUS,
    "default": D,
    "  size extent (no 3D boxes)": D.with_(extent="size", association="hybrid"),
    "  hybrid association": D.with_(association="hybrid"),
    "  no support removal": D.with_(support=False),
    "  box share 10": D.with_(box_share=10),
    "  box share 6": D.with_(box_share=6),
    "  box share 3": D.with_(box_share=3),
    "  no detection rate": D.with_(min_detection_rate=0.0),
    "  detection rate 0.15": D.with_(min_detection_rate=0.15),
    "  detection rate 0.3": D.with_(min_detection_rate=0.3),
    "  near size ratio 1 (off)": D.with_(near_size_ratio=1.0),
    "  near size ratio 1.5": D.with_(near_size_ratio=1.5),
    "  near size ratio 2": D.with_(near_size_ratio=2.0),
    "  gap 0": D.with_(gap=0.0),
    "  gap 0.2": D.with_(gap=0.2),
    "  containment off": D.with_(containment=1.0),
    "  k 3": D.with_(k=3),
    "  size ratio 3": D.with_(max_size_ratio=3.0),
    "  any class": D.with_(class_compatible=False),
    "  merge duplicates": D.with_(merge_duplicates=True),
    "  one to one": D.with_(one_to_one=True),
    "  reported once seen": D.with_(min_observations=1),
    "  reported seen twice": D.with_(min_observations=2),
    "  reported seen 4 times": D.with_(min_observations=4),
    "  label bayes": D.with_(label_policy="bayes"),
    "  label objectness": D.with_(label_policy="objectness"),
}
METRICS = ("f1", "class_f1", "class_accuracy", "duplicates", "omq")


def _cached(cache: Path | None, name: str, make):
    if cache is None:
        return make()
    path = cache / f"{name}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    got = make()
    path.write_bytes(pickle.dumps(got, protocol=4))
    return got


def _collect(bag: Path, settings, variants) -> tuple:
    frames, names, info = collect(bag, settings, list(variants.values()))
    return frames, names, info


def fr1_bag(tmp: Path) -> Path | None:
    out = tmp / "fr1"
    if not (out / "fr1_rpy_ros2").exists():
        subprocess.run(
            [sys.executable, str(SHARED / "tools" / "fr1_bags.py"), str(FR1), str(out)],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    return out / "fr1_rpy_ros2"


def sim_bags(tmp: Path, scenario: str, seeds: int, drifts: list[float]) -> list[Path]:
    model = str(YOLOX) if YOLOX.exists() else None
    bags = []
    for drift in drifts:
        for seed in range(seeds):
            bag = tmp / f"{scenario}_d{drift}_s{seed}"
            if not bag.exists():
                opts = SimOptions(
                    scenario=scenario,
                    seed=100 + seed,
                    width=320,
                    height=240,
                    rate=5.0,
                    duration=24.0,
                    odom_drift=drift,
                    yaw_drift=drift / 2,
                )
                simulate(bag, "ros2-mcap", opts, model)
                print(f"rendered {bag.name}", file=sys.stderr)
            bags.append(bag)
    return bags


def cases(args, tmp: Path) -> list[tuple[str, list[tuple[Path, object, object]]]]:
    """(case name, [(bag, settings, gt or None)]) for the cases asked for and possible."""
    out = []
    wanted = args.cases.split(",")
    for name, model in (("fr1-yolox", YOLOX), ("fr1-picodet", PICODET)):
        if name not in wanted:
            continue
        if not (FR1.exists() and model.exists()):
            print(f"{name}: skipped, needs {FR1} and {model}")
            continue
        gt = load_gt(FR1 / "gt_objects.json")
        out.append((name, [(fr1_bag(tmp), build_settings(model=str(model)), gt)]))
    if "fr1-unreg" in wanted:
        # The same desk as a Kinect driver records it by default: depth from the depth camera
        # itself (its own K, 2.5 cm beside the colour camera in /tf_static), registered by
        # objtrack, as on the unseen kitchen the issue describes.
        if FR1.exists() and YOLOX.exists():
            from objtrack_cli.sim.depthcam import with_depth_camera

            bag = tmp / "fr1_unreg"
            if not bag.exists():
                with_depth_camera(fr1_bag(tmp), bag)
            gt = load_gt(FR1 / "gt_objects.json")
            out.append(("fr1-unreg", [(bag, build_settings(model=str(YOLOX)), gt)]))
        else:
            print(f"fr1-unreg: skipped, needs {FR1} and {YOLOX}")
    if "cabinet" in wanted:
        if CABINET.exists() and YOLOX.exists():
            sys.path.insert(0, str(ROOT / "tests"))
            from conftest import write_tum_bag  # the same TUM -> bag conversion the tests use

            bag = tmp / "cabinet"
            if not bag.exists():
                write_tum_bag(bag, "ros2-mcap")
            out.append(("cabinet", [(bag, build_settings(model=str(YOLOX)), None)]))
        else:
            print(f"cabinet: skipped, needs {CABINET} and {YOLOX}")
    for scenario, drifts in (("room", [0.02, 0.05]), ("kitchen", [0.02])):
        if scenario not in wanted:
            continue
        bags = sim_bags(tmp, "room-loop" if scenario == "room" else "kitchen", args.seeds, drifts)
        for det, topic in (("sim", "/detections/sim"), ("yolox", f"/detections/{YOLOX.stem}")):
            if det == "yolox" and not YOLOX.exists():
                print(f"{scenario}-yolox: skipped, needs {YOLOX}")
                continue
            settings = build_settings(detections_topic=topic)
            items = [(b, settings, load_gt(Path(f"{b}.gt.json"))) for b in bags]
            out.append((f"{scenario}-{det}", items))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="fr1-yolox,fr1-picodet,fr1-unreg,cabinet,room,kitchen")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--gate", type=float, default=0.5)
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--variants", default="", help="comma list of variant names (default: all)")
    args = ap.parse_args()
    variants = VARIANTS
    if args.variants:
        keep = {v.strip() for v in args.variants.split(",")}
        variants = {k: v for k, v in VARIANTS.items() if k.strip() in keep}
    if args.cache:
        args.cache.mkdir(parents=True, exist_ok=True)
    tmp_root = args.cache or Path(tempfile.mkdtemp(prefix="objtrack-ablate-"))
    summary: dict[str, dict[str, dict]] = {}
    for case, items in cases(args, tmp_root):
        rows: dict[str, list[dict]] = {k: [] for k in variants}
        for bag, settings, gt in items:
            key = f"{case}-{bag.name}"
            frames, names, info = _cached(
                args.cache, key, lambda b=bag, s=settings: _collect(b, s, VARIANTS)
            )
            for vname, params in variants.items():
                res = run_setting(frames, params, names, gt, args.gate, info["up"])
                rows[vname].append(res)
        print(f"\n{case}: {len(items)} bag(s)")
        head = "objects" if items[0][2] is None else "  F1   cF1  cacc  dup   OMQ  objects"
        print(f"{'variant':30s}{head}")
        summary[case] = {}
        for vname, rs in rows.items():
            if items[0][2] is None:
                m = {"objects": float(np.mean([r["objects"] for r in rs]))}
                print(f"{vname:30s}{m['objects']:7.1f}")
            else:
                m = {k: float(np.mean([r[k] for r in rs])) for k in (*METRICS, "objects")}
                print(
                    f"{vname:30s}{m['f1']:5.2f} {m['class_f1']:5.2f} {m['class_accuracy']:5.2f} "
                    f"{m['duplicates']:4.1f} {m['omq']:5.3f} {m['objects']:6.1f}"
                )
            summary[case][vname] = m
    print("\nsummary (cF1 / F1 / OMQ; cabinet: objects; mean: of (cF1 + F1 + OMQ) / 3)")
    names = list(summary)
    print(f"{'variant':30s}" + "".join(f"{n:>20s}" for n in names) + "    mean")
    for vname in variants:
        cells = []
        for n in names:
            m = summary[n][vname]
            if "f1" in m:
                cells.append(f"{m['class_f1']:.2f}/{m['f1']:.2f}/{m['omq']:.2f}")
            else:
                cells.append(f"{m['objects']:.0f}")
        scored = [summary[n][vname] for n in names if "f1" in summary[n][vname]]
        mean = np.mean([(m["class_f1"] + m["f1"] + m["omq"]) / 3 for m in scored]) if scored else 0
        print(f"{vname:30s}" + "".join(f"{c:>20s}" for c in cells) + f"  {mean:6.3f}")


if __name__ == "__main__":
    main()
