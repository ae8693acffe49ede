"""Cut feasibility: how many trials any method on the circle could execute at all (a bound of overall success).

For every reachable trial (tree, base pose, cut) of a dataset, it asks whether some cut pose on the
circle around the cut (``--angles`` angles at the methods' r_c, 0.01 m) has an IK
solution (TRAC-IK from ``--ik-seeds`` random starts) that is no collision under the execution's
contact rule, on PyBullet's exact geometry: under ``rigid``, it touches nothing but the branch
being cut within 5 cm of the cut; under ``wrench``, it may also push pliable branches (each by its
penetration there) while their summed force stays under 20 N. It asks this of the true tree (what
execution collides against) and of the reconstructed model (what planning sees), under both rules. A trial without such a pose fails in execution whatever the method does before,
so the share of trials with one bounds every method's overall success from above (up to the IK
that a few seeds miss). With ``--runs``, each run's overall success is split by the verdict of
its own contact rule.

Usage::

    python benchmarks/cut_feasibility.py --dataset /tmp/orchard21.lance [--workers 2] [--runs RUN ...]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import machine  # noqa: E402

def feasible_angles(ref: str, tree_id: str, n_angles: int, ik_seeds: int) -> list[dict]:
    """Per reachable trial of one tree: how many angles have a free cut configuration, in truth and model."""
    from prune_eval.ik.solvers import TracIKSolver
    from prune_eval.methods import BODY_REACH_M, REACH_M
    from prune_eval.methods.pose_sampler import PoseSamplerConfig
    from prune_eval.poses import pose_generating
    from prune_eval.robot import SHOULDER_HEIGHT_M
    from prune_eval.scene import Scene
    from prune_eval.contact import ContactConfig, ContactRule
    from prune_eval.servo import ServoConfig, offending_contact
    from prune_eval.trees import load_tree

    tree = load_tree(ref, tree_id)
    tracik = TracIKSolver(timeout_s=0.01)
    thetas = np.linspace(-np.pi, np.pi, n_angles, endpoint=False)
    allowed_m = ServoConfig().allowed_radius_m
    rows = []
    for b, T_world_base in enumerate(tree.bases()):
        shoulder = T_world_base[:3, 3] + [0, 0, SHOULDER_HEIGHT_M]
        T_base_world = np.linalg.inv(T_world_base)
        worlds = {"truth": tree.execution.around(shoulder, BODY_REACH_M),
                  "model": tree.planning.around(shoulder, BODY_REACH_M)}
        scenes = {k: Scene(w, T_world_base) for k, w in worlds.items()}
        try:
            for c, cut in enumerate(tree.cuts):
                if np.linalg.norm(cut.position_m - shoulder) > REACH_M:
                    continue
                T_world_cut = pose_generating(cut.position_m, cut.normal, PoseSamplerConfig.r_cut_m, thetas)
                row = {"tree_id": tree_id, "base_pose": b, "cut_id": c}
                solutions = [tracik.solve(T_base_world @ T_world_cut[k], ik_seeds, seed=k).q_rad for k in range(n_angles)]
                for kind, scene in scenes.items():
                    target = set(np.flatnonzero(worlds[kind].cut_branch(cut.position_m)).tolist())
                    for rule in ContactRule:
                        contact = ContactConfig(rule=rule)
                        free = 0
                        for qs in solutions:
                            for q in qs:
                                scene.set_q(q)
                                if offending_contact(scene, scene.contacts(), target, cut.position_m, allowed_m,
                                                     contact) is None:
                                    free += 1
                                    break
                        row[f"angles_{kind}_{rule.value}"] = free
                rows.append(row)
        finally:
            for scene in scenes.values():
                scene.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="PATH[@VERSION] of a dataset with true trees")
    ap.add_argument("--angles", type=int, default=32)
    ap.add_argument("--ik-seeds", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--trees", default=None, help="comma-separated tree ids (default: all)")
    ap.add_argument("--runs", nargs="*", type=Path, default=[], help="prune-eval runs to split by the verdict")
    ap.add_argument("--plot", type=Path, default=None, help="write a per-tree figure here (.png)")
    args = ap.parse_args()

    import pandas as pd
    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from prune_eval.methods.pose_sampler import PoseSamplerConfig
    from prune_eval.trees import list_tree_ids

    ids = args.trees.split(",") if args.trees else list_tree_ids(args.dataset)
    rows: list[dict] = []
    # lance is not fork-safe: the workers are spawned
    with Progress(console=Console(stderr=True)) as progress, ProcessPoolExecutor(
            args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        task = progress.add_task("trees", total=len(ids))
        for part in pool.map(feasible_angles, [args.dataset] * len(ids), ids, [args.angles] * len(ids),
                             [args.ik_seeds] * len(ids)):
            rows.extend(part)
            progress.advance(task)
    df = pd.DataFrame(rows)
    result = {"trials": len(df)}
    for rule in ("rigid", "wrench"):
        truth, model = df[f"angles_truth_{rule}"] > 0, df[f"angles_model_{rule}"] > 0
        result[f"feasible_share_truth_{rule}"] = round(float(truth.mean()), 3)
        result[f"feasible_share_model_{rule}"] = round(float(model.mean()), 3)
        result[f"feasible_share_both_{rule}"] = round(float((truth & model).mean()), 3)
        result[f"median_free_angles_truth_{rule}"] = float(statistics.median(df[f"angles_truth_{rule}"]))
    result.update(angles=args.angles, ik_seeds=args.ik_seeds)
    for run in args.runs:
        res = pd.read_parquet(run / "results.parquet")
        stored = json.loads((run / "config.json").read_text())
        rule = stored["run"].get("contact", "rigid")  # runs from before the contact rule were rigid
        res = res[res.reachable].merge(df, on=["tree_id", "base_pose", "cut_id"])
        ok = res[f"angles_truth_{rule}"] > 0
        name = f"{str(res.method.iloc[0]) if len(res) else run.name}_{rule}"
        result[f"overall_success_{name}"] = round(float(res.overall_success.mean()), 3)
        result[f"overall_success_where_feasible_{name}"] = round(float(res[ok].overall_success.mean()), 3)
        result[f"successes_where_infeasible_{name}"] = int(res[~ok].overall_success.sum())
    result["machine"] = machine()
    shares = {f"{kind}_{rule}": df[f"angles_{kind}_{rule}"] > 0 for kind in ("truth", "model") for rule in ("rigid", "wrench")}
    per_tree = df.assign(**shares).groupby("tree_id")[list(shares)].mean()
    table = Table(title="Share of reachable trials with a free cut pose on the circle")
    for col in ("tree", "trials", *shares):
        table.add_column(col, justify="right")
    counts = df.groupby("tree_id").size()
    for tid, row in per_tree.iterrows():
        table.add_row(tid, str(counts[tid]), *(f"{row[c]:.2f}" for c in shares))
    Console(width=120).print(table)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(10, 3.2))
        x = np.arange(len(per_tree))
        ax.bar(x - 0.3, per_tree.truth_rigid, 0.2, label="a free cut pose in the true tree, rigid rule")
        ax.bar(x - 0.1, per_tree.truth_wrench, 0.2, label="in the true tree, wrench rule")
        ax.bar(x + 0.1, per_tree.model_rigid, 0.2, label="in the reconstructed model, rigid rule")
        ax.bar(x + 0.3, per_tree.model_wrench, 0.2, label="in the model, wrench rule")
        ax.axhline(0.85, color="red", ls="--", lw=1, label="holistic-plus target, procedural orchard")
        ax.set_xticks(x, per_tree.index, rotation=60, fontsize=8)
        ax.set_ylim(0, 1)
        ax.set_ylabel("share of trials")
        ax.legend(fontsize=8, loc="lower right")
        ax.set_title(f"Cuts any method on the circle could execute ({args.angles} angles, r_c = {PoseSamplerConfig.r_cut_m} m)")
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.plot.with_suffix(".tmp.png")
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
        tmp.rename(args.plot)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
