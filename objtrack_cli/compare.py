"""`objtrack compare`: one pass over each bag, then every setting of a sweep over the cached frames.

Detections and depth lifts are computed once per bag (one lift per depth method used), so
a sweep of many alphas costs little more than one run.
"""

from __future__ import annotations

import csv
import itertools
import json
from collections import Counter
from contextlib import closing
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from objtrack_cli.config import RunSettings
from objtrack_cli.core.evaluate import evaluate, self_duplicates
from objtrack_cli.core.objmap import ObjectMap, lift_detections, lift_key
from objtrack_cli.core.params import MapParams
from objtrack_cli.core.types import Camera, Observation
from objtrack_cli.errors import ConfigError
from objtrack_cli.evaluation import entry_from_object, find_gt, load_gt
from objtrack_cli.pipeline import frames_with_detections, opened, settle_up


def _range(text: str) -> tuple[float, float, float, int]:
    """start, stop, step and the number of values of 'start:stop:step' (stop included)."""
    from objtrack_cli.numbers import BadNumber, number

    parts = text.split(":")
    if len(parts) != 3:
        raise ConfigError(f"cannot read sweep {text!r}: use start:stop:step or a,b,c")
    try:
        a, b, step = (float(number(v, f"sweep {text!r}", text=True)) for v in parts)
    except BadNumber as err:
        raise ConfigError(f"{err}: use finite numbers in start:stop:step") from None
    if step <= 0 or b < a:
        raise ConfigError(
            f"cannot read sweep {text!r}: the step must be positive and stop >= start"
        )
    span = (b - a) / step
    if not span < 1e15:  # inf too: (1e300 - -1e300) / 1e-15 is no sweep anyone can run
        raise ConfigError(f"sweep {text!r} gives {span:.3g} values; use a coarser step")
    return a, b, step, int(np.floor(span + 1e-9)) + 1


def sweep_count(text: str | None) -> int:
    """How many values a sweep gives, without making them (a guard can refuse first)."""
    if text is None:
        return 0
    if ":" in text:
        return _range(text)[3]
    return len(parse_sweep(text))


def parse_sweep(text: str | None, cast=float) -> list | None:
    """'0:1:0.1' (start:stop:step, stop included) or '0.2,0.4' or a single value."""
    from objtrack_cli.numbers import BadNumber, number

    if text is None:
        return None
    if ":" in text:
        a, _, s, n = _range(text)
        return [cast(round(a + i * s, 10)) for i in range(n)]
    try:
        return [
            cast(number(v, f"sweep value {v.strip()!r}", text=True))
            for v in text.split(",")
            if v.strip()
        ]
    except BadNumber as err:
        raise ConfigError(f"cannot read sweep {text!r}: {err}") from None


DEPTH_THUMB = 4  # the cached depth is this many times smaller (visibility checks only)


@dataclass
class CachedFrame:
    index: int
    stamp_ns: int
    camera: Camera
    observations: dict[tuple, list[Observation | None]]  # by core.objmap.lift_key
    reasons: dict[tuple, dict[int, str]]
    depth: np.ndarray | None = None  # float16 thumbnail, for the detection rate's visibility


def collect(
    bag_path: Path, settings: RunSettings, lifts: list[MapParams] | set[str]
) -> tuple[list[CachedFrame], list[str], dict]:
    """Read, detect and lift once per distinct lift (`lifts`: the parameter sets to serve, or
    lift method names on top of the settings); keep only what the map needs."""
    if lifts and isinstance(next(iter(lifts)), str):
        lifts = [replace(settings.params, lift=name) for name in sorted(lifts)]
    todo = {lift_key(p): p for p in lifts}
    timing: Counter = Counter()
    frames = []
    with opened(bag_path, settings) as (_, source, dets):
        with closing(frames_with_detections(source, dets, timing)) as pairs:
            up, stream = settle_up(settings.params, pairs)
            for frame, detections in stream:
                cam = frame.camera
                obs, why = {}, {}
                for key, params in todo.items():
                    obs[key], why[key] = lift_detections(
                        detections, frame.depth, cam, params, frame.index, frame.stamp_ns, up.vector
                    )
                thumb = frame.depth[::DEPTH_THUMB, ::DEPTH_THUMB].astype(np.float16)
                frames.append(CachedFrame(frame.index, frame.stamp_ns, cam, obs, why, thumb))
        info = {
            "frames": len(frames),
            "dropped": sum(source.drops.values()),
            "detections": dets.describe,
            "up": up.vector,
        }
    return frames, dets.class_names, info


def run_setting(
    frames: list[CachedFrame],
    params: MapParams,
    class_names: list[str],
    gt,
    gate: float,
    up=None,
) -> dict:
    omap = ObjectMap(params, class_names, up=up)
    actions: Counter = Counter()
    key = lift_key(params)
    for f in frames:
        decisions = omap.update(
            f.observations[key],
            f.camera,
            frame_index=f.index,
            stamp_ns=f.stamp_ns,
            reasons=f.reasons[key],
            depth=f.depth,
        )
        actions.update(d.action for d in decisions)
    entries = [entry_from_object(o) for o in omap.snapshot()]
    row = {
        "objects": len(entries),
        "self_duplicates": self_duplicates(entries, gate),
        "label_flips": sum(e.flips for e in entries),
    }
    row.update({f"n_{k}": v for k, v in sorted(actions.items())})
    if gt is not None:
        metrics = evaluate(entries, gt, gate)
        metrics.pop("per_object")
        row.update(
            {
                k: metrics[k]
                for k in (
                    "precision",
                    "recall",
                    "f1",
                    "class_accuracy",
                    "class_f1",
                    "duplicates",
                    "omq",
                )
            }
        )
    return row


def _job(args):
    return run_setting(*args)


def compare(
    bags: list[Path],
    settings: RunSettings,
    grid: dict[str, list],
    gt_paths: list[Path | None],
    gate: float,
    jobs: int = 1,
    bases: dict[str, MapParams] | None = None,
) -> list[dict]:
    """Rows of metrics, one per bag and setting (plus '(all)' rows for several bags).

    `bases` are the starting parameters by preset name (default: the settings' own); the
    sweep `grid` is applied on top of each.
    """
    bases = bases or {settings.preset: settings.params}
    keys = sorted(grid)
    combos = [
        dict(zip(keys, values, strict=True))
        for values in itertools.product(*(grid[k] for k in keys))
    ]
    param_sets = []
    for name, base in bases.items():
        for combo in combos:
            try:
                param_sets.append((name, base.with_(**combo)))
            except ConfigError as err:
                raise ConfigError(f"sweep setting {combo}: {err}") from err
    lifts = [p for _, p in param_sets]
    rows = []
    for bag, gt_path in zip(bags, gt_paths, strict=True):
        frames, names, info = collect(bag, settings, lifts)
        gt = load_gt(gt_path) if gt_path else None
        tasks = [(frames, p, names, gt, gate, info["up"]) for _, p in param_sets]
        if jobs > 1 and len(tasks) > 1:
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(max_workers=jobs) as pool:
                results = list(pool.map(_job, tasks, chunksize=max(1, len(tasks) // (4 * jobs))))
        else:
            results = [_job(t) for t in tasks]
        for (name, p), res in zip(param_sets, results, strict=True):
            row = {
                "bag": str(bag),
                "preset": name,
                "alpha": p.alpha,
                "label_policy": p.label_policy,
                "association": p.association,
                "iou": p.iou_threshold,
                "dmin": p.dmin,
                "dmax": p.dmax,
                "lift": p.lift,
            }
            row.update(res)
            row["frames"] = info["frames"]
            rows.append(row)
    if len(bags) > 1:
        rows += aggregate(rows)
    return rows


SETTING_KEYS = ("preset", "alpha", "label_policy", "association", "iou", "dmin", "dmax", "lift")


def aggregate(rows: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in SETTING_KEYS), []).append(r)
    out = []
    for key, rs in groups.items():
        row = dict(zip(SETTING_KEYS, key, strict=True))
        row["bag"] = "(all)"
        for metric in rs[0]:
            if metric in SETTING_KEYS or metric == "bag":
                continue
            vals = [r.get(metric) for r in rs if isinstance(r.get(metric), (int, float))]
            if vals:
                row[metric] = (
                    round(float(np.mean(vals)), 4)
                    if metric not in ("objects", "frames")
                    else int(sum(vals))
                )
        out.append(row)
    return out


def best_metric(rows: list[dict]) -> str:
    return "class_f1" if any("class_f1" in r for r in rows) else "self_duplicates"


def mark_best(rows: list[dict]) -> dict | None:
    metric = best_metric(rows)
    pool = [r for r in rows if r["bag"] == "(all)"] or rows
    if metric == "self_duplicates":  # fewest duplicates, then fewest label flips
        best = min(pool, key=lambda r: (r["self_duplicates"], r["label_flips"], r["objects"]))
    else:
        best = max(pool, key=lambda r: (r[metric], r.get("omq", 0), -r.get("duplicates", 0)))
    best["best"] = True
    return best


def write_outputs(out: Path, rows: list[dict]) -> None:
    from objtrack_cli.plots import save_compare_png

    out.mkdir(parents=True, exist_ok=True)
    cols = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    with (out / "compare.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow(r)
    (out / "compare.json").write_text(
        json.dumps({"metric": best_metric(rows), "rows": rows}, indent=1) + "\n"
    )
    pool = [r for r in rows if r["bag"] == "(all)"] or rows
    bags = sorted({r["bag"] for r in rows if r["bag"] != "(all)"})
    which = Path(bags[0]).name if len(bags) == 1 else f"mean of {len(bags)} bags"
    title = f"objtrack compare: {which}, {len(pool)} settings"
    save_compare_png(out / "compare.png", pool, best_metric(rows), title)


def gt_for(bags: list[Path], gt: Path | None) -> list[Path | None]:
    if gt is not None:
        return [gt] * len(bags)
    return [find_gt(b) for b in bags]
