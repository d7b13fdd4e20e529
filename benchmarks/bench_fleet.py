"""Fleet throughput: N copies of a small bag through `objtrack run`, bags/s with the local
pool (--jobs 1 and 2) and with Ray (1 and 2 workers), and Ray's overhead per bag.

python benchmarks/bench_fleet.py [BAG] [--bags 8] [--rounds 3] [--plot]

BAG defaults to sample_data/room_loop (119 frames, recorded detections). Two driver
processes stay up for the whole measurement, one that never imports Ray (the local pool) and
one that holds a local Ray instance with 2 CPUs; each runs the real command in-process
(`objtrack run BAGS -o OUT -q --no-plot [-j N] [--executor ray]`), so start-up of Python, of
Ray and of Ray's worker processes is measured once, apart, and the figures are per batch.
Configurations are interleaved round by round (the machine may be shared: the load average
is printed), each figure is the best of the rounds.

Targets (issue 18): Ray 2 workers >= 1.7x the bags/s of 1 worker on 8 bags; Ray's time per
bag at most 10 % over the local pool's with the same number of processes.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = (("local", 1), ("local", 2), ("ray", 1), ("ray", 2))


def serve(kind: str, bags: list[str], plot: bool) -> None:
    """A driver: reads `jobs` lines on stdin, runs the batch, prints its seconds as JSON."""
    from typer.testing import CliRunner

    from objtrack_cli.cli import app

    started = time.perf_counter()
    if kind == "ray":
        import ray

        os.environ.setdefault("RAY_worker_niceness", "0")  # as the command's own instance
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="error")
    ready = time.perf_counter() - started
    runner = CliRunner()
    scratch = Path(tempfile.mkdtemp(prefix=f"objtrack-bench-fleet-{kind}-"))
    print(json.dumps({"ready_s": ready}), flush=True)
    for n, line in enumerate(sys.stdin):
        jobs = int(line)
        out = scratch / f"out{n}"
        args = ["run", *bags, "-o", str(out), "-q", "-j", str(jobs)]
        args += [] if plot else ["--no-plot"]
        args += ["--executor", "ray"] if kind == "ray" else []
        t = time.perf_counter()
        res = runner.invoke(app, args)
        elapsed = time.perf_counter() - t
        if res.exit_code != 0:
            print(json.dumps({"error": res.output[-2000:]}), flush=True)
            return
        shutil.rmtree(out)
        print(json.dumps({"seconds": elapsed}), flush=True)
    shutil.rmtree(scratch, ignore_errors=True)


class Driver:
    def __init__(self, kind: str, bags: list[str], plot: bool) -> None:
        cmd = [sys.executable, __file__, "--serve", kind, *(["--plot"] if plot else []), *bags]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.ready_s = self._read()["ready_s"]

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"a driver stopped (exit {self.proc.wait()})")
        got = json.loads(line)
        if "error" in got:
            raise SystemExit(got["error"])
        return got

    def batch(self, jobs: int) -> float:
        self.proc.stdin.write(f"{jobs}\n")
        self.proc.stdin.flush()
        return self._read()["seconds"]

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag", nargs="?", type=Path, default=ROOT / "sample_data" / "room_loop")
    ap.add_argument("--bags", type=int, default=8, help="copies of the bag in a batch")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--plot", action="store_true", help="draw map.png too (default --no-plot)")
    ap.add_argument("--serve", choices=("local", "ray"), help=argparse.SUPPRESS)
    ap.add_argument("given", nargs="*", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        serve(args.serve, [str(args.bag), *args.given], args.plot)
        return
    with tempfile.TemporaryDirectory(prefix="objtrack-bench-fleet-") as tmp:
        bags = []
        for i in range(args.bags):  # links: each copy is opened and read on its own
            link = Path(tmp) / f"{i:02d}_{args.bag.name}"
            os.symlink(args.bag.resolve(), link)
            bags.append(str(link))
        load0 = os.getloadavg()
        t = time.perf_counter()
        drivers = {kind: Driver(kind, bags, args.plot) for kind in ("local", "ray")}
        start_s = time.perf_counter() - t
        warm = {}
        for kind, jobs in CONFIGS:  # the first batch starts the workers (Ray: import objtrack)
            warm[kind, jobs] = drivers[kind].batch(jobs)
        times: dict = {c: [] for c in CONFIGS}
        for r in range(args.rounds):
            order = CONFIGS[r % len(CONFIGS) :] + CONFIGS[: r % len(CONFIGS)]
            for kind, jobs in order:
                times[kind, jobs].append(drivers[kind].batch(jobs))
        for d in drivers.values():
            d.close()
        load1 = os.getloadavg()
    n = args.bags
    best = {c: min(v) for c, v in times.items()}
    print(
        f"{n} x {args.bag.name}, {'with' if args.plot else 'no'} map.png, {os.cpu_count()} CPUs, "
        f"best of {args.rounds} interleaved rounds; load average "
        f"{load0[0]:.2f} before, {load1[0]:.2f} after (1 min)"
    )
    print(f"start: Ray instance {drivers['ray'].ready_s:.2f} s (drivers up in {start_s:.2f} s)")
    for c in CONFIGS:
        label = f"{c[0]:5s} {c[1]} {'worker ' if c[0] == 'ray' else 'process'}"
        print(
            f"  {label}: {best[c]:6.2f} s per batch = {n / best[c]:5.2f} bags/s "
            f"({1000 * best[c] / n:5.0f} ms/bag; rounds {', '.join(f'{v:.2f}' for v in times[c])}"
            f"; first batch {warm[c]:.2f} s)"
        )
    scale = best["ray", 1] / best["ray", 2]
    print(f"ray 2 workers / 1 worker: {scale:.2f}x bags/s (target >= 1.7x)")
    print(f"local 2 processes / 1: {best['local', 1] / best['local', 2]:.2f}x bags/s")
    for jobs in (1, 2):
        extra = (best["ray", jobs] - best["local", jobs]) / n
        share = best["ray", jobs] / best["local", jobs] - 1
        print(
            f"ray overhead per bag, {jobs} at once: {1000 * extra:+.0f} ms = {100 * share:+.1f} % "
            "of the local pool's (target <= 10 %)"
        )


if __name__ == "__main__":
    main()
