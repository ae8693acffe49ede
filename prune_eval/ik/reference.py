"""The full IK solution set of a pose, as a reference for measuring diversity.

Takes a TCP pose (base frame); gives configurations spread over its whole self-motion. The Panda's
redundancy is one-dimensional and He and Liu (2021) parametrize it by the last joint; this is the
numerical counterpart of their analytical solution: sweep q7 over its range on a fine grid and, for
each value, find every solution of the remaining six joints by damped least squares from many
starts (the previous grid value's solutions, continued, plus seeded random ones), keeping those
within 1 mm / 0.5 degrees and the joint limits.

Usage::

    ref = reference_set(T_base_tcp, step_rad=np.deg2rad(2))     # (R, 7)
    share = coverage(ref, q_solutions, within_rad=0.1)
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from prune_eval.ik.solvers import ANGLE_TOLERANCE_RAD, POSITION_TOLERANCE_M, drop_duplicates, refine_dls
from prune_eval.robot import Robot, load_robot

SWEPT_JOINT = 6


def reference_set(T_base_tcp: np.ndarray, *, step_rad: float = np.deg2rad(2.0), random_starts: int = 24,
                  steps: int = 40, seed: int = 0, robot: Robot | None = None) -> np.ndarray:
    """(R, 7) solutions of one pose over a q7 grid of ``step_rad``."""
    robot = robot or load_robot()
    rng = np.random.default_rng(seed)
    lo, hi = robot.q_lower_rad[SWEPT_JOINT], robot.q_upper_rad[SWEPT_JOINT]
    grid = np.arange(lo, hi + 1e-9, step_rad)
    found, previous = [], np.zeros((0, robot.dof))
    for q7 in grid:
        seeds = np.vstack([previous, robot.sample(random_starts, rng)])
        seeds[:, SWEPT_JOINT] = q7
        q = np.ascontiguousarray(seeds)
        targets = np.ascontiguousarray(np.broadcast_to(T_base_tcp, (len(q), 4, 4)))
        pos, ang = refine_dls(q, targets, steps, 1e-2, robot.q_lower_rad, robot.q_upper_rad,
                              robot.step_origin, robot.step_joint, SWEPT_JOINT)
        ok = (pos < POSITION_TOLERANCE_M) & (ang < ANGLE_TOLERANCE_RAD) & robot.within_limits(q)
        q = q[ok]
        q = q[drop_duplicates(q, 0.02)]
        found.append(q)
        previous = q
    return np.vstack(found) if found else np.zeros((0, robot.dof))


def coverage(reference_q: np.ndarray, solutions_q: np.ndarray, *, within_rad: float = 0.1) -> float:
    """Share of the reference set within ``within_rad`` (joint-space Euclidean) of some solution."""
    if len(reference_q) == 0:
        return float("nan")
    if len(solutions_q) == 0:
        return 0.0
    d, _ = cKDTree(solutions_q).query(reference_q, k=1)
    return float((d <= within_rad).mean())
