"""Registration benchmark: small_gicp's ICP against Open3D's, inside ``prune-data label``.

Over the trees of ``prune-data synth`` orchards (``--orchard``, repeatable; procedural and
real-geometry trees reported apart, the second's keys ending in ``_real_geometry``) and
``label_bench``'s synthetic pairs (``--pairs N``, re-scan misalignment up to 30 deg yaw, 0.5 m),
each pair is read once and labelled twice in this process, with ``register.icp: open3d`` (the
default) and ``register.icp: small_gicp``, in alternating order, after one warm-up of each. The
rest of labelling is the same for both (the yaw sweep, FPFH + RANSAC and the scoring are
Open3D's in both runs). Per engine: the registration stage's seconds (median, and the paired
ratio ``speedup_small_gicp_paired``, Open3D's seconds over small_gicp's per pair), rotation and
translation error against the true transform (median and max) and the label F1 of the default
method (min and median), on one core.

Usage::

    python benchmarks/icp_bench.py --orchard orchard/ --orchard orchard_real/ [--pairs 6]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import machine, orchard_trees, suffix  # noqa: E402
from benchmarks.label_bench import ORIGIN, alignment_error, pair_params, scores  # noqa: E402
from prune_data.io import read_cloud  # noqa: E402
from prune_data.label import LabelConfig, label_pair  # noqa: E402
from prune_data.register import IcpEngine, RegisterConfig  # noqa: E402
from prune_data.synth.pairs import load_truth, make_pair, write_pair  # noqa: E402

ENGINES = (IcpEngine.OPEN3D, IcpEngine.SMALL_GICP)


def _problems(orchards: list[Path], n_pairs: int, work: Path):
    """(name, geometry, before cloud, after cloud, truth labels, T_true, point the error is measured at)."""
    import pyarrow.parquet as pq

    for tree_dir, meta, geometry in orchard_trees(orchards):
        truth = pq.read_table(tree_dir / "truth" / "before_points.parquet")["label"].to_numpy()
        T_true = np.asarray(json.loads((tree_dir / "truth" / "T_before_after.json").read_text())["T_before_after"])
        yield (tree_dir.name, geometry, read_cloud(tree_dir / "before.laz"), read_cloud(tree_dir / "after.laz"), truth,
               T_true, np.asarray(meta["position_world"]) + [0, 0, 1.0])
    for seed in range(n_pairs):
        pair = make_pair(seed, origin_world=ORIGIN, **pair_params(seed))
        paths = write_pair(pair, work / f"pair{seed}")
        truth, T_true = load_truth(paths["truth"])
        yield (f"pair{seed}", "synthetic_pairs", read_cloud(paths["before"]), read_cloud(paths["after"]), truth, T_true,
               pair.before_world.mean(axis=0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--orchard", type=Path, action="append", default=[], help="a prune-data synth folder (repeatable)")
    ap.add_argument("--pairs", type=int, default=6, help="label_bench's synthetic pairs [default: 6]")
    args = ap.parse_args()
    console = Console(stderr=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        warm = True
        for k, (name, geometry, before, after, truth, T_true, at) in enumerate(_problems(args.orchard, args.pairs, Path(tmp))):
            row = {"tree": name, "geometry": geometry}
            order = ENGINES if k % 2 == 0 else ENGINES[::-1]
            if warm:  # the first pair once per engine, untimed: imports and first calls
                for engine in ENGINES:
                    label_pair(before, after, LabelConfig(register=RegisterConfig(icp=engine)))
                warm = False
            for engine in order:
                result = label_pair(before, after, LabelConfig(register=RegisterConfig(icp=engine)))
                rot, trans = alignment_error(result.T_before_after, T_true, at)
                row[engine.value] = {"s": result.timings_s["register"], "rot_deg": rot, "trans_m": trans,
                                     "f1": scores(result.labels, truth)["f1"]}
            rows.append(row)
            console.log(name + ": " + ", ".join(f"{e.value} {row[e.value]['s']:.2f} s, {row[e.value]['rot_deg']:.3f} deg, "
                                                f"{row[e.value]['trans_m'] * 1000:.1f} mm, F1 {row[e.value]['f1']:.3f}"
                                                for e in ENGINES))
    result: dict = {}
    table = Table(title="Registration inside label: Open3D's ICP against small_gicp's (same pairs, one core)")
    for col in ("geometry", "pairs", "engine", "register s (median)", "rot err deg (median / max)",
                "trans err mm (median / max)", "F1 (min / median)"):
        table.add_column(col, justify="right")
    for geometry in dict.fromkeys(r["geometry"] for r in rows):
        sub = [r for r in rows if r["geometry"] == geometry]
        sfx = suffix(geometry) if geometry != "synthetic_pairs" else "_synthetic_pairs"
        for e in ENGINES:
            v = [r[e.value] for r in sub]
            s, rot, tr, f1 = ([x[key] for x in v] for key in ("s", "rot_deg", "trans_m", "f1"))
            result[f"register_s_median_{e.value}{sfx}"] = statistics.median(s)
            result[f"rot_err_deg_median_{e.value}{sfx}"] = statistics.median(rot)
            result[f"rot_err_deg_max_{e.value}{sfx}"] = max(rot)
            result[f"trans_err_mm_median_{e.value}{sfx}"] = statistics.median(tr) * 1000
            result[f"trans_err_mm_max_{e.value}{sfx}"] = max(tr) * 1000
            result[f"f1_min_{e.value}{sfx}"] = min(f1)
            result[f"f1_median_{e.value}{sfx}"] = statistics.median(f1)
            table.add_row(geometry, str(len(sub)), e.value, f"{statistics.median(s):.2f}",
                          f"{statistics.median(rot):.3f} / {max(rot):.3f}",
                          f"{statistics.median(tr) * 1000:.1f} / {max(tr) * 1000:.1f}",
                          f"{min(f1):.3f} / {statistics.median(f1):.3f}")
        result[f"speedup_small_gicp_paired{sfx}"] = statistics.median(
            r["open3d"]["s"] / r["small_gicp"]["s"] for r in sub)
        result[f"pairs{sfx}"] = len(sub)
    Console(width=200).print(table)
    result["machine"] = machine()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
