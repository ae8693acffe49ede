"""Planning benchmark: our vectorized RRT-Connect against OMPL's on the same problems and checker, and PBS.

Problems: the robot at each of the 8 base poses in front of real orchard tree models
(``qsm_models/``: cuts on side branches, 1-5 cm thick, a third of the way along a cylinder, as the
models carry no pruning labels) and of synthetic orchard trees (``--orchard``: their true cuts).
Per (tree, base) up to ``--per-base`` cuts within reach; for each, the approach pose facing the
base (r_a = 0.12 m) and a collision-free IK solution of it as the goal: of the solutions by
damped least squares from 64 seeded random starts, the free one farthest from the joint limits
(the same problems on every run, which TRAC-IK's racing solvers do not give); the start is the
ready pose. Both planners get the same goal, checker (32 states per radian) and range, and a
30 s limit (5 s with ``--quick``). OMPL runs twice: as shipped (the paper's baseline, and the
``speedup_median``), and with our straight-motion check first (``*_direct_first``), so that only
the search differs. Times: each problem that every planner solved is planned ``--repeats``
times, interleaved, and each planner's time is that problem's median. The first round alone
(cold caches: the checker's grid was just built and IK ran in between; ours always first)
is reported too, as ``median_ms_*_first_round``; solve rates count the first round's single try.
PBS: every solved plan of ours is time-parameterized at half speed and executed in PyBullet, then
servoed to the cut pose (r_c = 0.01 m).

Usage::

    python benchmarks/plan_bench.py [--quick] --data ../shared/data [--orchard /tmp/orchard21]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import statistics
import sys
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import machine  # noqa: E402

R_APPROACH_M = 0.12
R_CUT_M = 0.01
REACH_M = 0.85


def qsm_trees(data: Path) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    from prune_data.dataset_io import read_cylinders
    from prune_eval.collision import World

    out = []
    for path in sorted((data / "qsm_models").glob("*.txt")):
        start, axis, radius, _ = read_cylinders(path)
        world = World.from_cylinders(start, axis, radius)
        side = np.flatnonzero((radius >= 0.005) & (radius <= 0.025) & (np.linalg.norm(axis, axis=1) > 0.03))
        out.append((path.stem, world.capsules, start[side] + axis[side] / 3, axis[side]))
    return out


def orchard_trees(orchard: Path, limit: int) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    import pandas as pd

    from prune_data.treegraph import read_skeleton_parquet
    from prune_eval.collision import World

    out = []
    for tree in sorted(p for p in orchard.iterdir() if (p / "truth" / "skeleton.parquet").exists())[:limit]:
        skel = read_skeleton_parquet(tree / "truth" / "skeleton.parquet")
        origin = skel.xyz_m[0].copy()
        skel = dataclasses.replace(skel, xyz_m=skel.xyz_m - origin)
        cuts = pd.read_parquet(tree / "truth" / "cuts.parquet")
        world = World.from_skeleton(skel)
        out.append((tree.name, world.capsules, cuts[["x", "y", "z"]].to_numpy() - origin,
                    cuts[["nx", "ny", "nz"]].to_numpy()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="shared data folder (holds qsm_models/)")
    ap.add_argument("--orchard", type=Path, default=None, help="a `prune-data synth` orchard")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--per-base", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=5,
                    help="rounds per problem that every planner solved; times are each problem's median")
    args = ap.parse_args()

    from prune_eval.collision import CollisionChecker, World
    from prune_eval.ik.solvers import free_ik_farthest_from_limits
    from prune_eval.plan.ompl_rrtc import plan_ompl_rrtc
    from prune_eval.plan.rrtc import RRTCConfig, plan_rrtc
    from prune_eval.plan.smooth import time_parameterize
    from prune_eval.poses import base_poses, facing_theta, pose_generating
    from prune_eval.robot import Q_READY_RAD, QDD_MAX_RAD_S2, SHOULDER_HEIGHT_M, load_robot
    from prune_eval.scene import Scene
    from prune_eval.servo import execute

    per_base = args.per_base or (1 if args.quick else 3)
    timeout = 5.0 if args.quick else 30.0
    trees = qsm_trees(args.data)
    if args.orchard:
        trees += orchard_trees(args.orchard, 2 if args.quick else 6)
    if args.quick:
        trees = trees[:1] + trees[-1:]
    robot = load_robot()
    rng = np.random.default_rng(args.seed)
    console = Console(stderr=True)
    rows = []
    for name, caps, cut_pos, cut_normal in trees:
        world = World(caps)
        lo, hi = world.aabb_m
        bases = base_poses(lo, hi)
        for b, T_world_base in enumerate(bases[:2] if args.quick else bases):
            checker = CollisionChecker(world, T_world_base)
            shoulder = T_world_base[:3, 3] + [0, 0, SHOULDER_HEIGHT_M]
            near = np.flatnonzero(np.linalg.norm(cut_pos - shoulder, axis=1) < REACH_M)
            rng.shuffle(near)
            made = 0
            for c in near:
                if made >= per_base:
                    break
                t_c, v_c = cut_pos[c], cut_normal[c]
                theta = facing_theta(t_c, v_c, T_world_base[:3, 3])
                T_a = pose_generating(t_c, v_c, R_APPROACH_M, [theta])[0]
                T_c = pose_generating(t_c, v_c, R_CUT_M, [theta])[0]
                goal = free_ik_farthest_from_limits(checker, T_a, seed=int(c), robot=robot)
                if goal is None:
                    continue
                made += 1
                cfg = RRTCConfig(timeout_s=timeout, seed=int(c))
                if not rows and made == 1:
                    # load both planners' compiled code before the first timed problem
                    plan_rrtc(checker, Q_READY_RAD, goal[None], config=cfg)
                    plan_ompl_rrtc(checker, Q_READY_RAD, goal[None], config=cfg)
                vec = plan_rrtc(checker, Q_READY_RAD, goal[None], config=cfg)
                omp = plan_ompl_rrtc(checker, Q_READY_RAD, goal[None], config=cfg)
                omd = plan_ompl_rrtc(checker, Q_READY_RAD, goal[None], config=cfg, direct_first=True)
                first = {"vec_s_first": vec.planning_time_s, "ompl_s_first": omp.planning_time_s,
                         "ompl_direct_s_first": omd.planning_time_s}
                times = {"vec_s": [vec.planning_time_s], "ompl_s": [omp.planning_time_s],
                         "ompl_direct_s": [omd.planning_time_s]}
                if vec.solved and omp.solved and omd.solved:
                    # the first round runs on cold caches (the checker's grid was just built, IK ran in
                    # between) and in a fixed order; further rounds, interleaved, time each planner warm
                    for _ in range(args.repeats - 1):
                        times["vec_s"].append(plan_rrtc(checker, Q_READY_RAD, goal[None], config=cfg).planning_time_s)
                        times["ompl_s"].append(plan_ompl_rrtc(checker, Q_READY_RAD, goal[None],
                                                              config=cfg).planning_time_s)
                        times["ompl_direct_s"].append(plan_ompl_rrtc(checker, Q_READY_RAD, goal[None], config=cfg,
                                                                     direct_first=True).planning_time_s)
                pbs_status, converge = None, float("nan")
                if vec.solved:
                    traj = time_parameterize(vec.path_rad, robot.qd_max_rad_s, QDD_MAX_RAD_S2, dt_s=0.01,
                                             speed_fraction=0.5)
                    target = set(np.flatnonzero(world.cut_branch(t_c)).tolist())
                    with Scene(world, T_world_base) as scene:
                        ex = execute(scene, traj, T_c, t_c, target_capsules=target)
                    pbs_status, converge = ex.status.value, ex.converge_time_s
                rows.append({"tree": name, "base": b, "cut": int(c), "direct": vec.iterations == 0, "vec_solved": vec.solved,
                             "vec_iter": vec.iterations, "ompl_solved": omp.solved, "ompl_vertices": omp.iterations,
                             "ompl_direct_solved": omd.solved, "pbs": pbs_status, "pbs_converge_s": converge,
                             **first, **{k: statistics.median(v) for k, v in times.items()}})
            console.print(f"{name} base {b}: {made} problems")

    def rate(key, limit):
        # one try per problem: the first round's
        return float(np.mean([r[key + "_solved"] and r[key + "_s_first"] <= limit for r in rows])) if rows else float("nan")

    vec_t = [r["vec_s"] for r in rows if r["vec_solved"]]
    omp_t = [r["ompl_s"] for r in rows if r["ompl_solved"]]
    omd_t = [r["ompl_direct_s"] for r in rows if r["ompl_direct_solved"]]
    vec_first = [r["vec_s_first"] for r in rows if r["vec_solved"]]
    omp_first = [r["ompl_s_first"] for r in rows if r["ompl_solved"]]
    both = [(r["vec_s"], r["ompl_s"]) for r in rows if r["vec_solved"] and r["ompl_solved"]]
    pbs = [r["pbs"] for r in rows if r["pbs"] is not None]
    breakdown = collections.Counter(pbs)
    conv = [r["pbs_converge_s"] for r in rows if r["pbs"] == "success"]
    result = {
        "problems": len(rows),
        "solve_rate_vec": round(rate("vec", timeout), 3),
        "solve_rate_ompl": round(rate("ompl", timeout), 3),
        "solve_rate_vec_1s": round(rate("vec", 1.0), 3),
        "solve_rate_ompl_1s": round(rate("ompl", 1.0), 3),
        "median_ms_vec": round(statistics.median(vec_t) * 1e3, 3) if vec_t else None,
        "median_ms_ompl": round(statistics.median(omp_t) * 1e3, 3) if omp_t else None,
        "p95_ms_vec": round(float(np.percentile(vec_t, 95)) * 1e3, 3) if vec_t else None,
        "p95_ms_ompl": round(float(np.percentile(omp_t, 95)) * 1e3, 3) if omp_t else None,
        "speedup_median": round(statistics.median(omp_t) / statistics.median(vec_t), 2) if vec_t and omp_t else None,
        "speedup_per_problem_median": round(statistics.median([o / v for v, o in both]), 2) if both else None,
        "solve_rate_ompl_direct_first": round(rate("ompl_direct", timeout), 3),
        "median_ms_ompl_direct_first": round(statistics.median(omd_t) * 1e3, 3) if omd_t else None,
        "speedup_median_direct_first": round(statistics.median(omd_t) / statistics.median(vec_t), 2)
        if vec_t and omd_t else None,
        "median_ms_vec_first_round": round(statistics.median(vec_first) * 1e3, 3) if vec_first else None,
        "median_ms_ompl_first_round": round(statistics.median(omp_first) * 1e3, 3) if omp_first else None,
        "speedup_median_first_round": round(statistics.median(omp_first) / statistics.median(vec_first), 2)
        if vec_first and omp_first else None,
        "repeats": args.repeats,
        "share_direct": round(float(np.mean([r["direct"] for r in rows])), 3) if rows else None,
        "median_ms_vec_searched": round(statistics.median([r["vec_s"] for r in rows if r["vec_solved"] and not r["direct"]]) * 1e3, 3)
        if any(r["vec_solved"] and not r["direct"] for r in rows) else None,
        "median_ms_ompl_searched": round(statistics.median([r["ompl_s"] for r in rows if r["ompl_solved"] and not r["direct"]]) * 1e3, 3)
        if any(r["ompl_solved"] and not r["direct"] for r in rows) else None,
        "median_ms_ompl_direct_first_searched": round(statistics.median(
            [r["ompl_direct_s"] for r in rows if r["ompl_direct_solved"] and not r["direct"]]) * 1e3, 3)
        if any(r["ompl_direct_solved"] and not r["direct"] for r in rows) else None,
        "median_iterations_vec": int(statistics.median([r["vec_iter"] for r in rows])) if rows else None,
        "median_tree_vertices_ompl": int(statistics.median([r["ompl_vertices"] for r in rows])) if rows else None,
        "pbs_success_rate": round(breakdown["success"] / len(pbs), 3) if pbs else None,
        "pbs_failures": {k: v for k, v in breakdown.items() if k != "success"},
        "pbs_median_converge_s": round(statistics.median(conv), 2) if conv else None,
        "timeout_s": timeout,
        "machine": machine(),
        "quick": args.quick,
    }
    table = Table(title="Planning: vectorized RRT-Connect vs OMPL RRT-Connect (same checker), and PBS")
    table.add_column("measure")
    table.add_column("value", justify="right")
    for key, value in result.items():
        if key != "machine":
            table.add_row(key, str(value))
    Console(width=200).print(table)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
