"""Dataset benchmark: build the default synthetic orchard into a Lance dataset, then read it.

Generates the 21-tree default orchard (or takes ``--orchard DIR``), builds it into a
dataset (version 1), relabels one tree with the paper's rule into version 2, and times
``show``, reading one tree at the old version, reading it at the latest, and ``export``;
compares the dataset's size on disk with the LAZ files it came from.

Usage::

    python benchmarks/dataset_bench.py [--quick] [--orchard DIR]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import machine  # noqa: E402


def du(path: Path) -> int:
    return int(subprocess.check_output(["du", "-sb", str(path)]).split()[0])


def timed(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    from prune_data.change import ChangeConfig, ChangeMethod
    from prune_data.config import config_hash
    from prune_data.dataset import commit_properties, read_tree, summary, write_records
    from prune_data.dataset_io import build_dataset, export_dataset, pair_record
    from prune_data.io import read_cloud
    from prune_data.label import LabelConfig, label_pair
    from prune_data.synth.orchard import SynthConfig, synthesize

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a 4-tree orchard")
    ap.add_argument("--orchard", type=Path, default=None, help="an existing prune-data synth folder")
    args = ap.parse_args()
    console = Console(stderr=True)
    with tempfile.TemporaryDirectory(prefix="dataset_bench_") as tmp:
        tmp = Path(tmp)
        orchard = args.orchard
        if orchard is None:
            orchard = tmp / "orchard"
            console.log("generating the orchard")
            synthesize(SynthConfig(trees=4 if args.quick else 21), orchard)
        ds = tmp / "trees.lance"
        t0 = time.perf_counter()
        _, skipped = build_dataset(orchard, ds, LabelConfig(), progress=lambda t: console.log(f"built {t}"))
        seconds_build = time.perf_counter() - t0
        trees = summary(ds)["tree_id"].to_pylist()
        first = trees[0]
        cfg = LabelConfig(change=ChangeConfig(method=ChangeMethod.RADIUS))
        b, a = read_cloud(orchard / first / "before.laz"), read_cloud(orchard / first / "after.laz")
        rec = pair_record(first, b, a, label_pair(b, a, cfg), cfg, meta={}, sources={})
        write_records(ds, [rec], message=f"relabel {first} with the radius rule",
                      properties=commit_properties("relabel", config_sha256=config_hash(cfg), sources={}))
        repeats = 3 if args.quick else 5
        seconds_show = timed(lambda: summary(ds), repeats)
        seconds_old = timed(lambda: read_tree(f"{ds}@1", trees[len(trees) // 2]), repeats)
        seconds_latest = timed(lambda: read_tree(ds, trees[len(trees) // 2]), repeats)
        t0 = time.perf_counter()
        export_dataset(f"{ds}@1", tmp / "export")
        seconds_export = time.perf_counter() - t0
        laz = sum(du(orchard / t / f) for t in trees for f in ("before.laz", "after.laz"))
        size = du(ds)
        points = int(sum(r["n_before"] + r["n_after"] for r in summary(f"{ds}@1").to_pylist()))
    table = Table(title=f"tree dataset of {len(trees)} trees, {points:,} points")
    for c in ("step", "value"):
        table.add_column(c)
    table.add_row("build (label + write, one version)", f"{seconds_build:.1f} s ({seconds_build / len(trees):.1f} s per tree)")
    table.add_row("show (median)", f"{seconds_show * 1000:.0f} ms")
    table.add_row("read one tree at version 1 (median)", f"{seconds_old * 1000:.0f} ms")
    table.add_row("read one tree at the latest (median)", f"{seconds_latest * 1000:.0f} ms")
    table.add_row("export version 1", f"{seconds_export:.1f} s")
    table.add_row("dataset on disk (2 versions)", f"{size / 1e6:.1f} MB")
    table.add_row("source LAZ files", f"{laz / 1e6:.1f} MB")
    table.add_row("size ratio to LAZ", f"{size / laz:.2f}")
    Console(width=160).print(table)
    Console().print(f"machine: {machine()}")
    print(json.dumps({
        "seconds_build": seconds_build, "seconds_show": seconds_show, "seconds_read_old_tree": seconds_old,
        "seconds_read_latest_tree": seconds_latest, "seconds_export": seconds_export,
        "size_ratio_to_laz": size / laz, "trees": len(trees), "skipped": len(skipped), "machine": machine(), "quick": bool(args.quick),
    }))


if __name__ == "__main__":
    main()
