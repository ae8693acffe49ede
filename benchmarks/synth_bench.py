"""Orchard simulator benchmark: the default 21-tree TLS orchard, its cost and its statistics.

Generates the default orchard (``prune-data synth`` defaults) in a fresh process while
sampling the memory of that process and its workers, then reads the manifest and the
truth files: wall time, peak memory (the whole process tree), points per tree, cuts per
tree, tree heights, branch counts, share of removed points. With ``--picture PNG`` it
also renders a 2D and a spindle tree, before and after, coloured by the true labels.

Usage::

    python benchmarks/synth_bench.py [--quick] [--out DIR] [--picture docs/img/orchard_trees.png]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import machine  # noqa: E402


def run_synth(out: Path, trees: int) -> tuple[float, float]:
    """Run the CLI in a fresh process; returns wall seconds and peak GB over its process tree."""
    import psutil

    cmd = [sys.executable, "-m", "prune_data.cli", "synth", "--out", str(out), "--trees", str(trees), "--overwrite"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    peak = 0
    done = threading.Event()

    def sample() -> None:
        nonlocal peak
        root = psutil.Process(proc.pid)
        while not done.is_set():
            try:
                rss = root.memory_info().rss + sum(c.memory_info().rss for c in root.children(recursive=True))
                peak = max(peak, rss)
            except psutil.Error:
                pass
            time.sleep(0.2)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    _, stderr = proc.communicate()
    done.set()
    th.join()
    if proc.returncode != 0:
        raise RuntimeError(f"prune-data synth failed: {stderr.decode()[-2000:]}")
    return time.perf_counter() - t0, peak / 1e9


def picture(out: Path, path: Path) -> None:
    import pyarrow.parquet as pq

    from scipy.spatial import cKDTree

    from prune_data.io import read_cloud
    from prune_data.plot import render_clouds

    manifest = json.loads((out / "manifest.json").read_text())
    panels = []
    for structure in ("2d", "spindle"):
        meta = next(t for t in manifest["trees"] if t["structure"] == structure)
        d = out / meta["tree_id"]
        table = pq.read_table(d / "truth" / "before_points.parquet")
        labels, part = table["label"].to_numpy(), table["part"].to_numpy()
        before = read_cloud(d / "before.laz").points_world
        after = read_cloud(d / "after.laz").points_world
        T = np.asarray(json.loads((d / "truth" / "T_before_after.json").read_text())["T_before_after"])
        after = after @ T[:3, :3].T + T[:3, 3]
        target = part == 0
        # the after scan has no truth of its own: show what lies on the target tree's surface
        near, _ = cKDTree(before[target]).query(after, distance_upper_bound=0.01)
        on_tree = np.isfinite(near)
        panels.append((f"{meta['tree_id']} {structure} before", before[target], labels[target]))
        panels.append((f"{meta['tree_id']} {structure} after", after[on_tree], np.zeros(int(on_tree.sum()), np.uint8)))
    render_clouds(panels, path, title="synthetic orchard, target trees only: true labels (red: removed by the rule engine's cuts)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="4 trees instead of 21")
    ap.add_argument("--out", type=Path, default=None, help="keep the orchard here (default: a temporary folder)")
    ap.add_argument("--picture", type=Path, default=None, help="render a 2D and a spindle tree to this PNG")
    args = ap.parse_args()
    trees = 4 if args.quick else 21
    console = Console(width=160)
    with tempfile.TemporaryDirectory(prefix="synth_bench_") as tmp:
        out = args.out or Path(tmp) / "orchard"
        seconds, peak_gb = run_synth(out, trees)
        manifest = json.loads((out / "manifest.json").read_text())
        metas = manifest["trees"]
        pts = [m["points"]["before"] for m in metas]
        tree_pts = [m["points"]["tree"] for m in metas]
        cuts = [m["cuts"] for m in metas]
        share = [m["points"]["removed"] / max(m["points"]["tree"], 1) for m in metas]
        table = Table(title=f"synthetic orchard, {trees} trees (seed 0)")
        for col in ["", "2d", "spindle", "all"]:
            table.add_column(col, justify="right")

        def stat(key, fmt, pick=lambda m, k: m[k]):
            row = []
            for group in ("2d", "spindle", None):
                vals = [pick(m, key) for m in metas if group is None or m["structure"] == group]
                row.append(f"{fmt(statistics.median(vals))} ({fmt(min(vals))}-{fmt(max(vals))})" if vals else "-")
            return row

        table.add_row("trees", *[str(sum(1 for m in metas if g is None or m["structure"] == g)) for g in ("2d", "spindle", None)])
        table.add_row("height m, median (range)", *stat("height_m", lambda v: f"{v:.2f}"))
        table.add_row("branches", *stat("branches", lambda v: f"{v:.0f}"))
        table.add_row("cuts per tree", *stat("cuts", lambda v: f"{v:.0f}"))
        table.add_row("points per before scan", *stat("before", lambda v: f"{v:,.0f}", lambda m, k: m["points"][k]))
        table.add_row("tree points per before scan", *stat("tree", lambda v: f"{v:,.0f}", lambda m, k: m["points"][k]))
        table.add_row("removed share of tree points", *stat("removed", lambda v: f"{v:.3f}", lambda m, k: m["points"][k] / max(m["points"]["tree"], 1)))
        console.print(table)
        rules = Counter(r for m in metas for r in m["cut_rules"])
        console.print("cuts by rule: " + ", ".join(f"{k} {v}" for k, v in rules.most_common()))
        console.print(f"wall {seconds:.1f} s, peak {peak_gb:.2f} GB (process tree), machine: {machine()}")
        if args.picture:
            picture(out, args.picture)
            console.print(f"picture: {args.picture}")
    print(json.dumps({
        "seconds_21_trees": None if args.quick else seconds,
        "seconds": seconds,
        "trees": trees,
        "peak_gb": peak_gb,
        "points_per_tree_median": statistics.median(pts),
        "tree_points_per_tree_median": statistics.median(tree_pts),
        "cuts_per_tree_mean": statistics.mean(cuts),
        "removed_share_median": statistics.median(share),
        "machine": machine(),
        "quick": bool(args.quick),
    }))


if __name__ == "__main__":
    main()
