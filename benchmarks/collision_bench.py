"""Collision-checking benchmark: the sphere checker against PyBullet on real orchard tree models.

Each cylinder model in ``qsm_models/`` (CearLab, real trees) stands at the origin; the robot takes
the 8 base poses of DESIGN.md in front of it. For every (tree, base) the same random
configurations (uniform within the joint limits) go through both engines, each warm (one pass
first) and timed as the median of several repeats on one core, each by its quickest path to the
same boolean: our checker's batched call, and PyBullet's per-configuration loop of one joint-state
call, ``performCollisionDetection`` and ``getContactPoints`` on the real collision meshes (the tree
as convex round cones; ``Scene.any_contact_batch``). ``ratio_to_pybullet`` is the median of their
time ratios. The checks of correctness use PyBullet's confirmed contacts (``Scene.contacts``,
which re-queries each pair against stale manifolds), timed apart as
``ratio_to_pybullet_confirmed``. Motions: from a valid configuration towards a random one, at most
1 rad long (clipped to the joint limits), checked at 32 states per radian; ``states_per_edge`` is
the measured mean of the states a full check of a motion visits, and ``us_per_state_free_motions``
the time per state over the motions found free (every state tested, no early exit).

Reported: microseconds per configuration check and per motion, the ratios, PyBullet collisions our
checker misses (must be zero) and how conservative it is (the share of our collisions that PyBullet
finds free).

Usage::

    python benchmarks/collision_bench.py [--quick] --data ../shared/data
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._common import machine  # noqa: E402


def _median_us(fn, n_items: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) / n_items * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="the shared data folder (holds qsm_models/)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from prune_data.dataset_io import read_cylinders
    from prune_eval.collision import SIMD_LEVEL, CollisionChecker, World, cpu_builds, load_build
    from prune_eval.poses import BasePoseConfig, base_poses

    # the poses these figures were measured at: 0.35 m off the model's box (the evaluator's own
    # step back from 0.10 m until the ready pose is clear; docs/evaluation.md, "Base poses")
    LAYOUT = BasePoseConfig(standoff_m=0.35)
    from prune_eval.robot import fk_batch, load_robot
    from prune_eval.scene import Scene

    models = sorted((args.data / "qsm_models").glob("*.txt"))
    if not models:
        sys.exit(f"no cylinder models in {args.data / 'qsm_models'}")
    if args.quick:
        models = [m for m in models if m.stem == "Apple_11_10_13"] or models[:1]
    n_cfg = 2000 if args.quick else 20000
    n_pb = 300 if args.quick else 1500
    n_edges = 300 if args.quick else 2000
    repeats = 3 if args.quick else 7
    bases_used = (0, 5) if args.quick else tuple(range(8))
    robot = load_robot()
    rng = np.random.default_rng(args.seed)
    rows, us_cfg, us_edge, us_fk, ratios, ratios_confirmed, states_all, us_state_free = [], [], [], [], [], [], [], []
    # every build of the checker this CPU runs, timed on the same configurations and motions in
    # this process (the checker's compiled view rebuilt with each)
    builds = {name: load_build(name) for name in cpu_builds()}
    by_build: dict[str, dict[str, list[float]]] = {name: {"cfg": [], "edge": []} for name in builds}
    missed = ours_hits = pb_hits = conservative = 0
    console = Console(stderr=True)
    for path in models:
        start, axis, radius, _ = read_cylinders(path)
        world = World.from_cylinders(start, axis, radius)
        lo, hi = world.aabb_m
        for b in bases_used:
            T_world_base = base_poses(lo, hi, LAYOUT)[b]
            checker = CollisionChecker(world, T_world_base)
            q = robot.sample(n_cfg, rng)
            checker.valid(q[:2])
            valid = checker.valid(q)
            t_cfg = _median_us(lambda: checker.valid(q), n_cfg, repeats)
            base34 = np.ascontiguousarray(T_world_base[:3])
            t_fk = _median_us(lambda: fk_batch(q, base34, robot.step_origin, robot.step_joint), n_cfg, repeats)
            q_from = q[valid][:n_edges]
            if len(q_from) == 0:  # a base pose where no sampled configuration is free: no motions to time
                console.print(f"{path.stem} base {b}: no free configuration among {n_cfg:,}; motions skipped")
                q_from = q[:1]
            q_dir = robot.sample(len(q_from), rng) - q_from
            q_to = q_from + q_dir / np.linalg.norm(q_dir, axis=1, keepdims=True)
            q_to = np.clip(q_to, robot.q_lower_rad, robot.q_upper_rad)
            t_edge = _median_us(lambda: checker.valid_motions(q_from, q_to), len(q_from), repeats)
            for name, build in builds.items():
                checker.use_build(build)
                by_build[name]["cfg"].append(_median_us(lambda: checker.valid(q), n_cfg, repeats))
                by_build[name]["edge"].append(_median_us(lambda: checker.valid_motions(q_from, q_to), len(q_from), repeats))
            checker.use_build(builds[SIMD_LEVEL])
            edge_ok = checker.valid_motions(q_from, q_to)
            states = np.ceil(np.linalg.norm(q_to - q_from, axis=1) * checker.states_per_rad)
            free_from, free_to = q_from[edge_ok], q_to[edge_ok]
            t_free = _median_us(lambda: checker.valid_motions(free_from, free_to), max(len(free_from), 1), repeats)
            states_all.append(float(states.mean()))
            us_state_free.append(t_free / max(float(states[edge_ok].mean()), 1.0) if edge_ok.any() else np.nan)
            sub = q[:n_pb]
            t_ours_sub = _median_us(lambda: checker.valid(sub), len(sub), repeats)
            with Scene(world, T_world_base) as scene:
                scene.any_contact_batch(sub[:20])  # warm
                t_pb = _median_us(lambda: scene.any_contact_batch(sub), len(sub), max(repeats // 2, 1))
                t0 = time.perf_counter()
                pb_coll = scene.in_collision_batch(sub)
                t_pb_confirmed = (time.perf_counter() - t0) / len(sub) * 1e6
            ours_coll = ~valid[:n_pb]
            m = int((pb_coll & ~ours_coll).sum())
            missed += m
            ours_hits += int(ours_coll.sum())
            pb_hits += int(pb_coll.sum())
            conservative += int((ours_coll & ~pb_coll).sum())
            us_cfg.append(t_cfg)
            us_edge.append(t_edge)
            us_fk.append(t_fk)
            ratios.append(t_pb / t_ours_sub)
            ratios_confirmed.append(t_pb_confirmed / t_ours_sub)
            rows.append((path.stem, b, len(world.capsules), t_cfg, t_fk, t_edge, float(edge_ok.mean()), t_pb,
                         t_pb / t_ours_sub, float(pb_coll.mean()), float(ours_coll.mean()), m))
            console.print(f"{path.stem} base {b}: {t_cfg:.2f} us/config, pybullet {t_pb:.0f} us, missed {m}")

    table = Table(title="Collision checking: sphere checker vs PyBullet (same configurations, warm, one core, "
                        "each engine's quickest path)")
    for col in ("tree", "base", "capsules", "us/config", "us FK only", "us/motion (<= 1 rad)", "motions free",
                "PyBullet us", "ratio", "PyBullet hit", "ours hit", "missed"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(r[0], str(r[1]), str(r[2]), f"{r[3]:.2f}", f"{r[4]:.2f}", f"{r[5]:.1f}", f"{r[6]:.2f}",
                      f"{r[7]:.0f}", f"{r[8]:.0f}", f"{r[9]:.3f}", f"{r[10]:.3f}", str(r[11]))
    Console(width=200).print(table)
    result = {
        "us_per_config": round(statistics.median(us_cfg), 3),
        "us_per_config_fk_only": round(statistics.median(us_fk), 3),
        "us_per_edge": round(statistics.median(us_edge), 2),
        "states_per_edge": round(statistics.median(states_all), 1),
        "us_per_state_free_motions": round(float(np.nanmedian(us_state_free)), 3),
        "simd_build": SIMD_LEVEL,
        **{f"us_per_config_{name}_build": round(statistics.median(t["cfg"]), 3) for name, t in by_build.items()},
        **{f"us_per_edge_{name}_build": round(statistics.median(t["edge"]), 2) for name, t in by_build.items()},
        **{f"ratio_baseline_to_{name}_build": round(statistics.median(np.divide(by_build["baseline"]["cfg"], t["cfg"])), 2)
           for name, t in by_build.items() if name != "baseline"},
        "ratio_to_pybullet": round(statistics.median(ratios), 1),
        "ratio_to_pybullet_confirmed": round(statistics.median(ratios_confirmed), 1),
        "pybullet_collisions_missed": missed,
        "pybullet_collisions": pb_hits,
        "conservative_share": round(conservative / max(ours_hits, 1), 3),
        "trees": len(models),
        "bases": len(bases_used),
        "machine": machine(),
        "quick": args.quick,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
