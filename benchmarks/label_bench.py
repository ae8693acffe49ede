"""Labelling benchmark: accuracy of both change-detection methods, alignment safety, and speed.

Over synthetic pairs with known truth (random pruned cylinder trees, 1-3 mm noise,
ground and a pole, re-scan misalignment up to 30 deg yaw, 0.5 m, 3 deg tilt,
georeferenced coordinates), written as LAZ files and labelled through
``label_files`` like the CLI does:

- precision, recall, F1 and IoU of label 1 for ``region`` (default), ``radius`` (the paper's rule)
  and ``m3c2`` (py4dgeo's M3C2 distance);
- registration error against the true transform, and whether any wrong alignment passed the gate;
- pairs made of two different trees, which must be refused;
- a large pair (1M + 1M points; 250k + 250k with --quick), labelled in a fresh process, against
  the bare work on the same files (read both, one cKDTree query, one open3d ICP started at the
  true transform, which labelling has to find), also in a fresh process: wall time, peak memory
  and their ratio, ``ratio_to_bare_from_true_transform``;
- with ``--orchard DIR`` (repeatable) instead: every tree of ``prune-data synth`` orchards, F1 of
  ``region``, ``radius`` and ``m3c2`` over all wood (the target tree and the parts of its neighbours
  in the file) and over the target tree alone, the share of missed removed points within 1 cm
  of kept wood and the share that segmentation left out of the tree (label 255), and the points
  of no wood (wires, poles, ground) labelled removed, and, where the after scan carries its rays
  (``.scanners.json`` and ``point_source_id``), ``region`` without them (``*_no_rays``, the same
  pairs); procedural trees and real-geometry trees
  (``synth --models``) are reported apart, the second's JSON keys ending in ``_real_geometry``;
- with ``--data ../shared/data``: the real TLS scans in ``real_scans/`` as before clouds, read from
  their own files, with a synthetic after cloud made from each by removing three 20 cm balls of
  crown, keeping 70% of the rest with 2 mm of fresh noise, and moving it like a re-scan
  (``f1_min_real_scan_synthetic_after``: a real before scan, not a real pair).

Usage::

    python benchmarks/label_bench.py [--quick] [--pairs N] [--data ../shared/data]
    python benchmarks/label_bench.py --orchard orchard/ --orchard orchard_real/
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import GEOMETRIES, machine, orchard_trees, peak_rss_gb, run_child, suffix  # noqa: E402
from prune_data.change import ChangeConfig, ChangeMethod  # noqa: E402
from prune_data.errors import RegistrationError  # noqa: E402
from prune_data.label import LabelConfig, label_files  # noqa: E402
from prune_data.synth.pairs import load_truth, make_pair, write_pair  # noqa: E402

ORIGIN = (431234.0, 612345.0, 12.0)
WRONG_ROT_DEG, WRONG_TRANS_M = 1.0, 0.02


def scores(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    tp = int(((pred == 1) & (truth == 1)).sum())
    fp = int(((pred == 1) & (truth != 1)).sum())
    fn = int(((pred != 1) & (truth == 1)).sum())
    return {
        "precision": tp / max(tp + fp, 1),
        "recall": tp / max(tp + fn, 1),
        "f1": 2 * tp / max(2 * tp + fp + fn, 1),
        "iou": tp / max(tp + fp + fn, 1),
    }


def alignment_error(T: np.ndarray, T_true: np.ndarray, at: np.ndarray) -> tuple[float, float]:
    from scipy.spatial.transform import Rotation

    rot = float(np.degrees(Rotation.from_matrix(T[:3, :3] @ T_true[:3, :3].T).magnitude()))
    trans = float(np.linalg.norm((T[:3, :3] @ at + T[:3, 3]) - (T_true[:3, :3] @ at + T_true[:3, 3])))
    return rot, trans


def pair_params(seed: int) -> dict:
    rng = np.random.default_rng(1000 + seed)
    return {
        "n_cuts": int(rng.integers(3, 7)),
        "n_laterals": int(rng.integers(12, 23)),
        "noise_m": float(rng.uniform(0.001, 0.003)),
    }


def accuracy(n_pairs: int, work: Path, console: Console) -> tuple[list[dict], list[dict]]:
    rows = []
    for seed in range(n_pairs):
        params = pair_params(seed)
        pair = make_pair(seed, origin_world=ORIGIN, **params)
        paths = write_pair(pair, work / f"pair{seed}")
        truth, T_true = load_truth(paths["truth"])
        row = {"pair": seed, **params, "points": len(truth), "removed_true": int((truth == 1).sum())}
        for method in ChangeMethod:
            cfg = LabelConfig(change=ChangeConfig(method=method))
            result, _ = label_files(paths["before"], paths["after"], work / f"pair{seed}" / f"{method.value}.laz", cfg)
            for k, v in scores(result.labels, truth).items():
                row[f"{method.value}_{k}"] = v
            rot, trans = alignment_error(result.T_before_after, T_true, pair.before_world.mean(axis=0))
            row.update(rot_err_deg=rot, trans_err_m=trans, fitness=result.registration.fitness,
                       rmse_m=result.registration.rmse_m, gate_ok=result.registration_ok,
                       seconds=result.timings_s["total"])
        row["silently_wrong"] = bool(row["gate_ok"] and (row["rot_err_deg"] > WRONG_ROT_DEG or row["trans_err_m"] > WRONG_TRANS_M))
        rows.append(row)
        console.log(f"pair {seed}: F1 region {row['region_f1']:.3f}, radius {row['radius_f1']:.3f}, "
                    f"rot err {rot:.2f} deg, {row['seconds']:.1f} s")
    wrong = []
    for a, b in [(a, b) for a, b in [(0, 1), (2, 3)] if b < n_pairs]:
        try:
            label_files(work / f"pair{a}" / "before.laz", work / f"pair{b}" / "after.laz", work / f"wrong{a}{b}.laz", LabelConfig())
            wrong.append({"before": a, "after": b, "refused": False})
        except RegistrationError as exc:
            wrong.append({"before": a, "after": b, "refused": True, "message": str(exc)})
    return rows, wrong


def real_scan_pairs(data: Path, work: Path, console: Console) -> list[dict]:
    """Label real scans against after clouds made from them (see the module docstring)."""
    from prune_data.io import read_cloud, write_points
    from prune_data.synth.pairs import random_misalignment

    rows = []
    for k, name in enumerate(("tree1", "tree7")):
        path = data / "real_scans" / f"{name}.xyz"
        if not path.exists():
            continue
        rng = np.random.default_rng(k)
        pts = read_cloud(path).points_world
        z_lo, z_hi = np.percentile(pts[:, 2], [1, 99])
        crown = np.flatnonzero(pts[:, 2] > z_lo + 0.4 * (z_hi - z_lo))
        truth = np.zeros(len(pts), np.uint8)
        for centre in pts[rng.choice(crown, 3, replace=False)]:
            truth[np.linalg.norm(pts - centre, axis=1) < 0.2] = 1
        kept = np.flatnonzero(truth == 0)
        after = pts[rng.choice(kept, int(0.7 * len(kept)), replace=False)] + rng.normal(0, 0.002, (int(0.7 * len(kept)), 3))
        T = random_misalignment(rng)
        centre = pts.mean(axis=0)
        after = (after - centre) @ T[:3, :3].T + T[:3, 3] + centre
        after_path = work / f"{name}_after.laz"
        write_points(after_path, after)
        row = {"scan": name, "points": len(pts), "removed_true": int(truth.sum())}
        for method in ChangeMethod:
            try:
                result, _ = label_files(path, after_path, work / f"{name}_{method.value}.laz", LabelConfig(change=ChangeConfig(method=method)))
            except RegistrationError as exc:
                row["error"] = str(exc)
                break
            row[f"{method.value}_f1"] = scores(result.labels, truth)["f1"]
            row.update(fitness=result.registration.fitness, rmse_m=result.registration.rmse_m,
                       tree_points=result.counts["tree"], seconds=result.timings_s["total"])
        rows.append(row)
        console.log(f"real scan {name}: {row}")
    return rows


def orchard_pairs(orchards: list[Path], work: Path, console: Console) -> list[dict]:
    """Label every tree of the given ``prune-data synth`` folders with every method, against its truth."""
    import pyarrow.parquet as pq

    rows = []
    for tree_dir, meta, geometry in orchard_trees(orchards):
        table = pq.read_table(tree_dir / "truth" / "before_points.parquet")
        truth, part = table["label"].to_numpy(), table["part"].to_numpy()
        T_true = np.asarray(json.loads((tree_dir / "truth" / "T_before_after.json").read_text())["T_before_after"])
        row = {"tree": tree_dir.name, "geometry": geometry, "structure": meta["structure"], "points": len(truth),
               "cuts": meta["cuts"]}
        for method in ChangeMethod:
            try:
                result, _ = label_files(tree_dir / "before.laz", tree_dir / "after.laz", work / f"{tree_dir.name}_{method.value}.laz",
                                        LabelConfig(change=ChangeConfig(method=method)), overwrite=True)
            except RegistrationError as exc:
                row["error"] = str(exc)
                break
            for k, v in scores(result.labels, truth).items():
                row[f"{method.value}_{k}"] = v
            on_tree = part == 0
            row[f"{method.value}_f1_target"] = scores(result.labels[on_tree], truth[on_tree])["f1"]
            row[f"{method.value}_seconds"] = result.timings_s["total"]
            if method is ChangeMethod.REGION:
                rot, trans = alignment_error(result.T_before_after, T_true, np.asarray(meta["position_world"]) + [0, 0, 1.0])
                row.update(rot_err_deg=rot, trans_err_m=trans, fitness=result.registration.fitness,
                           seconds=result.timings_s["total"])
                row["missed_within_1cm_of_kept"] = _missed_near_kept(tree_dir, result.labels, truth)
                # where the misses and the false removals lie: wood segmentation left out of the tree
                # (the neighbours' crowns at the file's edge) and clutter (wires, poles) called removed
                missed = (truth == 1) & (result.labels != 1)
                row["missed_segmented_away"] = float((result.labels[missed] == 255).mean()) if missed.any() else float("nan")
                row["not_wood_labelled_removed"] = int(((result.labels == 1) & (truth == 255)).sum())
                row["after_scan_positions"] = result.rays_positions
                if result.rays_positions:
                    # the same pair without the after scan's rays: what they add
                    plain, _ = label_files(tree_dir / "before.laz", tree_dir / "after.laz", work / f"{tree_dir.name}_norays.laz",
                                           LabelConfig(change=ChangeConfig(rays=False)), overwrite=True)
                    row["region_no_rays_f1"] = scores(plain.labels, truth)["f1"]
                    row["region_no_rays_f1_target"] = scores(plain.labels[on_tree], truth[on_tree])["f1"]
        rows.append(row)
        console.log(f"{tree_dir.name}: " + (row.get("error") or "F1 " + ", ".join(f"{m.value} {row[f'{m.value}_f1']:.3f}" for m in ChangeMethod)))
    return rows


def _missed_near_kept(tree_dir: Path, labels: np.ndarray, truth: np.ndarray) -> float:
    """The share of missed removed points that lie within 1 cm of kept wood (where the issue's label gaps are)."""
    from scipy.spatial import cKDTree

    from prune_data.io import read_cloud

    missed = (truth == 1) & (labels != 1)
    if not missed.any() or not (truth == 0).any():
        return float("nan")
    pts = read_cloud(tree_dir / "before.laz").points_local
    d, _ = cKDTree(pts[truth == 0]).query(pts[missed], k=1)
    return float((d < 0.01).mean())


def orchard_main(orchards: list[Path], console: Console) -> None:
    with tempfile.TemporaryDirectory(prefix="label_bench_") as tmp:
        rows = orchard_pairs(orchards, Path(tmp), console)
    methods = [m.value for m in ChangeMethod]
    headline: dict = {}
    for geometry in GEOMETRIES:
        mine = [r for r in rows if r["geometry"] == geometry]
        if not mine:
            continue
        ok = [r for r in mine if "error" not in r]
        table = Table(title=f"labelling the simulated orchard, {geometry.replace('_', ' ')} trees (label 1 = removed; "
                            "F1 over all wood in the file, and over the target tree)")
        for col in ["tree", "structure", "points", "cuts", *(f"{m} P/R" for m in methods), *(f"{m} F1" for m in methods),
                    "region F1 target", "F1 / target without rays", "missed near kept", "missed not tree", "not wood as removed", "rot err deg", "trans err mm", "s"]:
            table.add_column(col, justify="right")
        for r in mine:
            if "error" in r:
                table.add_row(r["tree"], r["structure"], f"{r['points']:,}", str(r["cuts"]), r["error"])
                continue
            table.add_row(
                r["tree"], r["structure"], f"{r['points']:,}", str(r["cuts"]),
                *(f"{r[f'{m}_precision']:.3f}/{r[f'{m}_recall']:.3f}" for m in methods), *(f"{r[f'{m}_f1']:.3f}" for m in methods),
                f"{r['region_f1_target']:.3f}",
                f"{r['region_no_rays_f1']:.3f} / {r['region_no_rays_f1_target']:.3f}" if r["after_scan_positions"] else "no rays",
                f"{r['missed_within_1cm_of_kept']:.2f}",
                f"{r['missed_segmented_away']:.2f}", str(r["not_wood_labelled_removed"]),
                f"{r['rot_err_deg']:.3f}", f"{r['trans_err_m'] * 1000:.1f}", f"{r['seconds']:.1f}",
            )
        Console(width=240).print(table)
        med = lambda k: statistics.median(r[k] for r in ok)  # noqa: E731
        sfx = suffix(geometry)
        headline.update({
            f"trees{sfx}": len(mine), f"refused{sfx}": len(mine) - len(ok),
            f"f1_min{sfx}": min(r["region_f1"] for r in ok), f"f1_median{sfx}": med("region_f1"),
            f"f1_target_min{sfx}": min(r["region_f1_target"] for r in ok), f"f1_target_median{sfx}": med("region_f1_target"),
            f"f1_radius_min{sfx}": min(r["radius_f1"] for r in ok), f"f1_radius_median{sfx}": med("radius_f1"),
            f"f1_m3c2_min{sfx}": min(r["m3c2_f1"] for r in ok), f"f1_m3c2_median{sfx}": med("m3c2_f1"),
            # the bar: the default never below the paper's rule on any tree
            f"trees_below_radius{sfx}": sum(r["region_f1"] < r["radius_f1"] for r in ok),
            f"missed_within_1cm_of_kept_median{sfx}": float(np.nanmedian([r["missed_within_1cm_of_kept"] for r in ok])),
            f"missed_segmented_away_median{sfx}": float(np.nanmedian([r["missed_segmented_away"] for r in ok])),
            f"not_wood_labelled_removed{sfx}": sum(r["not_wood_labelled_removed"] for r in ok),
            f"rot_err_deg_max{sfx}": max(r["rot_err_deg"] for r in ok), f"seconds_median{sfx}": med("seconds"),
            f"trees_with_rays{sfx}": sum(r["after_scan_positions"] > 0 for r in ok),
        })
        rayed = [r for r in ok if r["after_scan_positions"] > 0]
        if rayed:
            headline.update({
                f"f1_min_no_rays{sfx}": min(r["region_no_rays_f1"] for r in rayed),
                f"f1_median_no_rays{sfx}": statistics.median(r["region_no_rays_f1"] for r in rayed),
                f"f1_target_min_no_rays{sfx}": min(r["region_no_rays_f1_target"] for r in rayed),
                f"f1_target_median_no_rays{sfx}": statistics.median(r["region_no_rays_f1_target"] for r in rayed),
            })
    print(json.dumps({**headline, "machine": machine(), "quick": False}))


def child_label(before: str, after: str, out: str) -> None:
    t0 = time.perf_counter()
    result, _ = label_files(before, after, out, LabelConfig(), overwrite=True)
    print(json.dumps({"seconds": time.perf_counter() - t0, "peak_gb": peak_rss_gb(), "timings_s": result.timings_s}))


def child_bare(before: str, after: str, truth: str) -> None:
    import open3d as o3d
    from scipy.spatial import cKDTree

    from prune_data.io import read_cloud

    t0 = time.perf_counter()
    b, a = read_cloud(before), read_cloud(after)
    _, T_true = load_truth(Path(truth))
    a_local = a.in_frame_of(b)
    T_local = T_true.copy()
    T_local[:3, 3] += T_true[:3, :3] @ b.origin - b.origin
    a_aligned = a_local @ T_local[:3, :3].T + T_local[:3, 3]
    cKDTree(a_aligned).query(b.points_local, k=1, distance_upper_bound=1.0, workers=-1)
    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a_local))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(b.points_local))
    reg.registration_icp(src, tgt, 0.05, T_local, reg.TransformationEstimationPointToPoint())
    print(json.dumps({"seconds": time.perf_counter() - t0, "peak_gb": peak_rss_gb()}))


def large(points_target: int, repeats: int, work: Path, console: Console) -> dict:
    # ~44k points at 40000 per m2: scale the surface density to the target
    density = 40000.0 * points_target / 44000.0
    pair = make_pair(99, density_per_m2=density, origin_world=ORIGIN)
    paths = write_pair(pair, work / "large")
    me = str(Path(__file__).resolve())
    runs, bares = [], []
    for _ in range(repeats):
        runs.append(run_child([me, "--child-label", str(paths["before"]), str(paths["after"]), str(work / "large" / "out.laz")]))
        bares.append(run_child([me, "--child-bare", str(paths["before"]), str(paths["after"]), str(paths["truth"])]))
    med = lambda xs, k: statistics.median(x[k] for x in xs)  # noqa: E731
    out = {
        "points_before": len(pair.before_world),
        "points_after": len(pair.after_world),
        "seconds_wall": med(runs, "wall_s"),
        "seconds": med(runs, "seconds"),
        "peak_gb": max(r["peak_gb"] for r in runs),
        "bare_seconds": med(bares, "seconds"),
        "bare_peak_gb": max(r["peak_gb"] for r in bares),
        "stages_s": {k: statistics.median(r["timings_s"][k] for r in runs) for k in runs[0]["timings_s"]},
    }
    out["ratio_to_bare"] = out["seconds"] / out["bare_seconds"]
    console.log(f"large pair {out['points_before']:,} + {out['points_after']:,}: {out['seconds']:.1f} s "
                f"(bare {out['bare_seconds']:.1f} s), peak {out['peak_gb']:.2f} GB")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 pairs and a 250k-point large pair, about a minute")
    ap.add_argument("--pairs", type=int, default=None, help="number of accuracy pairs [10, quick 3]")
    ap.add_argument("--data", type=Path, default=None, help="the shared data folder, for the real-scan pairs")
    ap.add_argument("--orchard", type=Path, action="append", default=None,
                    help="a prune-data synth folder (repeat for several): label its trees instead of the pairs; "
                         "procedural and real-geometry trees are reported apart")
    ap.add_argument("--child-label", nargs=3, help=argparse.SUPPRESS)
    ap.add_argument("--child-bare", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_label:
        return child_label(*args.child_label)
    if args.child_bare:
        return child_bare(*args.child_bare)

    console = Console(stderr=True)
    if args.orchard:
        return orchard_main(args.orchard, console)
    n_pairs = args.pairs or (3 if args.quick else 10)
    with tempfile.TemporaryDirectory(prefix="label_bench_") as tmp:
        work = Path(tmp)
        rows, wrong = accuracy(n_pairs, work, console)
        big = large(250_000 if args.quick else 1_000_000, 1 if args.quick else 3, work, console)
        real = real_scan_pairs(args.data, work, console) if args.data else []

    table = Table(title="labelling accuracy (label 1 = removed)")
    for col in ["pair", "points", "cuts", "region P/R", "region F1", "region IoU", "radius P/R", "radius F1",
                "rot err deg", "trans err mm", "fitness", "s"]:
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(
            str(r["pair"]), f"{r['points']:,}", str(r["n_cuts"]),
            f"{r['region_precision']:.3f}/{r['region_recall']:.3f}", f"{r['region_f1']:.3f}", f"{r['region_iou']:.3f}",
            f"{r['radius_precision']:.3f}/{r['radius_recall']:.3f}", f"{r['radius_f1']:.3f}",
            f"{r['rot_err_deg']:.3f}", f"{r['trans_err_m'] * 1000:.1f}", f"{r['fitness']:.3f}", f"{r['seconds']:.1f}",
        )
    out = Console(width=200)
    out.print(table)
    speed = Table(title="large pair, fresh processes (median of runs)")
    stages = [k for k in big["stages_s"] if k != "total"]
    for col in ["points", "label s", "wall s (with start-up)", *stages, "peak GB", "bare s", "bare peak GB", "ratio"]:
        speed.add_column(col, justify="right")
    speed.add_row(
        f"{big['points_before']:,} + {big['points_after']:,}", f"{big['seconds']:.1f}", f"{big['seconds_wall']:.1f}",
        *(f"{big['stages_s'][k]:.2f}" for k in stages), f"{big['peak_gb']:.2f}",
        f"{big['bare_seconds']:.1f}", f"{big['bare_peak_gb']:.2f}", f"{big['ratio_to_bare']:.2f}",
    )
    out.print(speed)
    if real:
        rt = Table(title="real before scans with synthetic after clouds (three 20 cm balls removed)")
        for col in ["scan", "points", "tree points", "removed", "region F1", "radius F1", "fitness", "RMSE mm", "s"]:
            rt.add_column(col, justify="right")
        for r in real:
            if "error" in r:
                rt.add_row(r["scan"], f"{r['points']:,}", "-", str(r["removed_true"]), r["error"], "", "", "", "")
                continue
            rt.add_row(r["scan"], f"{r['points']:,}", f"{r['tree_points']:,}", str(r["removed_true"]), f"{r['region_f1']:.3f}",
                       f"{r['radius_f1']:.3f}", f"{r['fitness']:.3f}", f"{r['rmse_m'] * 1000:.1f}", f"{r['seconds']:.1f}")
        out.print(rt)
    out.print(f"pairs of two different trees refused: {sum(w['refused'] for w in wrong)} of {len(wrong)}")
    out.print(f"machine: {machine()}")
    headline = {
        "f1_min": min(r["region_f1"] for r in rows),
        "f1_median": statistics.median(r["region_f1"] for r in rows),
        "f1_radius_min": min(r["radius_f1"] for r in rows),
        "f1_radius_median": statistics.median(r["radius_f1"] for r in rows),
        "f1_m3c2_min": min(r["m3c2_f1"] for r in rows),
        "f1_m3c2_median": statistics.median(r["m3c2_f1"] for r in rows),
        "iou_min": min(r["region_iou"] for r in rows),
        "rot_err_deg_max": max(r["rot_err_deg"] for r in rows),
        "trans_err_m_max": max(r["trans_err_m"] for r in rows),
        "silently_wrong": sum(r["silently_wrong"] for r in rows) + sum(not w["refused"] for w in wrong),
        "seconds_1m": None if args.quick else big["seconds_wall"],
        "seconds_large": big["seconds_wall"],
        "points_large": big["points_before"] + big["points_after"],
        "peak_gb": big["peak_gb"],
        "ratio_to_bare_from_true_transform": big["ratio_to_bare"],
        "machine": machine(),
        "quick": bool(args.quick),
    }
    if real:
        headline["f1_min_real_scan_synthetic_after"] = min((r.get("region_f1", 0.0) for r in real), default=None)
    print(json.dumps(headline))


if __name__ == "__main__":
    main()
