"""Pictures people look at first. Imported only when a plot is asked for (matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from objtrack_cli.core.geometry import horizontal_axes
from objtrack_cli.core.types import MapObject


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def class_colours(names) -> dict[str, tuple]:
    """One colour per class of this map, from a qualitative palette (tab20, then tab20b):
    distinct for up to 40 classes, assigned in name order so that a map is always drawn alike."""
    from matplotlib import colormaps

    palette = list(colormaps["tab20"].colors) + list(colormaps["tab20b"].colors)
    return {n: palette[i % len(palette)][:3] for i, n in enumerate(sorted(set(names)))}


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
) -> None:
    """A true top-down view in the world `frame` (looking down the world's `up`): the camera
    path, the objects' footprints coloured by class and labelled, the ground truth's boxes
    dashed when given; * marks an object the detector gave several classes."""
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
    colours = class_colours(o.class_name for o in objects)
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
    path: Path, trajectory, objects: list[MapObject], title: str, gt=None, frame=None, up=None
) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 7), dpi=100)
    draw_map(ax, trajectory, objects, gt, frame, up if up is not None else (0.0, 0.0, 1.0))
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
