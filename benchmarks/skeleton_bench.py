"""Reconstruction and cut-defining benchmark, against ground truth and against AdTree.

Simulated orchards (``prune-data synth`` truth; ``--orchard`` repeatable, procedural trees and
real-geometry trees from ``synth --models`` reported apart, the second's keys ending in
``_real_geometry``): each tree's before points on the target tree (truth part 0, the per-tree
split taken as given) go through ``reconstruct`` and ``define_cuts`` (both methods) twice: with
the labels ``prune-data label`` gives the pair (what a user gets: keys ``cut_recall``,
``cut_precision``, ...) and with the true labels (cut defining alone: keys ending in
``_true_labels``). Reported: cut precision and recall (found and true cuts matched one to one
within 3 cm, so that two cuts found at one true cut count once), median position error against
the true cut (on the branch axis just outside the collar), normal angle error and relative
radius error of matched cuts, the architecture statistics of the true trees
(:mod:`prune_data.synth.calibration`, key ``calibration``: procedural against real geometry),
mean point-to-surface distance, and completeness (the share of the true
length of branches at least 1 cm thick that lies within 2 cm of the skeleton), the ratio of
the skeleton's length to the true one, and the time to reconstruct a dense scan: one tree of the
simulator scanned by its TLS at a fine angular step, so that the tree alone holds at least 1M
points (``seconds_1m_dense_tls``, ``points_dense_tls``).
Real scans (``--data ../shared/data``): run time, total skeleton length and mean
point-to-surface distance, ours beside AdTree's own output in ``adtree_reference/``. AdTree's
run time is measured when an ``AdTree`` binary is on PATH (``adtree_seconds_measured_<scan>``);
otherwise the figure the data README gives for this machine kind is shown, named as such
(``adtree_seconds_reference_<scan>``: tree1 0.76 s, tree7 1.26 s), never as if measured here.

Usage::

    python benchmarks/skeleton_bench.py [--quick] [--orchard DIR ...] [--data ../shared/data]
    python benchmarks/skeleton_bench.py --orchard orchard/ --orchard orchard_real/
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

from benchmarks._common import GEOMETRIES, machine, orchard_trees, suffix  # noqa: E402

ADTREE_REFERENCE_SECONDS = {"tree1": 0.76, "tree7": 1.26}
"""AdTree's wall time on this machine kind, as ``../shared/data/README.md`` reports it: a reference
figure taken from elsewhere, shown beside ours only under that name."""
DENSE_POINTS = 1_000_000


def axis_samples(skel, min_radius_m: float = 0.0, step_m: float = 0.005) -> np.ndarray:
    v = np.flatnonzero((skel.parent >= 0) & (skel.radius_m >= min_radius_m))
    a, b = skel.xyz_m[skel.parent[v]], skel.xyz_m[v]
    n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step_m).astype(int))
    seg = np.repeat(np.arange(len(v)), n)
    t = np.concatenate([(np.arange(k) + 0.5) / k for k in n])
    return a[seg] + t[:, None] * (b[seg] - a[seg])


MATCH_M = 0.03
"""A found cut matches a true one within this distance, one to one (the issue's 3 cm)."""


def match_cuts(found_pos: np.ndarray, true_pos: np.ndarray, within_m: float = MATCH_M) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one matches (found index, true index) of least total distance, each pair within ``within_m``:
    two found cuts near one true cut match it once, so duplicates cost precision."""
    from scipy.optimize import linear_sum_assignment

    if not len(found_pos) or not len(true_pos):
        return np.zeros(0, int), np.zeros(0, int)
    d = np.linalg.norm(found_pos[:, None] - true_pos[None], axis=2)
    rows, cols = linear_sum_assignment(np.where(d < within_m, d, 1e3))
    keep = d[rows, cols] < within_m
    return rows[keep], cols[keep]


def score_cuts(found, t_pos: np.ndarray, t_nrm: np.ndarray, t_rad: np.ndarray, prefix: str) -> dict:
    """Precision, recall, counts and the matched cuts' position, normal and radius errors."""
    pos = np.array([c.position_m for c in found]).reshape(-1, 3)
    fi, ti = match_cuts(pos, t_pos)
    nan = float("nan")
    out = {f"{prefix}_found": len(found), f"{prefix}_matched": len(fi),
           f"{prefix}_precision": len(fi) / len(found) if found else nan,
           f"{prefix}_recall": len(fi) / len(t_pos) if len(t_pos) else nan}
    if len(fi):
        nrm = np.array([c.normal for c in found])[fi]
        rad = np.array([c.radius_m for c in found])[fi]
        cosang = np.abs(np.einsum("ij,ij->i", nrm, t_nrm[ti]))
        out.update({
            f"{prefix}_pos_m": float(np.median(np.linalg.norm(pos[fi] - t_pos[ti], axis=1))),
            f"{prefix}_normal_deg": float(np.median(np.degrees(np.arccos(np.clip(cosang, 0, 1))))),
            f"{prefix}_radius_rel": float(np.median(np.abs(rad - t_rad[ti]) / t_rad[ti])),
        })
    else:
        out.update({f"{prefix}_{k}": nan for k in ("pos_m", "normal_deg", "radius_rel")})
    return out


def evaluate_tree(tree_dir: Path, work: Path) -> dict:
    """Reconstruct the target tree and define its cuts from its true labels and from the labels
    ``prune-data label`` gives the pair, against the true cuts."""
    import pyarrow.parquet as pq
    from scipy.spatial import cKDTree

    from prune_data.cuts import CutMethod, define_cuts
    from prune_data.io import read_cloud
    from prune_data.label import LabelConfig, label_files
    from prune_data.skeleton import cylinder_distance, reconstruct
    from prune_data.synth.calibration import tree_statistics
    from prune_data.treegraph import read_skeleton_parquet

    cloud = read_cloud(tree_dir / "before.laz")
    truth = pq.read_table(tree_dir / "truth" / "before_points.parquet").to_pandas()
    on = (truth.part == 0).to_numpy()
    pts, true_labels = cloud.points_local[on], truth.label.to_numpy()[on]
    labelled, _ = label_files(tree_dir / "before.laz", tree_dir / "after.laz", work / f"{tree_dir.name}.laz", LabelConfig(),
                              overwrite=True)
    t0 = time.perf_counter()
    rec = reconstruct(pts)
    seconds = time.perf_counter() - t0
    skel = rec.skeleton
    true_world = read_skeleton_parquet(tree_dir / "truth" / "skeleton.parquet")
    true_skel = type(true_world)(true_world.xyz_m - cloud.origin, true_world.parent, true_world.radius_m)
    cuts_t = pq.read_table(tree_dir / "truth" / "cuts.parquet").to_pandas()
    t_pos = cuts_t[["x", "y", "z"]].to_numpy() - cloud.origin
    t_nrm = cuts_t[["nx", "ny", "nz"]].to_numpy()
    t_rad = cuts_t["radius"].to_numpy()
    row = {"tree": tree_dir.name, "points": int(on.sum()), "vertices": skel.n_vertices, "seconds": seconds,
           "true_cuts": len(t_pos)}
    for source, labels in (("labelled", labelled.labels[on]), ("true", true_labels)):
        for method in CutMethod:
            found = define_cuts(skel, pts, labels, method=method)
            row.update(score_cuts(found, t_pos, t_nrm, t_rad, f"{source}_{method.value}"))
    row["fit_mean_m"] = float(np.mean(np.abs(cylinder_distance(skel, pts))))
    row["length_ratio"] = float(skel.subtree_length_m[0] / true_skel.subtree_length_m[0])
    thick = axis_samples(true_skel, min_radius_m=0.005)
    near, _ = cKDTree(axis_samples(skel)).query(thick)
    row["completeness"] = float((near < 0.02).mean())
    row["architecture"] = tree_statistics(true_skel)
    return row


def calibration_figure(by_geometry: dict[str, list[dict]], path: Path) -> None:
    """Procedural against real-geometry trees: the distributions and per-tree figures of ``calibration``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 5, figsize=(17, 3.4))
    colours = {"procedural": "tab:blue", "real_geometry": "tab:orange"}
    for geometry, stats in by_geometry.items():
        label = geometry.replace("_", " ")
        for k, (key, scale, bins, title) in enumerate((
            ("lateral_base_diameter_m", 1000.0, np.linspace(0, 60, 25), "lateral base diameter (mm)"),
            ("branching_angle_deg", 1.0, np.linspace(0, 120, 25), "branching angle (deg)"),
        )):
            values = np.concatenate([np.asarray(s[key], float) for s in stats]) * scale
            ax[k].hist(values, bins=bins, density=True, alpha=0.55, color=colours[geometry], label=label)
            ax[k].set_title(title)
        for k, (key, title) in enumerate((("laterals_per_m", "laterals per m of leader"),
                                          ("touching_share", "branches touching another (< 1 cm)"),
                                          ("tips_per_m", "tips per m of wood")), start=2):
            values = [s[key] for s in stats]
            x = list(by_geometry).index(geometry)
            ax[k].boxplot([values], positions=[x], widths=0.5, patch_artist=True,
                          boxprops={"facecolor": colours[geometry], "alpha": 0.55})
            ax[k].set_xticks(range(len(by_geometry)), [g.replace("_", " ") for g in by_geometry])
            ax[k].set_title(title)
    ax[0].legend()
    fig.suptitle("procedural trees (prune-data synth) against real tree geometry (synth --models, the QSM models)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def dense_scan(work: Path) -> dict:
    """Reconstruction time on a dense scan: one spindle tree of the simulator, scanned by its TLS at
    finer and finer angular steps until the tree alone (truth part 0) holds ``DENSE_POINTS``."""
    import pyarrow.parquet as pq

    from prune_data.io import read_cloud
    from prune_data.skeleton import reconstruct
    from prune_data.synth.orchard import SynthConfig, synthesize
    from prune_data.synth.sensors import TLSConfig

    step = 0.05
    while True:
        out = work / f"dense_{step:.3f}"
        synthesize(SynthConfig(trees=1, structure="spindle", tls=TLSConfig(angular_step_deg=step), workers=1), out)
        tree = next(p for p in out.iterdir() if (p / "truth").is_dir())
        cloud = read_cloud(tree / "before.laz")
        on = (pq.read_table(tree / "truth" / "before_points.parquet").to_pandas().part == 0).to_numpy()
        if on.sum() >= DENSE_POINTS or step < 0.01:
            break
        step *= float(np.sqrt(on.sum() / DENSE_POINTS)) * 0.95  # points grow as the step's inverse square
    pts = cloud.points_local[on]
    t0 = time.perf_counter()
    rec = reconstruct(pts)
    return {"seconds_1m_dense_tls": time.perf_counter() - t0, "points_dense_tls": int(len(pts)),
            "angular_step_deg_dense_tls": round(step, 4), "vertices_dense_tls": rec.skeleton.n_vertices}


def adtree_seconds(path: Path, work: Path) -> float | None:
    """AdTree's median wall time on ``path`` over 3 runs, when an ``AdTree`` binary is on PATH."""
    import shutil
    import subprocess

    exe = shutil.which("AdTree")
    if exe is None:
        return None
    times = []
    for k in range(3):
        t0 = time.perf_counter()
        subprocess.run([exe, str(path), str(work / f"adtree_{k}"), "-s"], check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def picture(tree_dir: Path, path: Path) -> None:
    import pyarrow.parquet as pq

    from prune_data.cuts import define_cuts
    from prune_data.io import read_cloud
    from prune_data.plot import render_reconstruction
    from prune_data.skeleton import reconstruct

    cloud = read_cloud(tree_dir / "before.laz")
    truth = pq.read_table(tree_dir / "truth" / "before_points.parquet").to_pandas()
    on = (truth.part == 0).to_numpy()
    pts, labels = cloud.points_local[on], truth.label.to_numpy()[on]
    skel = reconstruct(pts).skeleton
    found = np.array([c.position_m for c in define_cuts(skel, pts, labels)]).reshape(-1, 3)
    cuts_t = pq.read_table(tree_dir / "truth" / "cuts.parquet").to_pandas()
    render_reconstruction(pts, skel, path, found=found, truth=cuts_t[["x", "y", "z"]].to_numpy() - cloud.origin,
                          title=f"{tree_dir.name}: reconstruction over its points, detected (x) and true (o) cuts")


def real_scans(data: Path, work: Path) -> list[dict]:
    from prune_data.dataset_io import read_adtree_ply
    from prune_data.io import read_cloud
    from prune_data.skeleton import cylinder_distance, reconstruct
    from prune_data.treegraph import Skeleton

    rows = []
    for name in ("tree1", "tree7"):
        path = data / "real_scans" / f"{name}.xyz"
        if not path.exists():
            continue
        cloud = read_cloud(path)
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            rec = reconstruct(cloud.points_local)
            times.append(time.perf_counter() - t0)
        ad = read_adtree_ply(data / "real_scans" / "adtree_reference" / f"{name}_skeleton.ply")
        ad = Skeleton(ad.xyz_m - cloud.origin, ad.parent, ad.radius_m)
        rows.append({
            "scan": name, "seconds": statistics.median(times), "adtree_seconds_measured": adtree_seconds(path, work),
            "adtree_seconds_reference": ADTREE_REFERENCE_SECONDS[name],
            "length_m": float(rec.skeleton.subtree_length_m[0]), "adtree_length_m": float(ad.subtree_length_m[0]),
            "fit_mean_m": float(np.mean(np.abs(cylinder_distance(rec.skeleton, cloud.points_local)))),
            "adtree_fit_mean_m": float(np.mean(np.abs(cylinder_distance(ad, cloud.points_local)))),
        })
    return rows


def summary(rows: list[dict], sfx: str) -> dict:
    """The JSON keys of one geometry: medians over trees and pooled counts, for each label source and method."""
    med = lambda k: float(np.nanmedian([r[k] for r in rows]))  # noqa: E731
    tot = lambda k: sum(r.get(k, 0) for r in rows)  # noqa: E731
    out = {}
    for source, lsfx in (("labelled", ""), ("true", "_true_labels")):
        for method, msfx in (("refined", ""), ("algorithm1", "_algorithm1")):
            p = f"{source}_{method}"
            out[f"cut_recall{msfx}{lsfx}{sfx}"] = med(f"{p}_recall")
            out[f"cut_precision{msfx}{lsfx}{sfx}"] = med(f"{p}_precision")
            out[f"cut_recall_pooled{msfx}{lsfx}{sfx}"] = tot(f"{p}_matched") / max(tot("true_cuts"), 1)
            out[f"cut_precision_pooled{msfx}{lsfx}{sfx}"] = tot(f"{p}_matched") / max(tot(f"{p}_found"), 1)
        out[f"cut_position_error_median_m{lsfx}{sfx}"] = med(f"{source}_refined_pos_m")
        out[f"normal_error_median_deg{lsfx}{sfx}"] = med(f"{source}_refined_normal_deg")
        out[f"radius_error_median{lsfx}{sfx}"] = med(f"{source}_refined_radius_rel")
    out.update({f"completeness{sfx}": med("completeness"), f"fit_mean_m{sfx}": med("fit_mean_m"),
                f"length_ratio{sfx}": med("length_ratio"), f"trees{sfx}": len(rows)})
    return out


def main() -> None:
    from prune_data.synth.orchard import SynthConfig, synthesize

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a 4-tree orchard")
    ap.add_argument("--orchard", type=Path, action="append", default=None,
                    help="a prune-data synth folder (repeat for several; default: a fresh 21-tree procedural orchard); "
                         "procedural and real-geometry trees are reported apart")
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--picture", type=Path, default=None, help="render the first spindle tree's reconstruction and cuts to this PNG")
    ap.add_argument("--calibration-figure", type=Path, default=None,
                    help="draw the architecture statistics, procedural against real geometry, to this PNG")
    args = ap.parse_args()
    console = Console(width=220)
    with tempfile.TemporaryDirectory(prefix="skeleton_bench_") as tmp:
        orchards = args.orchard
        if orchards is None:
            orchards = [Path(tmp) / "orchard"]
            synthesize(SynthConfig(trees=4 if args.quick else 21), orchards[0])
        trees = orchard_trees(orchards)
        rows = []
        for tree_dir, _, geometry in trees:
            rows.append({**evaluate_tree(tree_dir, Path(tmp)), "geometry": geometry})
            console.log(f"{tree_dir.name}: cuts found {rows[-1]['labelled_refined_found']} of {rows[-1]['true_cuts']}, "
                        f"matched {rows[-1]['labelled_refined_matched']}")
        large = dense_scan(Path(tmp))
        if args.picture:
            spindle = next((t for t, meta, _ in trees if meta["structure"] == "spindle"), trees[0][0])
            picture(spindle, args.picture)
        real = real_scans(args.data, Path(tmp)) if args.data else []
    headline = {}
    for geometry in GEOMETRIES:
        mine = [r for r in rows if r["geometry"] == geometry]
        if not mine:
            continue
        t = Table(title=f"reconstruction and cuts, {geometry.replace('_', ' ')} trees: the target tree's points, cuts from "
                        f"the labels of prune-data label (and from the true labels), matched one to one within {MATCH_M * 100:.0f} cm")
        cols = ["tree", "points", "vertices", "s", "true cuts", "refined P/R", "pos cm", "normal deg", "radius err",
                "a1 P/R", "true labels: refined P/R", "pos cm ", "fit mm", "length", "complete"]
        for c in cols:
            t.add_column(c, justify="right")
        for r in mine:
            t.add_row(r["tree"], f"{r['points']:,}", str(r["vertices"]), f"{r['seconds']:.2f}", str(r["true_cuts"]),
                      f"{r['labelled_refined_precision']:.2f}/{r['labelled_refined_recall']:.2f}",
                      f"{r['labelled_refined_pos_m'] * 100:.1f}", f"{r['labelled_refined_normal_deg']:.0f}",
                      f"{r['labelled_refined_radius_rel']:.2f}",
                      f"{r['labelled_algorithm1_precision']:.2f}/{r['labelled_algorithm1_recall']:.2f}",
                      f"{r['true_refined_precision']:.2f}/{r['true_refined_recall']:.2f}", f"{r['true_refined_pos_m'] * 100:.1f}",
                      f"{r['fit_mean_m'] * 1000:.1f}", f"{r['length_ratio']:.2f}", f"{r['completeness']:.2f}")
        console.print(t)
        headline.update(summary(mine, suffix(geometry)))
    if real:
        rt = Table(title="real scans: ours beside AdTree's own output")
        for c in ("scan", "seconds", "AdTree s (measured)", "AdTree s (reference: data README)", "length m",
                  "AdTree length m", "fit mean mm", "AdTree fit mean mm"):
            rt.add_column(c, justify="right")
        for r in real:
            measured = "-" if r["adtree_seconds_measured"] is None else f"{r['adtree_seconds_measured']:.2f}"
            rt.add_row(r["scan"], f"{r['seconds']:.2f}", measured, f"{r['adtree_seconds_reference']:.2f}",
                       f"{r['length_m']:.1f}", f"{r['adtree_length_m']:.1f}",
                       f"{r['fit_mean_m'] * 1000:.1f}", f"{r['adtree_fit_mean_m'] * 1000:.1f}")
        console.print(rt)
    console.print(f"dense TLS scan of one simulated tree ({large['points_dense_tls']:,} tree points, angular step "
                  f"{large['angular_step_deg_dense_tls']} deg): {large['seconds_1m_dense_tls']:.2f} s, "
                  f"{large['vertices_dense_tls']} vertices")
    console.print(f"machine: {machine()}")
    from prune_data.synth.calibration import summarise

    by_geometry = {g: [r["architecture"] for r in rows if r["geometry"] == g] for g in GEOMETRIES}
    by_geometry = {g: v for g, v in by_geometry.items() if v}
    headline["calibration"] = {g: summarise(v) for g, v in by_geometry.items()}
    if args.calibration_figure:
        calibration_figure(by_geometry, args.calibration_figure)
    headline.update({**large, "machine": machine(), "quick": bool(args.quick)})
    for r in real:
        headline[f"seconds_{r['scan']}"] = r["seconds"]
        headline[f"fit_mean_m_{r['scan']}"] = r["fit_mean_m"]
        headline[f"adtree_fit_mean_m_{r['scan']}"] = r["adtree_fit_mean_m"]
        headline[f"adtree_seconds_reference_{r['scan']}"] = r["adtree_seconds_reference"]
        if r["adtree_seconds_measured"] is not None:
            headline[f"adtree_seconds_measured_{r['scan']}"] = r["adtree_seconds_measured"]
    print(json.dumps(headline))


if __name__ == "__main__":
    main()
