"""Pictures people look at first. Imported only when a plot is asked for (matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from objtrack_cli.core.types import MapObject
from objtrack_cli.io.writers import class_colour


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_map(
    ax,
    trajectory: list[list[float]],
    objects: list[MapObject],
    gt: list[dict] | None = None,
    frame: str | None = None,
) -> None:
    """Top-down (x, y) view in the world `frame`: trajectory, objects as labelled squares;
    * marks a changed class."""
    from matplotlib.patches import Rectangle

    if trajectory:
        t = np.asarray(trajectory)
        ax.plot(t[:, 0], t[:, 1], "-", color="0.35", lw=1.2, label="camera path")
        ax.plot(t[0, 0], t[0, 1], "o", color="0.35", ms=5, label="start")
    for g in gt or []:
        lo, hi = np.asarray(g["aabb"][0]), np.asarray(g["aabb"][1])
        ax.add_patch(Rectangle(lo[:2], *(hi - lo)[:2], fill=False, ls="--", ec="0.6", lw=1))
    for o in objects:
        w = max(o.size[0], 0.05)
        colour = class_colour(o.class_name)
        ax.add_patch(
            Rectangle(
                (o.position[0] - w / 2, o.position[1] - w / 2),
                w,
                w,
                fc=(*colour, 0.45),
                ec=colour,
                lw=1.5,
            )
        )
        mark = "*" if len(o.class_counts) > 1 else ""
        ax.annotate(
            f"#{o.id} {o.class_name}{mark}",
            (o.position[0], o.position[1] + w / 2),
            fontsize=7,
            ha="center",
            va="bottom",
        )
    ax.set_aspect("equal", adjustable="datalim")
    where = f" in {frame}" if frame else ""
    ax.set_xlabel(f"x [m]{where}")
    ax.set_ylabel(f"y [m]{where}")
    if trajectory:
        ax.legend(loc="best", fontsize=7, framealpha=0.8)
    ax.grid(True, lw=0.3)
    ax.autoscale_view()


def save_map_png(
    path: Path, trajectory, objects: list[MapObject], title: str, gt=None, frame=None
) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 7), dpi=100)
    draw_map(ax, trajectory, objects, gt, frame)
    ax.set_title(title + "\n(* = detector gave more than one class)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)


def save_compare_png(path: Path, rows: list[dict], metric: str) -> None:
    """Metric against alpha, one line per (label policy, association, ...) setting."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 5), dpi=100)
    groups: dict[str, list[tuple[float, float]]] = {}
    settings = ("preset", "label_policy", "association", "iou", "dmin", "dmax")
    varies = [k for k in settings if len({str(r.get(k)) for r in rows}) > 1]
    for r in rows:
        if r.get(metric) is None:
            continue
        key = " / ".join(f"{r[k]}" if k in ("preset", "label_policy", "association") else
                         f"{k} {r[k]:g}" for k in varies) or f"{r['label_policy']}"  # fmt: skip
        groups.setdefault(key, []).append((r["alpha"], r[metric]))
    for key, pts in sorted(groups.items()):
        pts.sort()
        xs, ys = zip(*pts, strict=True)
        ax.plot(xs, ys, "o-", ms=3, label=key)
    ax.set_xlabel("alpha (weight of the class probability in S_obj)")
    ax.set_ylabel(metric)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
