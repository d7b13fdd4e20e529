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


NUMERIC_SETTINGS = ("alpha", "iou", "dmin", "dmax")
CATEGORICAL_SETTINGS = ("preset", "label_policy", "association", "lift")
METRIC_NAMES = {
    "class_f1": "class-aware F1",
    "f1": "F1",
    "omq": "OMQ",
    "self_duplicates": "duplicate pairs",
    "label_flips": "label flips",
    "objects": "objects",
}


def save_compare_png(path: Path, rows: list[dict], metric: str, title: str = "compare") -> None:
    plt = _pyplot()
    fig = compare_figure(rows, metric, title)
    fig.savefig(path, metadata={"Software": None}, bbox_inches="tight")
    plt.close(fig)


def compare_figure(rows: list[dict], metric: str, title: str = "compare"):
    """The swept settings against the metrics, one panel per metric and one line per setting
    of the other swept keys: with ground truth class-aware F1, F1 and OMQ, without it what
    can be counted (duplicate pairs, label flips, objects). The legend sits outside the data."""
    from matplotlib.ticker import MaxNLocator

    plt = _pyplot()
    with_gt = metric not in ("self_duplicates", "objects")
    metrics = (
        ["class_f1", "f1", "omq"] if with_gt else ["self_duplicates", "label_flips", "objects"]
    )
    metrics = [m for m in metrics if any(r.get(m) is not None for r in rows)]
    varies = [
        k
        for k in (*NUMERIC_SETTINGS, *CATEGORICAL_SETTINGS)
        if len({str(r.get(k)) for r in rows}) > 1
    ]
    numeric = [k for k in varies if k in NUMERIC_SETTINGS]
    # x: the numeric setting with the most values (else each setting a point on its own)
    x_key = max(numeric, key=lambda k: len({r[k] for r in rows})) if numeric else None
    others = [k for k in varies if k != x_key]

    def label(r: dict) -> str:
        parts = [f"{k} {r[k]:g}" if k in NUMERIC_SETTINGS else str(r[k]) for k in others]
        return " / ".join(parts) or str(r.get("label_policy", "setting"))

    fig, axes = plt.subplots(len(metrics), 1, figsize=(8, 2.2 * len(metrics) + 0.8), dpi=100,
                             sharex=True, squeeze=False)  # fmt: skip
    names = sorted({label(r) for r in rows}) if x_key else [label(r) for r in rows]
    for ax, m in zip(axes[:, 0], metrics, strict=True):
        values = [r[m] for r in rows if r.get(m) is not None]
        if x_key:
            for i, name in enumerate(names):
                pts = sorted(
                    (r[x_key], r[m]) for r in rows if label(r) == name and r.get(m) is not None
                )
                if pts:
                    xs, ys = zip(*pts, strict=True)
                    # Lines that coincide stay visible: each has its own marker and dash.
                    style = {"marker": "osD^v<>"[i % 7], "ls": ("-", "--", ":", "-.")[i % 4]}
                    ax.plot(xs, ys, ms=4, alpha=0.85, label=name, **style)
        else:
            ax.plot(range(len(rows)), [r.get(m) for r in rows], "o", ms=5)
        same = " (the same for every setting)" if len(set(values)) == 1 else ""
        ax.set_ylabel(METRIC_NAMES.get(m, m), fontsize=8)
        ax.set_title(METRIC_NAMES.get(m, m) + same, fontsize=8, loc="left")
        if m in ("self_duplicates", "label_flips", "objects"):  # counts: from 0, whole numbers
            ax.set_ylim(0, max(values, default=0) * 1.15 + 1)
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        else:  # scores in [0, 1]
            ax.set_ylim(0, 1.02)
        ax.grid(True, lw=0.3)
    bottom = axes[-1, 0]
    if x_key:
        bottom.set_xlabel(
            "alpha (weight of the class probability in S_obj)" if x_key == "alpha" else x_key
        )
        if len(names) > 1:
            handles, labels = axes[0, 0].get_legend_handles_labels()
            fig.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.0, 0.95), fontsize=7)
    else:
        bottom.set_xticks(range(len(rows)), names, rotation=30, ha="right", fontsize=7)
    note = "" if with_gt else " (no ground truth: counts only)"
    fig.suptitle(f"{title}{note}", fontsize=10)
    fig.tight_layout()
    return fig
