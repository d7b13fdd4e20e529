"""`objtrack compare`: one pass over each bag, then every setting of a sweep over the cached frames.

Detections and depth lifts are computed once per bag (one lift per depth method used), so
a sweep of many alphas costs little more than one run.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
from collections import Counter
from collections.abc import Callable
from contextlib import closing
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from objtrack_cli.config import RunSettings
from objtrack_cli.core.evaluate import evaluate, self_duplicates
from objtrack_cli.core.lift import lift_detections, lift_key
from objtrack_cli.core.objmap import ObjectMap
from objtrack_cli.core.params import MapParams
from objtrack_cli.core.types import Camera, Observation
from objtrack_cli.errors import ConfigError, ObjtrackError
from objtrack_cli.evaluation import entry_from_object, find_gt, load_gt
from objtrack_cli.io.inputs import path_text
from objtrack_cli.pipeline import frames_with_detections, opened, reader_warnings, settle_up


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
        values = [
            cast(number(v, f"sweep value {v.strip()!r}", text=True))
            for v in text.split(",")
            if v.strip()
        ]
    except BadNumber as err:
        raise ConfigError(f"cannot read sweep {text!r}: {err}") from None
    if not values:
        raise ConfigError(f"cannot read sweep {text!r}: it names no value")
    return list(dict.fromkeys(values))  # a value given twice is one setting, not two rows


DEPTH_THUMB = 4  # the cached depth is this many times smaller (visibility checks only)


@dataclass
class CachedFrame:
    index: int
    stamp_ns: int
    camera: Camera
    observations: dict[tuple, list[Observation | None]]  # by core.lift.lift_key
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
    with opened(bag_path, settings) as (bag, source, dets):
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
            "warnings": reader_warnings(bag, source),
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


def collect_task(given, settings: RunSettings, lifts: list[MapParams], gt_path, cwd=None):
    """A bag's piece of a compare (here or on a worker; relative paths from `cwd`): its cached
    frames, and (class names, info, ground truth) -- the frames stay where they were made,
    for the settings' pieces."""
    from objtrack_cli.remote import local_input, resolved

    with local_input(given, cwd) as bag:
        frames, names, info = collect(bag, settings, lifts)
        path = resolved(gt_path, cwd) if gt_path else find_gt(bag)
        gt = load_gt(path) if path else None
    return frames, (names, info, gt)


def settings_task(frames, params: list[MapParams], class_names, gt, gate, up) -> list[dict]:
    """A chunk of the sweep over one bag's cached frames: a row per setting."""
    return [run_setting(frames, p, class_names, gt, gate, up) for p in params]


def compare(
    bags: list[Path | str],
    settings: RunSettings | list[RunSettings],
    grid: dict[str, list],
    gt_paths: list[Path | None],
    gate: float,
    jobs: int = 1,
    bases: dict[str, MapParams] | None = None,
    executor=None,
    progress: Callable[[int], None] | None = None,
    failures: dict[int, Exception] | None = None,
) -> list[dict]:
    """Rows of metrics, one per bag and setting (plus '(all)' rows for several bags).

    `bases` are the starting parameters by preset name (default: the settings' own); the
    sweep `grid` is applied on top of each. Each bag is read once (a piece of `executor`,
    else of a local one with `jobs` processes), then its settings are evaluated in chunks
    (pieces too) as soon as its frames are there; the rows come out in the same order
    whatever ran them. `progress(n)` is told of every n (bag, setting) pairs evaluated.
    `settings` may be one per bag (their own detections files); they differ in nothing else.
    `failures`: where a bag that cannot be read goes (bag index -> its error) while the other
    bags are swept; without it the first such error stops the comparison.
    """
    first = settings[0] if isinstance(settings, list) else settings
    bases = bases or {first.preset: first.params}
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
    if executor is None:
        from objtrack_cli.executors import ExecutorOptions, executor_for

        with executor_for(ExecutorOptions(jobs=jobs), max(len(bags), len(param_sets))) as ex:
            return compare(
                bags, settings, grid, gt_paths, gate, jobs, bases, ex, progress, failures
            )
    params = [p for _, p in param_sets]
    lost: dict[int, Exception] = {}
    results, infos = _sweep(executor, bags, settings, params, gt_paths, gate, progress, lost)
    if lost and (failures is None or len(lost) == len(bags)):
        raise lost[min(lost)]
    if failures is not None:
        failures.update(lost)
    rows = []
    for b, bag in enumerate(bags):
        if b in lost:
            continue
        for j, (name, p) in enumerate(param_sets):
            row = {
                "bag": path_text(bag),
                "preset": name,
                "alpha": p.alpha,
                "label_policy": p.label_policy,
                "association": p.association,
                "iou": p.iou_threshold,
                "dmin": p.dmin,
                "dmax": p.dmax,
                "lift": p.lift,
            }
            row.update(results[b, j])
            row["frames"] = infos[b]["frames"]
            # a bag cut short or damaged is scored on what could be read: said with its rows
            row["warnings"] = "; ".join(infos[b]["warnings"])
            rows.append(row)
    if len(bags) - len(lost) > 1:
        rows += aggregate(rows)
    return rows


def collect_or_error(*args):
    """collect_task, or (None, the error that stopped it: a bag that cannot be read, or whose
    detections cannot be made): one bag's failure is not the comparison's. The pair keeps
    collect_task's (frames, small) shape, which a Ray task returns as two objects."""
    try:
        return collect_task(*args)
    except ObjtrackError as err:
        return None, err


def _sweep(ex, bags, settings, params, gt_paths, gate, progress, lost) -> tuple[dict, dict]:
    """Every (bag, setting) result, and each bag's info: bags read at most `ex.workers` at a
    time (their frames held meanwhile), each bag's settings in chunks once it is read; the
    bags that could not be read go into `lost` (index -> error)."""
    size = max(1, len(params) // (4 * ex.workers))
    chunks = [list(range(i, min(i + size, len(params)))) for i in range(0, len(params), size)]
    todo = list(enumerate(bags))[::-1]
    cwd = os.getcwd() if ex.kind == "ray" else None  # a worker may run in another folder
    running: dict = {}
    results: dict = {}
    infos: dict = {}
    while todo or running:
        while todo and sum(kind == "collect" for kind, *_ in running.values()) < ex.workers:
            b, bag = todo.pop()
            gt = None if gt_paths[b] is None else str(gt_paths[b])
            mine = settings[b] if isinstance(settings, list) else settings
            task = ex.submit(collect_or_error, bag, mine, params, gt, cwd, keep=True, detector=True)
            running[task] = ("collect", b)
        task, result = ex.wait_any()
        kind, b, *chunk = running.pop(task)
        if kind == "collect":
            frames, small = result
            if isinstance(small, ObjtrackError):
                lost[b] = small
                continue
            names, info, gt = small
            infos[b] = info
            for c in chunks:
                part = [params[j] for j in c]
                running[ex.submit(settings_task, frames, part, names, gt, gate, info["up"])] = (
                    "settings",
                    b,
                    c,
                )
        else:
            results.update({(b, j): row for j, row in zip(chunk[0], result, strict=True)})
            if progress is not None:
                progress(len(result))
    return results, infos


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


def gt_for(bags: list[Path | str], gt: Path | None) -> list[Path | None]:
    """--gt for every bag, else each bag's sidecar (a bag given as a URL: the sidecar beside
    it is copied with it and found there)."""
    from objtrack_cli.remote import is_url

    if gt is not None:
        return [gt] * len(bags)
    return [None if is_url(b) else find_gt(b) for b in bags]
