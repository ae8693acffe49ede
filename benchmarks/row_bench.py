"""Row scans split into trees and labelled end to end, against the truth of ``prune-data synth --rows``.

For every row of the given row orchards (``prune-data synth --rows`` folders; procedural and
real-geometry trees are reported apart, keys of the second ending in ``_real_geometry``):

- ``prune-data split`` of the before and after row (timed, in this process);
- ``split_accuracy``: the share of the before row's wood points that went to the split tree
  standing on their true tree's trunk (a point in no tree, or in a neighbour's, is a miss);
- ``f1_min_row``: each true tree's label F1 (removed wood), labelled from its split files, over
  the row's points of that tree and of its split files; beside it ``f1_min_true_split``, the
  same labelling of the true per-tree files cut from the same row scans by the true tree ids
  (the after points moved by the split's row registration), so that the difference is the
  split's alone.

Usage::

    prune-data synth --rows --out rows_proc/
    prune-data synth --rows --models ../shared/data/qsm_models --out rows_real/
    python benchmarks/row_bench.py --rows rows_proc/ --rows rows_real/
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import laspy
import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import GEOMETRIES, machine, peak_rss_gb, suffix  # noqa: E402
from benchmarks.label_bench import scores  # noqa: E402
from prune_data.io import write_points_las  # noqa: E402
from prune_data.label import LabelConfig, label_files  # noqa: E402
from prune_data.split import SOURCE_INDEX, SplitConfig, split_rows  # noqa: E402
from prune_data.synth.orchard import ROWS_DIR, TRUE_LABEL, TRUE_TREE  # noqa: E402


def _match(split_trees: list[dict], true_trees: list[dict], within_m: float = 0.25) -> dict[str, int]:
    """Split tree id -> true tree number, by the trunk position (0: none within ``within_m``)."""
    tx = np.array([t["position_world"][:2] for t in true_trees])
    out = {}
    for t in split_trees:
        d = np.linalg.norm(tx - np.asarray(t["position_world"][:2]), axis=1)
        k = int(np.argmin(d))
        out[t["tree_id"]] = true_trees[k]["true_tree"] if d[k] < within_m else 0
    return out


def _label(before: Path, after: Path, out: Path) -> np.ndarray | None:
    try:
        result, _ = label_files(before, after, out, LabelConfig(), overwrite=True)
    except Exception as exc:  # noqa: BLE001 - a refused tree is reported, not fatal
        Console(stderr=True).log(f"{before.parent.name}: {exc}")
        return None
    return result.labels


def row_scores(row_dir: Path, work: Path, console: Console) -> dict:
    true_trees = json.loads((row_dir / "trees.json").read_text())["trees"]
    t0 = time.perf_counter()
    summary = split_rows(row_dir / "before.laz", row_dir / "after.laz", work / "split", SplitConfig())
    seconds = time.perf_counter() - t0
    before = laspy.read(row_dir / "before.laz")
    tree_of, label_of = np.asarray(before[TRUE_TREE]).astype(np.int64), np.asarray(before[TRUE_LABEL])
    match = _match(summary.trees, true_trees)
    assigned = np.zeros(len(tree_of), np.int64)
    files = {}
    for t in summary.trees:
        idx = np.asarray(laspy.read(work / "split" / t["tree_id"] / "before.laz")[SOURCE_INDEX]).astype(np.int64)
        assigned[idx] = match[t["tree_id"]]
        files[t["tree_id"]] = idx
    wood = tree_of > 0
    row = {"row": row_dir.name, "trees": len(true_trees), "found": sum(v > 0 for v in match.values()),
           "posts": len(summary.posts), "points": len(tree_of), "split_s": seconds,
           "split_accuracy": float((assigned[wood] == tree_of[wood]).mean())}
    # labels from the split files, scored on the row
    f1_split, f1_true = {}, {}
    for tid, k in match.items():
        if k == 0 or not (work / "split" / tid / "after.laz").exists():
            continue
        labels = _label(work / "split" / tid / "before.laz", work / "split" / tid / "after.laz", work / f"{tid}.labels.laz")
        if labels is None:
            continue
        pred = np.zeros(len(tree_of), np.uint8)
        pred[files[tid]] = labels == 1
        universe = (tree_of == k)
        universe[files[tid]] = True
        truth = ((tree_of == k) & (label_of == 1)).astype(np.uint8)
        f1_split[k] = scores(pred[universe], truth[universe])["f1"]
    # the true per-tree files of the same scans
    after = laspy.read(row_dir / "after.laz")
    a_tree = np.asarray(after[TRUE_TREE]).astype(np.int64)
    a_pts = np.column_stack([after.x, after.y, after.z])
    T = np.asarray(summary.T_before_after)
    a_pts = a_pts @ T[:3, :3].T + T[:3, 3]
    b_pts = np.column_stack([before.x, before.y, before.z])
    for t in true_trees:
        k = t["true_tree"]
        folder = work / "true" / f"k{k}"
        folder.mkdir(parents=True, exist_ok=True)
        write_points_las(folder / "before.laz", b_pts[tree_of == k])
        write_points_las(folder / "after.laz", a_pts[a_tree == k])
        labels = _label(folder / "before.laz", folder / "after.laz", folder / "before.labels.laz")
        if labels is not None:
            f1_true[k] = scores(labels, label_of[tree_of == k])["f1"]
    row["f1_min_row"] = min(f1_split.values()) if f1_split else float("nan")
    row["f1_median_row"] = statistics.median(f1_split.values()) if f1_split else float("nan")
    row["f1_min_true_split"] = min(f1_true.values()) if f1_true else float("nan")
    row["labelled"] = f"{len(f1_split)}/{len(true_trees)}"
    console.log(f"{row_dir.name}: split {row['split_accuracy']:.3f}, F1 min {row['f1_min_row']:.3f} "
                f"(true split {row['f1_min_true_split']:.3f}), {seconds:.1f} s")
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=Path, action="append", required=True, help="A prune-data synth --rows folder (repeatable).")
    args = parser.parse_args()
    console = Console(stderr=True)
    results = []
    for folder in args.rows:
        manifest = json.loads((folder / "manifest.json").read_text())
        geometry = "real_geometry" if manifest["config"].get("models") else "procedural"
        for row_dir in sorted((folder / ROWS_DIR).iterdir()):
            with tempfile.TemporaryDirectory(prefix="row_bench_") as tmp:
                results.append({"geometry": geometry, **row_scores(row_dir, Path(tmp), console)})
    table = Table(title="row scans split and labelled end to end (label F1 of removed wood)")
    cols = ["geometry", "row", "trees", "found", "posts", "points", "split_accuracy", "f1_min_row", "f1_min_true_split",
            "labelled", "split_s"]
    for c in cols:
        table.add_column(c, justify="right")
    for r in results:
        table.add_row(*(f"{r[c]:.3f}" if isinstance(r[c], float) else (f"{r[c]:,}" if isinstance(r[c], int) else str(r[c]))
                        for c in cols))
    Console(width=200).print(table)
    headline: dict = {}
    for geometry in GEOMETRIES:
        mine = [r for r in results if r["geometry"] == geometry]
        if not mine:
            continue
        sfx = suffix(geometry)
        accuracy = [r["split_accuracy"] for r in mine]
        headline.update({
            f"rows{sfx}": len(mine),
            f"split_accuracy{sfx}": min(accuracy), f"split_accuracy_median{sfx}": statistics.median(accuracy),
            f"trees_found{sfx}": f"{sum(r['found'] for r in mine)}/{sum(r['trees'] for r in mine)}",
            f"f1_min_row{sfx}": min(r["f1_min_row"] for r in mine),
            f"f1_min_true_split{sfx}": min(r["f1_min_true_split"] for r in mine),
            f"split_s_per_million_points{sfx}": statistics.median(r["split_s"] / (r["points"] / 1e6) for r in mine),
        })
    print(json.dumps({**headline, "peak_gb": peak_rss_gb(), "machine": machine()}))


if __name__ == "__main__":
    main()
