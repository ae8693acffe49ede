"""Trees for the evaluation, from a dataset version (``prune_data``'s Lance dataset) or the built-in example.

Takes a dataset reference (``PATH``, ``PATH@3``, ``PATH@v1.0``); gives ``TreeModel``s: the
reconstructed skeleton as capsules for planning, the true skeleton (synthetic trees, with the
neighbours' wood as modelled) for execution, the cuts (the dataset's defined cuts, on the tree
being pruned where a truth tells which that is), and the points no cylinder explains. Without a
dataset, ``example_dataset()`` makes a small one with the simulator on first use and caches it.

Usage::

    ref = example_dataset()                       # ~/.cache/prune-toolchain/example-v3/dataset
    trees = load_trees(ref, tree_ids=None)        # list[TreeModel]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prune_eval.collision import World
from prune_data.label import LABEL_NOT_TREE
from prune_eval.errors import PlanningSetupError
from prune_eval.methods import Cut, TreeModel

EXAMPLE_TREES = 2
EXAMPLE_VERSION = "example-v3"  # bump when the simulator, labelling or reconstruction changes what it holds
LEFTOVER_M = 0.015
LEFTOVER_VOXEL_M = 0.02
LEFTOVER_MIN_POINTS = 8
ON_TRUTH_M = 0.01
NEIGHBOUR_M = 0.05


def cache_dir() -> Path:
    from prune_data.cli_console import state_dir

    return state_dir()


def example_dataset(*, progress=None) -> str:
    """The built-in example dataset (2 simulated trees, labelled and reconstructed), made once.

    The cache folder is locked while it is made, so two commands that both need it (a demo
    beside a first run) make it once; a dataset build stages its files, so a killed one
    leaves no half-written dataset behind.
    """
    import fcntl
    import shutil

    from prune_data.dataset_io import build_dataset
    from prune_data.label import LabelConfig
    from prune_data.outputs import read_marker
    from prune_data.synth.orchard import SynthConfig, synthesize

    root = cache_dir() / EXAMPLE_VERSION
    ds = root / "dataset"
    if (ds / "_versions").is_dir():
        return str(ds)
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another process making it: wait, then use its dataset
        if (ds / "_versions").is_dir():
            return str(ds)
        orchard = root / "orchard"
        marker = read_marker(orchard)
        if orchard.exists() and (marker is None or marker.get("state") != "complete"):
            shutil.rmtree(orchard)  # this cache's own folder, left incomplete by an older version or a kill
        if progress:
            progress("simulating the example orchard")
        if not orchard.exists():
            synthesize(SynthConfig(trees=EXAMPLE_TREES, seed=0, workers=1), orchard)
        if progress:
            progress("labelling and reconstructing the example trees")
        build_dataset(orchard, ds, LabelConfig(), overwrite=True)
    return str(ds)


def _skeleton_world(xyz, parent, radius, ground_z_m: float) -> World | None:
    if xyz is None or parent is None or radius is None or len(xyz) < 2:
        return None
    from prune_data.treegraph import Skeleton

    skel = Skeleton(np.asarray(xyz, np.float64), np.asarray(parent, np.int64), np.asarray(radius, np.float64))
    return World.from_skeleton(skel, ground_z_m=ground_z_m)


def leftover_points(row: dict) -> np.ndarray:
    """Tree points (kept or removed) farther than ``LEFTOVER_M`` from every cylinder: the centres of
    the 2 cm voxels that hold at least ``LEFTOVER_MIN_POINTS`` of them."""
    from prune_data.geometry import voxel_downsample
    from prune_data.skeleton import cylinder_distance
    from prune_data.treegraph import Skeleton

    pts, lab = row.get("before_xyz"), row.get("before_label")
    if pts is None or lab is None or row.get("skeleton_xyz") is None:
        return np.zeros((0, 3))
    tree_pts = pts[lab != LABEL_NOT_TREE]
    skel = Skeleton(np.asarray(row["skeleton_xyz"], np.float64), np.asarray(row["skeleton_parent"], np.int64),
                    np.asarray(row["skeleton_radius"], np.float64))
    far = tree_pts[cylinder_distance(skel, tree_pts) > LEFTOVER_M]
    if len(far) == 0:
        return np.zeros((0, 3))
    centers, inverse = voxel_downsample(far, LEFTOVER_VOXEL_M)
    # a twig leaves many points in a voxel; scanner noise and stray returns leave one or two
    return centers[np.bincount(inverse) >= LEFTOVER_MIN_POINTS]


GROUND_MIN_POINTS = 100
GROUND_PERCENTILE = 1.0


def ground_z_m(row: dict) -> float:
    """The ground's height under a tree: the 1st percentile of the height of the scan's points that
    segmentation took for not-tree (the ground among them), never above the skeleton's lowest vertex.

    The lowest reconstructed vertex alone sits above the ground by the segmentation's ground band
    and half a level set. A row without such points (a model, a ToF frame of the crown) falls back
    to the lowest vertex.
    """
    lowest = float(np.min(row["skeleton_xyz"][:, 2]))
    pts, lab = row.get("before_xyz"), row.get("before_label")
    if pts is None or lab is None or len(pts) != len(lab):
        return lowest
    other = pts[lab == LABEL_NOT_TREE]
    if len(other) < GROUND_MIN_POINTS:
        return lowest
    return min(float(np.percentile(other[:, 2], GROUND_PERCENTILE)), lowest)


def tree_from_row(row: dict, *, with_leftovers: bool = False) -> TreeModel:
    """The evaluator's view of one dataset row.

    Every defined cut is a trial, as for a real dataset: the truth never chooses them. Where the
    row has a true skeleton (simulated trees), it describes the tree being pruned and not the
    neighbours' wood that the scan (and so the model) also holds; execution collides against the
    true tree plus the modelled capsules that lie away from it (``NEIGHBOUR_M``): the neighbours as
    reconstructed, since nothing truer of them is at hand. Each cut is then marked on the true
    wood or not (its point within ``ON_TRUTH_M`` of that execution world's surface,
    ``TreeModel.cut_on_true_wood``); a cut off it can be executed, and fails as ``missed_cut``.
    """
    tree_id = row["tree_id"]
    cuts_raw = row.get("cuts") or []
    cuts = [Cut(np.asarray(c["position"], np.float64), np.asarray(c["normal"], np.float64), float(c["radius"]))
            for c in cuts_raw]
    if row.get("skeleton_xyz") is None:
        raise PlanningSetupError(f"tree {tree_id}: no skeleton in the dataset (run the dataset build with reconstruction)")
    ground = ground_z_m(row)
    planning = _skeleton_world(row["skeleton_xyz"], row["skeleton_parent"], row["skeleton_radius"], ground)
    truth = _skeleton_world(row.get("truth_skeleton_xyz"), row.get("truth_skeleton_parent"),
                            row.get("truth_skeleton_radius"), ground)
    on_true_wood = None
    if truth is not None:
        mid = (planning.capsules[:, :3] + planning.capsules[:, 3:6]) / 2
        away = truth.distances_m(mid) >= NEIGHBOUR_M
        truth = truth.joined(planning.without(~away))
        if cuts:
            # signed: a cut point inside the wood (on a branch's axis) is on it
            on_true_wood = truth.distances_m(np.array([c.position_m for c in cuts])) < ON_TRUTH_M
    left = leftover_points(row) if with_leftovers else np.zeros((0, 3))
    return TreeModel(tree_id, planning, cuts, truth, left, on_true_wood)


def list_tree_ids(ref: str) -> list[str]:
    from prune_data.dataset import open_dataset

    return sorted(open_dataset(ref).to_table(columns=["tree_id"])["tree_id"].to_pylist())


def load_tree(ref: str, tree_id: str, *, with_leftovers: bool = False) -> TreeModel:
    """One tree of a dataset version; the dataset's own errors (a leaf of ``PruneError``) pass as they are."""
    from prune_data.dataset import read_tree

    return tree_from_row(read_tree(ref, tree_id), with_leftovers=with_leftovers)


def dataset_version(ref: str) -> int:
    from prune_data.dataset import open_dataset

    return int(open_dataset(ref).version)
