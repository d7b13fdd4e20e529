"""`objtrack eval`: score a map against ground truth."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from objtrack_cli.cli.app import command
from objtrack_cli.cli.options import option
from objtrack_cli.errors import ConfigError


@command("eval")
def eval_cmd(
    map_path: Annotated[
        Path,
        typer.Argument(
            metavar="MAP",
            help="objects.json, an objtrack output folder, or a BenchBot results file.",
        ),
    ],
    gt: Annotated[
        Path,
        option(
            "--gt",
            metavar="FILE",
            help="Ground truth: <bag>.gt.json from simulate, or BenchBot ground truth.",
        ),
    ],
    gate: Annotated[
        float, option("--gate", metavar="M", help="Max centre distance of a match, metres.")
    ] = 0.5,
    json_out: Annotated[bool, option("--json", help="Print the metrics as JSON.")] = False,
) -> None:
    """Score a map against ground truth: precision, recall, F1, class accuracy, duplicates, flips, OMQ.

    Lists which object matched each ground-truth object, and the false positives.
    """
    from objtrack_cli.cli.term import visible
    from objtrack_cli.core.evaluate import evaluate
    from objtrack_cli.evaluation import (
        flat_box_note,
        foreign_class_note,
        load_gt,
        load_map,
        world_frames,
    )
    from objtrack_cli.numbers import BadNumber, number

    try:
        number(gate, "--gate", above=0.0)
    except BadNumber as err:
        raise ConfigError(str(err)) from None
    objects, truth = load_map(map_path), load_gt(gt)
    metrics = evaluate(objects, truth, gate)
    notes = []
    ours, theirs = world_frames(map_path, gt)
    if ours and theirs and ours != theirs:
        notes.append(
            f"the map is in frame '{ours}', the ground truth in '{theirs}': scored as if they "
            "were one frame"
        )
    notes += [n for n in (foreign_class_note(metrics), flat_box_note(objects, truth)) if n]
    if notes:
        metrics["note"] = "; ".join(notes)
        for note in notes:
            typer.echo(f"objtrack: note: {visible(note)}", err=True)
    if json_out:
        typer.echo(json.dumps(metrics, indent=2))
        return
    print_metrics(metrics, gate)


def _object(row: dict) -> str:
    """An objtrack object as its id (`#12`); older metrics name only its place in the map."""
    from objtrack_cli.cli.term import esc

    if row.get("object_id") is not None:
        return f"#{esc(row['object_id'])}"
    if row.get("map_index") is not None:
        return f"map[{row['map_index']}]"
    return "-"


def print_metrics(metrics: dict, gate: float) -> None:
    from rich.console import Console
    from rich.table import Table

    from objtrack_cli.cli.term import esc  # ids and classes come from the files as written

    con = Console()
    table = Table(title="ground-truth objects", show_edge=False)
    omq_pairs = any("omq_object_id" in r for r in metrics["per_object"])
    cols = ["gt", "class", "object", "as", "distance m", *(["OMQ pair"] * omq_pairs), "quality"]
    for col in cols:
        table.add_column(col, justify="right" if col in ("distance m", "quality") else "left")
    for r in metrics["per_object"]:
        matched = r.get("map_class") is not None
        row = [
            esc(r["gt_id"]),
            esc(r["gt_class"]) + (" (difficult)" if r.get("difficult") else ""),
            _object(r) if matched else "missed",
            esc(r["map_class"] or ""),
            "" if r["distance"] is None else f"{r['distance']:.2f}",
        ]
        if omq_pairs:  # OMQ pairs by quality, not by distance: its partner may differ
            pair = r.get("omq_object_id")
            row.append("" if pair is None else f"#{esc(pair)}")
        table.add_row(*row, f"{r['quality']:.2f}")
    con.print(table)
    false_positives = metrics.get("false_positives")
    if false_positives:
        fp = Table(title="false positives (objects matching no ground truth)", show_edge=False)
        for col in ("object", "class", "nearest gt", "distance m"):
            fp.add_column(col, justify="right" if col == "distance m" else "left")
        for r in false_positives:
            fp.add_row(
                _object(r),
                esc(r.get("class", "")),
                "" if r.get("nearest_gt") is None else esc(r["nearest_gt"]),
                "" if r.get("distance") is None else f"{r['distance']:.2f}",
            )
        con.print(fp)
    m = metrics
    fp_count = len(false_positives) if false_positives is not None else m["objects"] - m["matched"]
    text = (
        f"objects {m['objects']} / ground truth {m['ground_truth']}, matched {m['matched']} "
        f"within {gate} m, false positives {fp_count}: precision {m['precision']:.3f} "
        f"recall {m['recall']:.3f} F1 {m['f1']:.3f}; class accuracy {m['class_accuracy']:.3f}, "
        f"class-aware F1 {m['class_f1']:.3f}; duplicates {m['duplicates']}, "
        f"label flips {m['label_flips']}, OMQ {m['omq']:.3f}"
    )
    con.print(text, highlight=False)  # rich wraps it between words
