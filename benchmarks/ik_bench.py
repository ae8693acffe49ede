"""Inverse-kinematics benchmark: our IKFlow (raw and refined) and TRAC-IK, accuracy, speed, diversity.

Poses: the TCP poses of configurations drawn uniformly within the joint limits (so every pose is
reachable). Reported: the raw flow's position and angle error over all its draws, mean (IKFlow
reports about 7.5 mm and 1.6 degrees on the Panda with its own, larger network) and median
(``raw_*_median``), the share of poses that get at least
100 refined solutions when 1,000 are asked for, the time for 1,000 refined solutions on one core
(and, timed on the same poses in turn, the same solver with the flow in float32, whose sampling
and refinement are also timed apart: ``ms_sampling_float32``, ``ms_refine_and_filter``),
TRAC-IK's solve rate and time per call (its README: 99.7 % and 0.38 ms on the Panda), the
analytic solver (frankik's closed form over a q7 sweep, ``prune_eval.ik.analytic``) asked for
1,000 solutions of the same poses, in turn with the two flows (``ms_per_1000_solutions_analytic``), and on a subset of poses
the coverage of two reference sets: the numerical q7 sweep of ``prune_eval.ik.reference``
(``coverage``) and the exact one, the analytic sweep at 0.25 degrees of q7 (``coverage_*_of_exact``),
by IKFlow's solutions, the analytic solver's, and TRAC-IK calls from random seeds given the
flow's wall time.

Usage::

    python benchmarks/ik_bench.py [--quick] [--weights FILE]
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

COVER_WITHIN_RAD = 0.1


def main() -> None:
    from prune_eval.ik.flow import Precision

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--weights", type=Path, default=None, help="flow weights (the shipped ones by default)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--oversample", type=float, default=None, help="draws per wanted solution (FlowSolver's default)")
    ap.add_argument("--refine-steps", type=int, default=None, help="DLS steps per draw (FlowSolver's default)")
    ap.add_argument("--latent-std", type=float, default=None, help="latent scale (FlowSolver's default)")
    ap.add_argument("--damping", type=float, default=None, help="DLS damping (FlowSolver's default)")
    ap.add_argument("--precision", choices=[p.value for p in Precision], default=None,
                    help="the flow's arithmetic (FlowSolver's default: auto)")
    args = ap.parse_args()

    import torch

    from prune_eval.ik.analytic import AnalyticSolver
    from prune_eval.ik.flow import WEIGHTS_PATH, load_flow, native_bfloat16
    from prune_eval.ik.reference import coverage, reference_set
    from prune_eval.ik.solvers import FlowSolver, TracIKSolver, refine_and_filter_poses
    from prune_eval.robot import load_robot

    torch.set_num_threads(1)
    robot = load_robot()
    flow = load_flow(args.weights or WEIGHTS_PATH)
    tuning = {k: v for k, v in (("oversample", args.oversample), ("refine_steps", args.refine_steps),
                                 ("latent_std", args.latent_std), ("damping", args.damping),
                                 ("precision", args.precision and Precision(args.precision))) if v is not None}
    solver = FlowSolver(flow, **tuning)
    tracik = TracIKSolver()
    analytic = AnalyticSolver(robot)
    rng = np.random.default_rng(args.seed)
    n_poses = 100 if args.quick else 1000
    n_cover = 10 if args.quick else 50
    q_true = robot.sample(n_poses, rng)
    poses = robot.tcp_pose(q_true)
    console = Console(stderr=True)

    # every draw's error, pooled over the poses: the mean (IKFlow's published figure) and the median
    # (the flow's errors are heavy-tailed, so the two differ)
    raw_pos, raw_ang = [], []
    for k in range(n_poses):
        raw = solver.raw(poses[k], 100, seed=k)
        raw_pos.append(raw.position_error_m)
        raw_ang.append(raw.angle_error_rad)
    raw_pos, raw_ang = np.concatenate(raw_pos), np.concatenate(raw_ang)
    # the same solver in float32, timed on the same poses in turn, as the in-run yardstick of
    # what reduced precision gains
    solver32 = FlowSolver(flow, **{**tuning, "precision": Precision.FLOAT32})
    solver.solve(poses[0], 1000, seed=0)
    solver32.solve(poses[0], 1000, seed=0)
    analytic.solve(poses[0], 1000)
    counts, ms, counts32, ms32, an_counts, an_ms = [], [], [], [], [], []
    for k in range(n_poses):  # the three solvers in turn on each pose: they share the machine's load
        for s, c, m in ((solver, counts, ms), (solver32, counts32, ms32), (analytic, an_counts, an_ms)):
            t0 = time.perf_counter()
            res = s.solve(poses[k], 1000, seed=k)
            dt = time.perf_counter() - t0
            c.append(len(res))
            if len(res):
                m.append(dt * 1e3 * 1000 / len(res))
    console.print(f"flow: {np.mean(np.array(counts) >= 100):.3f} of poses get 100 solutions")

    # where the float32 solver's time goes: the flow's sampling of its draws, then their refinement
    # and filtering, timed apart on the coverage poses
    draws = int(np.ceil(1000 * solver32.oversample))
    sample_ms, refine_ms = [], []
    for k in range(n_cover):
        t0 = time.perf_counter()
        q = flow.sample(poses[k:k + 1], draws, seed=k, latent_std=solver32.latent_std, precision=Precision.FLOAT32)
        t1 = time.perf_counter()
        refine_and_filter_poses(q, poses[k:k + 1], robot, steps=solver32.refine_steps, damping=solver32.damping,
                                give_up_step=solver32.give_up_step, give_up_m=solver32.give_up_m)
        sample_ms.append((t1 - t0) * 1e3)
        refine_ms.append((time.perf_counter() - t1) * 1e3)

    tr_ok, tr_ms = 0, []
    for k in range(n_poses):
        seed_q = robot.sample(1, rng)[0]
        t0 = time.perf_counter()
        sol = tracik.solve_one(poses[k], seed_q)
        tr_ms.append((time.perf_counter() - t0) * 1e3)
        tr_ok += sol is not None

    cov_flow, cov_tr, ref_sizes, flow_ms_cover = [], [], [], []
    exact_flow, exact_analytic = [], []
    for k in range(n_cover):
        ref = reference_set(poses[k], seed=k)
        if len(ref) == 0:
            continue
        exact = analytic.reference_set(poses[k])
        t0 = time.perf_counter()
        res = solver.solve(poses[k], 1000, seed=k)
        budget = time.perf_counter() - t0
        flow_ms_cover.append(budget * 1e3)
        found, t0 = [], time.perf_counter()
        while time.perf_counter() - t0 < budget:
            sol = tracik.solve_one(poses[k], robot.sample(1, rng)[0])
            if sol is not None:
                found.append(sol)
        ref_sizes.append(len(ref))
        cov_flow.append(coverage(ref, res.q_rad, within_rad=COVER_WITHIN_RAD))
        cov_tr.append(coverage(ref, np.array(found).reshape(-1, 7), within_rad=COVER_WITHIN_RAD))
        if len(exact):
            exact_flow.append(coverage(exact, res.q_rad, within_rad=COVER_WITHIN_RAD))
            exact_analytic.append(coverage(exact, analytic.solve(poses[k], 1000, seed=k).q_rad,
                                           within_rad=COVER_WITHIN_RAD))
        console.print(f"pose {k}: reference {len(ref)}, flow {len(res)} cover {cov_flow[-1]:.2f}, "
                      f"TRAC-IK {len(found)} cover {cov_tr[-1]:.2f}")

    result = {
        "raw_position_error_mm": round(float(np.mean(raw_pos)) * 1e3, 2),
        "raw_angle_error_deg": round(float(np.rad2deg(np.mean(raw_ang))), 2),
        "raw_position_error_mm_median": round(float(np.median(raw_pos)) * 1e3, 2),
        "raw_angle_error_deg_median": round(float(np.rad2deg(np.median(raw_ang))), 2),
        "share_poses_100_solutions": round(float(np.mean(np.array(counts) >= 100)), 3),
        "median_refined_solutions_of_1000": int(np.median(counts)),
        "ms_per_1000_solutions": round(statistics.median(ms), 1) if ms else None,
        "ms_per_1000_solutions_float32": round(statistics.median(ms32), 1) if ms32 else None,
        "median_refined_solutions_of_1000_float32": int(np.median(counts32)),
        "ms_sampling_float32": round(statistics.median(sample_ms), 1),
        "ms_refine_and_filter": round(statistics.median(refine_ms), 1),
        "draws_per_1000_solutions": draws,
        "precision": solver.precision.value,
        "native_bfloat16": native_bfloat16(),
        "coverage": round(float(np.mean(cov_flow)), 3),
        "coverage_tracik_equal_time": round(float(np.mean(cov_tr)), 3),
        "coverage_within_rad": COVER_WITHIN_RAD,
        "ms_per_1000_solutions_analytic": round(statistics.median(an_ms), 1) if an_ms else None,
        "median_solutions_of_1000_analytic": int(np.median(an_counts)),
        "coverage_flow_of_exact": round(float(np.mean(exact_flow)), 3),
        "coverage_analytic_of_exact": round(float(np.mean(exact_analytic)), 3),
        "tracik_solve_rate": round(tr_ok / n_poses, 3),
        "tracik_ms": round(statistics.median(tr_ms), 3),
        "poses": n_poses,
        "coverage_poses": len(cov_flow),
        "solver": {"oversample": solver.oversample, "refine_steps": solver.refine_steps, "latent_std": solver.latent_std,
                   "damping": solver.damping, "give_up_step": solver.give_up_step, "give_up_m": solver.give_up_m},
        "flow_card": flow.card,
        "machine": machine(),
        "quick": args.quick,
    }
    table = Table(title="IK: our IKFlow (refined), the analytic solver and TRAC-IK, one core")
    table.add_column("measure")
    table.add_column("value", justify="right")
    for key, value in result.items():
        if key not in ("flow_card", "machine"):
            table.add_row(key, str(value))
    Console(width=200).print(table)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
