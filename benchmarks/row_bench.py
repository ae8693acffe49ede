"""Row scans split into trees and labelled end to end, against the truth of ``prune-data synth --rows``.

For every row of the given row orchards (``prune-data synth --rows`` folders; procedural and
real-geometry trees are reported apart, keys of the second ending in ``_real_geometry``):

- ``prune-data split`` of the before and after row (timed, in this process);
- ``split_accuracy``: the share of the before row's wood points that went to the split tree
  standing on their true tree's trunk (a point in no tree, or in a neighbour's, is a miss).
  Split trees are matched to true trees one to one, nearest trunks first, within 0.25 m;
  ``trees_found`` counts the true trees matched, ``trees_extra`` the split trees left over (a
  second stem of a forked tree, a low branch taken for a stem), whose wood counts as a miss;
- ``f1_min_row``: each true tree's label F1 (removed wood), labelled from its split files, over
  the row's points of that tree and of its split files; beside it ``f1_min_true_split``, the
  same labelling of the true per-tree files cut from the same row scans by the true tree ids
  (the after points moved by the split's row registration), so that the difference is the
  split's alone.

With ``--split-only``, the split alone is scored (before rows only, no labelling), e.g. on the
rows of a block.

With ``--peer-python PY`` (a Python with dendromatics, 3DFin's engine; see ``peer_3dfin.py``),
each before row is also split by 3DFin, which gives each point to the nearest stem axis, and
scored the same way: ``split_accuracy_3dfin``, with the stems it found.

With ``--block``, a whole simulated block (a ``synth --rows`` folder of several rows, e.g. 10
rows of the 11 real-geometry trees: 113M + 112M points) goes through what a campaign does,
in this process: ``prune-data split ROWS --executor ray`` (every row streamed, ``--workers``
rows at once), then ``dataset build`` of every pair into one dataset on a local Ray instance
of ``--workers`` workers. It reports
``seconds_row_100m`` (split and build, wall), ``peak_gb_row_100m`` (the peak resident memory of
this process and all its workers together, sampled), ``ratio_to_bare`` (against the bare
minimum in the same process: reading every row file whole and one nearest-neighbour query of
the before row's points in the after row's kd-tree, within the label radius) and ``speedup_ray_2_workers`` (the same split and build
on one-worker Ray instances, over the two-worker ones; each instance started fresh).

Usage::

    prune-data synth --rows --out rows_proc/
    prune-data synth --rows --models ../shared/data/qsm_models --out rows_real/
    python benchmarks/row_bench.py --rows rows_proc/ --rows rows_real/ --peer-python peer/bin/python \
        --picture docs/img/split_row.png
    prune-data synth --rows --models ../shared/data/qsm_models --variants 10 --out block/
    python benchmarks/row_bench.py --block block/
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

import laspy
import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import GEOMETRIES, ProcessTreeMemory, machine, peak_rss_gb, suffix  # noqa: E402
from benchmarks.label_bench import scores  # noqa: E402
from prune_data.dataset_io import build_dataset  # noqa: E402
from prune_data.io import write_points_las  # noqa: E402
from prune_data.label import LabelConfig, label_files  # noqa: E402
from prune_data.split import SOURCE_INDEX, SplitConfig, split_block, split_rows  # noqa: E402
from prune_data.synth.orchard import ROWS_DIR, TRUE_LABEL, TRUE_TREE  # noqa: E402


def _match(split_trees: list[dict], true_trees: list[dict], within_m: float = 0.25) -> dict:
    """Split tree id -> true tree number, one to one by trunk position, nearest pairs first
    (0: no true tree within ``within_m``, or one already matched: an extra tree, e.g. one stem of
    a forked tree split from the other, whose wood then counts as given to no tree)."""
    tx = np.array([t["position_world"][:2] for t in true_trees])
    sx = np.array([t["position_world"][:2] for t in split_trees]).reshape(-1, 2)
    d = np.linalg.norm(sx[:, None, :] - tx[None, :, :], axis=2)
    out = {t["tree_id"]: 0 for t in split_trees}
    taken: set[int] = set()
    for i, k in zip(*np.unravel_index(np.argsort(d, axis=None), d.shape)):
        if d[i, k] >= within_m:
            break
        tid = split_trees[i]["tree_id"]
        if out[tid] == 0 and k not in taken:
            out[tid] = true_trees[k]["true_tree"]
            taken.add(k)
    return out


def _label(before: Path, after: Path, out: Path) -> np.ndarray | None:
    try:
        result, _ = label_files(before, after, out, LabelConfig(), overwrite=True)
    except Exception as exc:  # noqa: BLE001 - a refused tree is reported, not fatal
        Console(stderr=True).log(f"{before.parent.name}: {exc}")
        return None
    return result.labels


def peer_scores(row_dir: Path, work: Path, peer_python: Path, tree_of: np.ndarray, true_trees: list[dict]) -> dict:
    """3DFin's individualization of the before row (``peer_3dfin.py`` under ``peer_python``), scored as ours."""
    out = work / "peer.npz"
    proc = subprocess.run([str(peer_python), str(Path(__file__).with_name("peer_3dfin.py")), str(row_dir / "before.laz"),
                           str(out)], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{peer_python}: peer_3dfin.py failed on {row_dir}: {proc.stderr.strip().splitlines()[-1:]}")
    got = np.load(out)
    stems = [{"tree_id": int(i), "position_world": xy} for i, xy in zip(got["ids"], got["stems_xy"])]
    match = _match(stems, true_trees)
    lookup = np.zeros(int(max(got["ids"].max(initial=0), got["tree"].max(initial=0))) + 1, np.int64)
    for i, k in match.items():
        lookup[i] = k
    assigned = lookup[got["tree"]]
    wood = tree_of > 0
    return {"split_accuracy_3dfin": float((assigned[wood] == tree_of[wood]).mean()),
            "found_3dfin": sum(v > 0 for v in match.values()), "extra_3dfin": sum(v == 0 for v in match.values()),
            "seconds_3dfin": float(got["seconds"]), "peer_settings": json.loads(str(got["settings"]))}, assigned


def _draw(row_dir: Path, picture: Path, pts: np.ndarray, tree_of: np.ndarray, splits: dict[str, np.ndarray]) -> None:
    """The row's wood (and whatever a split gave to a tree), side view, one panel per split."""
    from prune_data.plot import render_split

    show = (tree_of > 0) | np.any([a > 0 for a in splits.values()], axis=0)
    panels = []
    for name, assigned in splits.items():
        wrong = (tree_of > 0) & (assigned != tree_of)
        share = wrong[tree_of > 0].mean()
        panels.append((f"{name}: {share:.1%} of the wood in the wrong tree or none", pts[show], assigned[show], wrong[show]))
    render_split(panels, picture, title=f"row {row_dir.parent.parent.name}/{row_dir.name}, coloured by the tree each point was given")


def _f1_scores(row_dir: Path, work: Path, summary, match: dict, files: dict, b_pts: np.ndarray,
               tree_of: np.ndarray, label_of: np.ndarray, true_trees: list[dict]) -> dict:
    """Label F1 of each true tree from its split files, and from its true per-tree files."""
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
    for t in true_trees:
        k = t["true_tree"]
        folder = work / "true" / f"k{k}"
        folder.mkdir(parents=True, exist_ok=True)
        write_points_las(folder / "before.laz", b_pts[tree_of == k])
        write_points_las(folder / "after.laz", a_pts[a_tree == k])
        labels = _label(folder / "before.laz", folder / "after.laz", folder / "before.labels.laz")
        if labels is not None:
            f1_true[k] = scores(labels, label_of[tree_of == k])["f1"]
    return {"f1_min_row": min(f1_split.values()) if f1_split else float("nan"),
            "f1_median_row": statistics.median(f1_split.values()) if f1_split else float("nan"),
            "f1_min_true_split": min(f1_true.values()) if f1_true else float("nan"),
            "labelled": f"{len(f1_split)}/{len(true_trees)}"}


def row_scores(row_dir: Path, work: Path, console: Console, peer_python: Path | None = None,
               picture: Path | None = None, split_only: bool = False) -> dict:
    true_trees = json.loads((row_dir / "trees.json").read_text())["trees"]
    t0 = time.perf_counter()
    # the before row's ownership does not depend on the after row: --split-only leaves it out
    summary = split_rows(row_dir / "before.laz", None if split_only else row_dir / "after.laz", work / "split", SplitConfig())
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
           "extra": sum(v == 0 for v in match.values()),
           "posts": len(summary.posts), "points": len(tree_of), "split_s": seconds,
           "split_accuracy": float((assigned[wood] == tree_of[wood]).mean())}
    b_pts = np.column_stack([before.x, before.y, before.z])
    if not split_only:
        row.update(_f1_scores(row_dir, work, summary, match, files, b_pts, tree_of, label_of, true_trees))
    splits = {"prune-data split": assigned}
    if peer_python is not None:
        peer, splits["3DFin (dendromatics), orchard stripe"] = peer_scores(row_dir, work, peer_python, tree_of, true_trees)
        row.update(peer)
        console.log(f"{row_dir.name}: 3DFin split {row['split_accuracy_3dfin']:.3f}, {row['seconds_3dfin']:.1f} s")
    f1 = "" if split_only else f", F1 min {row['f1_min_row']:.3f} (true split {row['f1_min_true_split']:.3f})"
    console.log(f"{row_dir.name}: split {row['split_accuracy']:.3f}{f1}, {seconds:.1f} s")
    if picture is not None:
        _draw(row_dir, picture, b_pts - b_pts.min(axis=0), tree_of, splits)
    return row


def _points(path: Path) -> int:
    with laspy.open(path) as f:
        return f.header.point_count


def _bare_s(rows: list[Path]) -> float:
    """Read every row file whole and query the before row's points in the after row's kd-tree,
    within the label radius (the question change detection asks of each point)."""
    from scipy.spatial import cKDTree

    radius_m = LabelConfig().change.radius_m
    t0 = time.perf_counter()
    for row in rows:
        b, a = laspy.read(row / "before.laz"), laspy.read(row / "after.laz")
        cKDTree(np.column_stack([a.x, a.y, a.z])).query(np.column_stack([b.x, b.y, b.z]), k=1,
                                                         distance_upper_bound=radius_m, workers=-1)
    return time.perf_counter() - t0


def _block_run(folder: Path, work: Path, workers: int, console: Console) -> tuple[float, float, int, int]:
    """``prune-data split ROWS --workers N --executor ray`` then ``dataset build SPLIT --workers N
    --executor ray``: (split seconds, build seconds, trees, trees skipped)."""
    t0 = time.perf_counter()
    summaries = split_block(folder / ROWS_DIR, work / "split", SplitConfig(), workers=workers, executor="ray",
                            progress=lambda row: console.log(f"{workers} workers: split {row}, {time.perf_counter() - t0:.0f} s"))
    split_s = time.perf_counter() - t0
    trees = sum(len(s.trees) for s in summaries.values())
    t1 = time.perf_counter()
    _, skipped = build_dataset([work / "split"], work / "block.lance", LabelConfig(), skip_failed=True, workers=workers,
                               executor="ray")
    build_s = time.perf_counter() - t1
    console.log(f"{workers} workers: split {split_s:.0f} s, built {trees - len(skipped)} of {trees} trees in {build_s:.0f} s")
    return split_s, build_s, trees, len(skipped)


def block_scores(folder: Path, workers: int, console: Console) -> dict:
    rows = sorted((folder / ROWS_DIR).iterdir())
    n_before = sum(_points(r / "before.laz") for r in rows)
    n_after = sum(_points(r / "after.laz") for r in rows)
    console.log(f"block: {len(rows)} rows, {n_before:,} + {n_after:,} points")
    bare = _bare_s(rows)
    console.log(f"bare (read + one kd-tree query): {bare:.1f} s")
    with tempfile.TemporaryDirectory(prefix="row_bench_block_") as tmp:
        with ProcessTreeMemory() as memory:
            split_s, build_s, trees, skipped = _block_run(folder, Path(tmp) / "n", workers, console)
    with tempfile.TemporaryDirectory(prefix="row_bench_block_") as tmp:
        split_1_s, build_1_s, _, _ = _block_run(folder, Path(tmp) / "one", 1, console)
    seconds = split_s + build_s
    return {"block_rows": len(rows), "block_points_before": n_before, "block_points_after": n_after,
            "block_trees": trees, "block_trees_skipped": skipped,
            "seconds_row_100m": seconds, "split_s_row_100m": split_s, "build_s_row_100m": build_s,
            "peak_gb_row_100m": memory.peak_gb, "bare_s_row_100m": bare, "ratio_to_bare": seconds / bare,
            "seconds_row_100m_1_worker": split_1_s + build_1_s,
            f"speedup_ray_{workers}_workers": (split_1_s + build_1_s) / seconds,
            f"speedup_ray_{workers}_workers_split": split_1_s / split_s,
            f"speedup_ray_{workers}_workers_build": build_1_s / build_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=Path, action="append", default=[], help="A prune-data synth --rows folder (repeatable).")
    parser.add_argument("--block", type=Path, help="A prune-data synth --rows folder of several rows, timed as one block.")
    parser.add_argument("--workers", type=int, default=2, help="Ray workers of the block's split and build [default: 2].")
    parser.add_argument("--peer-python", type=Path, help="A Python with dendromatics (3DFin): its split of each --rows row beside ours.")
    parser.add_argument("--split-only", action="store_true", help="Score the split alone (no labelling, no f1 keys).")
    parser.add_argument("--picture", type=Path, help="Draw the first row of the last --rows folder, split (and 3DFin's), as this PNG.")
    args = parser.parse_args()
    if not args.rows and not args.block:
        parser.error("give --rows, --block or both")
    console = Console(stderr=True)
    if args.block:
        block = block_scores(args.block, args.workers, console)
        if not args.rows:
            print(json.dumps({**block, "machine": machine()}))
            return
    results = []
    for folder in args.rows:
        manifest = json.loads((folder / "manifest.json").read_text())
        geometry = "real_geometry" if manifest["config"].get("models") else "procedural"
        for k, row_dir in enumerate(sorted((folder / ROWS_DIR).iterdir())):
            picture = args.picture if folder == args.rows[-1] and k == 0 else None
            with tempfile.TemporaryDirectory(prefix="row_bench_") as tmp:
                results.append({"geometry": geometry, **row_scores(row_dir, Path(tmp), console, args.peer_python, picture, args.split_only)})
    table = Table(title="row scans split and labelled end to end (label F1 of removed wood)")
    cols = ["geometry", "row", "trees", "found", "extra", "posts", "points", "split_accuracy", "f1_min_row",
            "f1_min_true_split", "labelled", "split_s"]
    if args.split_only:
        cols = [c for c in cols if c not in ("f1_min_row", "f1_min_true_split", "labelled")]
    if args.peer_python:
        cols += ["split_accuracy_3dfin", "found_3dfin", "extra_3dfin", "seconds_3dfin"]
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
            f"trees_extra{sfx}": sum(r["extra"] for r in mine),
            f"split_s_per_million_points{sfx}": statistics.median(r["split_s"] / (r["points"] / 1e6) for r in mine),
        })
        if not args.split_only:
            headline.update({f"f1_min_row{sfx}": min(r["f1_min_row"] for r in mine),
                             f"f1_min_true_split{sfx}": min(r["f1_min_true_split"] for r in mine)})
        if args.peer_python:
            peer = [r["split_accuracy_3dfin"] for r in mine]
            headline.update({
                f"split_accuracy_3dfin{sfx}": min(peer), f"split_accuracy_3dfin_median{sfx}": statistics.median(peer),
                f"trees_found_3dfin{sfx}": f"{sum(r['found_3dfin'] for r in mine)}/{sum(r['trees'] for r in mine)}",
                f"trees_extra_3dfin{sfx}": sum(r["extra_3dfin"] for r in mine),
                # 3DFin processes the before row in memory (reading left out); the split streams its rows from file
                f"seconds_per_million_points_3dfin_before_only{sfx}": statistics.median(
                    r["seconds_3dfin"] / (r["points"] / 1e6) for r in mine),
            })
    if args.peer_python:
        headline["peer_settings"] = results[0]["peer_settings"]
    if args.block:
        headline.update(block)
    print(json.dumps({**headline, "peak_gb": peak_rss_gb(), "machine": machine()}))


if __name__ == "__main__":
    main()
