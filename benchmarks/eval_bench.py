"""Evaluation benchmark: every method over a dataset version, with the runner, and the report.

Runs ``prune-eval run`` for each method (the paper's seven and ours) and each contact rule
(``--contact``: wrench, the real robot's, and rigid, the paper's simulation) on the same trials,
then ``prune-eval report`` over them. Reported per method and rule (keys end in ``_<method>_<rule>``):
planning success, overall success, the median planning time of successful trials (reachable trials
only) and the wall time in minutes; the share of the trials that are reachable and of the cuts
reachable from at least one base pose; the minutes of all methods under each rule.

Usage::

    python benchmarks/eval_bench.py --quick                               # the built-in example
    python benchmarks/eval_bench.py --dataset /tmp/orchard21.lance [--bases 0-7] [--timeout 30] [--contact wrench,rigid]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import machine  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=None, help="PATH[@VERSION] (default: the built-in example)")
    ap.add_argument("--bases", default="0-7")
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--max-cuts", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--methods", default="ompl-rrtc,ompl-rrtc-pbs,vamp-rrtc,vamp-rrtc-pbs,ae1,ae2,holistic,holistic-plus")
    ap.add_argument("--contact", default="wrench,rigid", help="contact rules, comma-separated")
    ap.add_argument("--out", type=Path, default=Path(".bench/eval"))
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()

    from rich.console import Console

    from prune_eval.report import write_report
    from prune_eval.runner import RunConfig, parse_bases, run
    from prune_eval.trees import example_dataset, list_tree_ids

    ref = args.dataset or example_dataset()
    bases = parse_bases("1,5" if args.quick else args.bases)
    timeout = 5.0 if args.quick else args.timeout
    max_cuts = 4 if args.quick and not args.max_cuts else args.max_cuts
    console = Console(stderr=True)
    rules = args.contact.split(",")
    runs, minutes, keys = [], {}, []
    for rule in rules:
        for method in args.methods.split(","):
            t0 = time.perf_counter()
            run_dir = run(RunConfig(method=method, dataset=ref, bases=bases, timeout_s=timeout, workers=args.workers,
                                    record="failures", out=str(args.out / "runs"), max_cuts=max_cuts, contact=rule))
            minutes[method, rule] = (time.perf_counter() - t0) / 60
            console.print(f"{method} ({rule}): {minutes[method, rule]:.1f} min -> {run_dir}")
            runs.append(run_dir)
            keys.append((method, rule))
    summary = write_report(runs, args.out / "report", overwrite=True)
    Console(width=200).print((args.out / "report" / "report.md").read_text())
    result = {}
    for method, rule in keys:
        row = summary[f"{method} {rule}" if len(rules) > 1 else method]  # the report's row labels
        name = f"{method}_{rule}"
        result[f"planning_success_{name}"] = round(float(row["planning_success"]), 3)
        result[f"overall_success_{name}"] = round(float(row["overall_success"]), 3)
        result[f"planning_time_median_s_{name}"] = round(float(row["planning_time_median_s"]), 3)
        result[f"minutes_{name}"] = round(minutes[method, rule], 2)
    import pandas as pd

    first = pd.read_parquet(runs[0] / "results.parquet")
    result["reachable_share_trials"] = round(float(first["reachable"].mean()), 3)
    result["reachable_share_cuts"] = round(float(first.groupby(["tree_id", "cut_id"])["reachable"].any().mean()), 3)
    n_trees = len(list_tree_ids(ref))
    result["trees"] = n_trees
    result["bases"] = list(bases)
    result["timeout_s"] = timeout
    if ("holistic", rules[0]) in minutes:
        result[f"minutes_holistic_{n_trees}_trees"] = round(minutes["holistic", rules[0]], 2)
    for rule in rules:
        result[f"minutes_all_methods_{rule}"] = round(sum(v for (m, r), v in minutes.items() if r == rule), 1)
    result["machine"] = machine()
    result["quick"] = args.quick
    print(json.dumps(result))


if __name__ == "__main__":
    main()
