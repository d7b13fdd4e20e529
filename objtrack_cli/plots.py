"""Pictures people look at first. Imported only when a plot is asked for (matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from objtrack_cli.colours import class_colours
from objtrack_cli.core.geometry import horizontal_axes
from objtrack_cli.core.types import MapObject


def _pyplot():
    """pyplot on the Agg backend, whatever MPLBACKEND says: objtrack only writes PNG files,
    and `import matplotlib` refuses a backend name it does not know (a typo in a shell
    profile) with an error that would have thrown away a finished run."""
    import os

    os.environ["MPLBACKEND"] = "agg"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def top_down(up) -> tuple[np.ndarray, np.ndarray, str, str]:
    """The two horizontal axes a top-down view plots (x and y for a z-up world) and their
    names: world axes where up is one, else 'horizontal 1/2'."""
    e1, e2 = horizontal_axes(up)

    def name(e):
        i = int(np.argmax(np.abs(e)))
        if abs(abs(e[i]) - 1.0) < 1e-6:
            return ("-" if e[i] < 0 else "") + "xyz"[i]
        return "[" + ", ".join(f"{v:.2f}" for v in e) + "]"

    return e1, e2, name(e1), name(e2)


def _footprint(o: MapObject, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """The object's outline seen from above, (4, 2) in the view's axes: its upright box turned
    by its yaw when it has surface points, else its world box's extent across up."""
    box = o.upright()
    if box is not None:
        axes = box.axes()
        corners = [
            box.center + sa * box.size[0] / 2 * axes[:, 0] + sb * box.size[1] / 2 * axes[:, 1]
            for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))
        ]
    else:
        lo, hi = o.bounds()
        pts = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        a, b = pts @ e1, pts @ e2
        w = max(float(a.max() - a.min()), 0.05)
        h = max(float(b.max() - b.min()), 0.05)
        ca, cb = float(a.mean()), float(b.mean())
        return np.array(
            [
                [ca - w / 2, cb - h / 2],
                [ca + w / 2, cb - h / 2],
                [ca + w / 2, cb + h / 2],
                [ca - w / 2, cb + h / 2],
            ]
        )
    c = np.asarray(corners)
    return np.stack((c @ e1, c @ e2), axis=1)


def draw_map(
    ax,
    trajectory: list[list[float]],
    objects: list[MapObject],
    gt: list[dict] | None = None,
    frame: str | None = None,
    up=(0.0, 0.0, 1.0),
    colours: dict[str, tuple[float, float, float]] | None = None,
) -> None:
    """A true top-down view in the world `frame` (looking down the world's `up`): the camera
    path, the objects' footprints coloured by class (`colours`: the run's MCAP colours, the
    3D panel's; others in name order) and labelled, the ground truth's boxes dashed when
    given; * marks an object the detector gave several classes."""
    from matplotlib.patches import Polygon, Rectangle

    e1, e2, n1, n2 = top_down(up)
    if trajectory:
        t = np.asarray(trajectory, dtype=float)
        a, b = t @ e1, t @ e2
        ax.plot(a, b, "-", color="0.35", lw=1.2, label="camera path")
        ax.plot(a[0], b[0], "o", color="0.35", ms=5, label="start")
    for i, g in enumerate(gt or []):
        lo, hi = np.asarray(g["aabb"][0], dtype=float), np.asarray(g["aabb"][1], dtype=float)
        pts = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        pa, pb = pts @ e1, pts @ e2
        ax.add_patch(
            Rectangle(
                (pa.min(), pb.min()),
                pa.max() - pa.min(),
                pb.max() - pb.min(),
                fill=False,
                ls="--",
                ec="0.55",
                lw=1,
                label="ground truth" if i == 0 else None,
            )
        )
    colours = class_colours((o.class_name for o in objects), colours)
    for o in objects:
        foot = _footprint(o, e1, e2)
        colour = colours[o.class_name]
        ax.add_patch(Polygon(foot, closed=True, fc=(*colour, 0.45), ec=colour, lw=1.5))
        mark = "*" if len(o.class_counts) > 1 else ""
        ax.annotate(
            f"#{o.id} {o.class_name}{mark}",
            (float(foot[:, 0].mean()), float(foot[:, 1].max())),
            fontsize=7,
            ha="center",
            va="bottom",
        )
    ax.set_aspect("equal", adjustable="datalim")
    where = f" in {frame}" if frame else ""
    ax.set_xlabel(f"{n1} [m]{where}")
    ax.set_ylabel(f"{n2} [m]{where}")
    if trajectory or gt:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.8)
    ax.grid(True, lw=0.3)
    ax.autoscale_view()


def save_map_png(
    path: Path,
    trajectory,
    objects: list[MapObject],
    title: str,
    gt=None,
    frame=None,
    up=None,
    colours: dict[str, tuple[float, float, float]] | None = None,
) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 7), dpi=100)
    up = up if up is not None else (0.0, 0.0, 1.0)
    draw_map(ax, trajectory, objects, gt, frame, up, colours)
    ax.set_title(title + "\n(* = detector gave more than one class)", fontsize=9)
    fig.tight_layout()
    # tight_layout leaves a placeholder layout engine behind, for which savefig first renders
    # the whole PNG once more into a buffer it drops (0.1 s of 0.2); the margins are set now
    fig.set_layout_engine(None)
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
