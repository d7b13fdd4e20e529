"""Cost of an 11-alpha sweep against one run (target: at most 2x).

python benchmarks/bench_compare.py [BAG] [--jobs 1]

BAG defaults to sample_data/room_loop (recorded detections). Times `run` (all outputs) and
`compare --alpha 0:1:0.1` (one pass over the bag, 11 map runs over the cached frames,
compare.csv/json/png), both through the same library calls the CLI makes; best of 3.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from objtrack_cli import compare as cmp
from objtrack_cli.config import build_settings
from objtrack_cli.pipeline import OutputOptions, run_bag

ROOT = Path(__file__).resolve().parents[1]


def best_of(fn, n: int = 3) -> float:
    best = float("inf")
    for _ in range(n):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag", nargs="?", type=Path, default=ROOT / "sample_data" / "room_loop")
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args()
    settings = build_settings()
    alphas = cmp.parse_sweep("0:1:0.1")
    gts = cmp.gt_for([args.bag], None)
    with tempfile.TemporaryDirectory(prefix="objtrack-bench-compare-") as tmp:
        out = Path(tmp)

        def one_run():
            run_bag(args.bag, out / "run", settings, OutputOptions(force=True))

        def sweep():
            rows = cmp.compare([args.bag], settings, {"alpha": alphas}, gts, 0.5, args.jobs)
            cmp.mark_best(rows)
            cmp.write_outputs(out / "cmp", rows)

        t_run = best_of(one_run)
        t_sweep = best_of(sweep)
    print(
        f"{args.bag.name}: one run {t_run:.2f} s; 11-alpha compare (jobs {args.jobs}) "
        f"{t_sweep:.2f} s = {t_sweep / t_run:.2f}x one run"
    )


if __name__ == "__main__":
    main()
