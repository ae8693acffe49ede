"""Reproducibility benchmark: does a method give the same trials when the same run is repeated?

Runs every method ``--runs`` times with the same config (the same trial seeds) and compares the
runs' per-trial outcomes (failure class, planning and overall success). Reported per method: how
many different outcome rows the runs gave (1: reproducible), and the lowest and highest overall
success (of the reachable trials). TRAC-IK races two solvers against a clock and OMPL's seed is process-wide, so the
methods that use either can differ from run to run; the methods on IKFlow and our planner should
not (docs/evaluation.md).

Usage::

    python benchmarks/repro_bench.py                       # the built-in example, bases 1 and 5
    python benchmarks/repro_bench.py --dataset /tmp/orchard21.lance --trees r0_t00 --runs 4
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import machine  # noqa: E402

OUTCOME_COLUMNS = ["tree_id", "base_pose", "cut_id", "reachable", "failure", "planning_success", "overall_success"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=None, help="PATH[@VERSION] (default: the built-in example)")
    ap.add_argument("--trees", default="", help="comma-separated tree ids (default: all)")
    ap.add_argument("--bases", default="1,5")
    ap.add_argument("--timeout", type=float, default=5.0)
    ap.add_argument("--max-cuts", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--methods", default="ompl-rrtc,ompl-rrtc-pbs,vamp-rrtc,vamp-rrtc-pbs,ae1,ae2,holistic,holistic-plus")
    ap.add_argument("--out", type=Path, default=Path(".bench/repro"))
    args = ap.parse_args()
    if args.runs < 2:
        ap.error("--runs must be at least 2 to compare runs")

    import pandas as pd
    from rich.console import Console
    from rich.table import Table

    from prune_eval.runner import RunConfig, parse_bases, run
    from prune_eval.trees import example_dataset

    ref = args.dataset or example_dataset()
    trees = tuple(t for t in args.trees.split(",") if t)
    console = Console(stderr=True)
    result, table = {}, Table(title=f"Outcomes of {args.runs} identical runs per method")
    for col in ("method", "trials", "distinct outcome rows", "overall success, lowest", "highest"):
        table.add_column(col, justify="left" if col == "method" else "right")
    for method in args.methods.split(","):
        rows = []
        for k in range(args.runs):
            run_dir = run(RunConfig(method=method, dataset=ref, trees=trees, bases=parse_bases(args.bases),
                                    timeout_s=args.timeout, workers=args.workers, record="none",
                                    out=str(args.out / method / str(k)), max_cuts=args.max_cuts))
            df = pd.read_parquet(run_dir / "results.parquet")
            rows.append(df.sort_values(["tree_id", "base_pose", "cut_id"])[OUTCOME_COLUMNS].reset_index(drop=True))
        distinct = len({tuple(map(tuple, r.astype(str).to_numpy())) for r in rows})
        success = [float(r.loc[r["reachable"], "overall_success"].mean()) for r in rows]
        result[method] = {"trials": len(rows[0]), "reachable": int(rows[0]["reachable"].sum()), "distinct_outcomes": distinct,
                          "overall_success_min": round(min(success), 3), "overall_success_max": round(max(success), 3)}
        table.add_row(method, str(len(rows[0])), str(distinct), f"{min(success):.3f}", f"{max(success):.3f}")
        console.print(f"{method}: {distinct} distinct outcome rows in {args.runs} runs")
    Console(width=200).print(table)
    print(json.dumps({"runs": args.runs, "methods": result, "machine": machine()}))


if __name__ == "__main__":
    main()
