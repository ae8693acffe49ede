"""What segmentation's outlier stage leaves out of simulated trees, by what the points truly are.

For every before file of the given ``prune-data synth`` orchards: the points that reach the outlier
stage (crop, ground and clustering done, as ``segment_tree`` runs them), and of them the ones each
rule drops, counted by the simulator's truth: the target tree's removed and kept wood, the
neighbours' wood, poles, wires and the drip line. The rules are the stage as configured
(:func:`prune_data.segment.local_outliers`, the default 16 neighbours and factor 3) and, as the
baseline it replaced, PCL's statistical filter over the same points (mean distance to 16
neighbours above the file's mean + 3 standard deviations). Points the wire stage takes out
afterwards count for neither. Also the AdTree sample scans of ``--data`` (no truth: how many
points each rule drops, and their median distance to the points kept, in median spacings).
Procedural and real-geometry trees are reported apart (keys of the second end in
``_real_geometry``).

Usage::

    python benchmarks/outlier_bench.py --orchard orchard/ --orchard orchard_real/ --data ../shared/data
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._common import GEOMETRIES, machine, orchard_trees, suffix  # noqa: E402

NEIGHBORS, FACTOR = 16, 3.0


def statistical(points: np.ndarray) -> np.ndarray:
    """PCL's statistical outlier filter, the rule the stage replaced: (N,) bool."""
    from prune_data.geometry import kdtree

    dist, _ = kdtree(points).query(points, k=NEIGHBORS + 1, workers=-1)
    spread = dist[:, 1:].mean(axis=1)
    return spread > spread.mean() + FACTOR * spread.std()


def local(points: np.ndarray) -> np.ndarray:
    from prune_data.segment import local_outliers

    return local_outliers(points, neighbors=NEIGHBORS, ratio=FACTOR)


RULES = {"local": local, "statistical": statistical}


def stage_input(points_local: np.ndarray, origin: np.ndarray, *, wires: bool) -> np.ndarray:
    """With ``wires`` false the points the outlier stage sees (crop, ground and clustering done);
    with it true those the wire stage then leaves in the tree. (N,) bool."""
    from prune_data.segment import SegmentConfig, segment_tree

    return segment_tree(points_local, origin, SegmentConfig(outlier_neighbors=0, wires=wires), seed=0).tree_mask


def orchard_counts(folders: list[Path]) -> dict[str, dict[str, dict[str, int]]]:
    """Per geometry, per rule, the points dropped by truth class (and the target's removed points)."""
    import pyarrow.parquet as pq

    from prune_data.io import read_cloud
    from prune_data.synth.sensors import PART_DRIP, PART_NEIGHBOUR, PART_POLE, PART_TREE, PART_WIRE

    out = {g: {r: {} for r in RULES} for g in GEOMETRIES}
    for tree_dir, _, geometry in orchard_trees(folders):
        cloud = read_cloud(tree_dir / "before.laz")
        truth = pq.read_table(tree_dir / "truth" / "before_points.parquet", columns=["label", "part"])
        label, part = truth["label"].to_numpy(), truth["part"].to_numpy()
        classes = {
            "target_removed": (part == PART_TREE) & (label == 1),
            "target_kept": (part == PART_TREE) & (label == 0),
            "neighbour_wood": part == PART_NEIGHBOUR,
            "clutter": np.isin(part, [PART_POLE, PART_WIRE, PART_DRIP]),
        }
        idx = np.flatnonzero(stage_input(cloud.points_local, cloud.origin, wires=False))
        stays = stage_input(cloud.points_local, cloud.origin, wires=True)
        for rule, fn in RULES.items():
            dropped = np.zeros(len(label), dtype=bool)
            dropped[idx[fn(cloud.points_local[idx])]] = True
            dropped &= stays
            counts = out[geometry][rule]
            for name, mask in classes.items():
                counts[name] = counts.get(name, 0) + int((dropped & mask).sum())
            counts["target_removed_total"] = counts.get("target_removed_total", 0) + int(classes["target_removed"].sum())
        print(tree_dir.name, {r: out[geometry][r]["target_removed"] for r in RULES}, file=sys.stderr, flush=True)
    return {g: v for g, v in out.items() if v["local"]}


def scan_counts(data: Path) -> dict[str, dict[str, float]]:
    """Per AdTree sample scan and rule: points dropped, and their median distance to the rest in spacings."""
    from prune_data.geometry import kdtree, median_spacing
    from prune_data.io import read_cloud

    out = {}
    for name in ("tree1", "tree7"):
        cloud = read_cloud(data / "real_scans" / f"{name}.xyz")
        points = cloud.points_local[stage_input(cloud.points_local, cloud.origin, wires=False)]
        spacing = median_spacing(points, seed=0)
        for rule, fn in RULES.items():
            dropped = fn(points)
            gap = kdtree(points[~dropped]).query(points[dropped])[0] if dropped.any() else np.zeros(1)
            out[f"{name}_{rule}"] = {"dropped": int(dropped.sum()), "median_gap_spacings": float(np.median(gap) / spacing)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--orchard", type=Path, action="append", required=True, help="a prune-data synth folder (repeat)")
    ap.add_argument("--data", type=Path, default=None, help="the shared data folder, for the AdTree sample scans")
    args = ap.parse_args()
    result: dict = {}
    for geometry, rules in orchard_counts(args.orchard).items():
        for rule, counts in rules.items():
            for name, n in counts.items():
                result[f"{rule}_{name}{suffix(geometry)}"] = n
    if args.data is not None:
        result["real_scans"] = scan_counts(args.data)
    result["machine"] = machine()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
