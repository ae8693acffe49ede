"""Analytic IK of the Panda: every exact solution of a TCP pose, over its one-dimensional self-motion.

Takes a TCP pose ``T_base_tcp`` (4, 4, the pruner's TCP in ``panda_link0``'s frame); gives
configurations (K, 7). The Panda's redundancy is one joint: for a chosen q7, He and Liu's closed
form (frankik, on the registry) gives up to four solutions of the other six. The solver sweeps q7
over its range and keeps the solutions inside our model's joint limits, checked against our own
forward kinematics (position and angle errors are those of ``prune_eval.robot``).

Frames: frankik's ``ik`` takes the flange pose (``panda_link8``), while its ``fk`` returns the
Franka hand's frame (0.1034 m along the flange's z, turned -45 degrees about it); the pruner's TCP
is our own offset from the flange, taken from the URDF. So the target handed to frankik is
``T_base_tcp @ inv(T_flange_tcp)``. frankik also keeps to the real Panda's joint limits, which lie
inside our model's (the URDF's): a solution in the margin between them is not found.

Usage::

    solver = AnalyticSolver()
    res = solver.solve(T_base_tcp, 200)        # IKResult, exact to about 1e-10 m
    ref = solver.reference_set(T_base_tcp)      # a dense sweep: the exact reference set
"""

from __future__ import annotations

import numpy as np

from prune_eval.errors import PruneEvalError
from prune_eval.ik.solvers import (ANGLE_TOLERANCE_RAD, POSITION_TOLERANCE_M, IKResult, check_pose, drop_duplicates,
                                   refine_dls)
from prune_eval.robot import FRAME_NAMES, Q_READY_RAD, Robot, load_robot

SWEPT_JOINT = 6
REFERENCE_Q7_STEP_RAD = np.deg2rad(0.25)
"""The q7 step of the exact reference set (about 2,400 values over the range)."""


class AnalyticSolver:
    """Exact, diverse IK from frankik's closed form over a sweep of q7 (the ``eval`` extra).

    Parameters
    ----------
    robot : the shipped model by default; its flange-to-TCP offset and joint limits are used.
    """

    def __init__(self, robot: Robot | None = None) -> None:
        try:
            import frankik
        except ImportError as exc:  # pragma: no cover - the eval extra holds it
            raise PruneEvalError("the analytic IK needs frankik: pip install 'prune-toolchain[eval]'") from exc
        self._ik_full = frankik.ik_full
        self.robot = robot or load_robot()
        frames = self.robot.fk(Q_READY_RAD)[0]
        flange = FRAME_NAMES.index("panda_link8")
        # the TCP's offset from the flange is fixed (the pruner is rigid): read it at any configuration
        self.T_tcp_flange = np.linalg.inv(frames[-1]) @ frames[flange]

    def _exact(self, T: np.ndarray, q7: np.ndarray) -> IKResult:
        """frankik's solutions of pose ``T`` (checked) at each q7, inside our limits and within the
        tolerances by our forward kinematics (``refine_dls`` with no step: the toolchain's one pose error)."""
        target = T @ self.T_tcp_flange
        found = [self._ik_full(target, None, float(v)) for v in q7]
        q = np.vstack(found) if found else np.zeros((0, self.robot.dof))
        q = np.ascontiguousarray(q[np.isfinite(q).all(axis=1)])
        q = q[self.robot.within_limits(q)] if len(q) else q
        r = self.robot
        targets = np.ascontiguousarray(np.broadcast_to(T, (len(q), 4, 4)))
        pos, ang = refine_dls(q.copy(), targets, 0, 0.0, r.q_lower_rad, r.q_upper_rad, r.step_origin, r.step_joint)
        ok = (pos < POSITION_TOLERANCE_M) & (ang < ANGLE_TOLERANCE_RAD)
        return IKResult(q[ok], pos[ok], ang[ok])

    def solve(self, T_base_tcp: np.ndarray, n: int, *, seed: int = 0, q7_samples: int | None = None) -> IKResult:
        """Up to ``n`` exact solutions, spread over the self-motion.

        q7 takes ``q7_samples`` evenly spaced values (default: ``n`` / 2, each giving up to four
        solutions, about two inside the limits), shifted by a seeded fraction of a step so that
        two seeds give different sets; near duplicates (one cell of a 0.01 rad grid) are dropped.
        """
        if n <= 0:
            return IKResult(np.zeros((0, self.robot.dof)), np.zeros(0), np.zeros(0))
        lo, hi = self.robot.q_lower_rad[SWEPT_JOINT], self.robot.q_upper_rad[SWEPT_JOINT]
        k = max(int(q7_samples or np.ceil(n / 2)), 1)
        step = (hi - lo) / k
        q7 = lo + (np.arange(k) + np.random.default_rng(seed).uniform()) * step
        res = self._exact(check_pose(T_base_tcp), q7)
        keep = drop_duplicates(res.q_rad) if len(res) else np.zeros(0, np.int64)
        if len(keep) > n:  # evenly along the sweep, so the self-motion stays covered
            keep = keep[np.linspace(0, len(keep) - 1, n).round().astype(int)]
        return IKResult(res.q_rad[keep], res.position_error_m[keep], res.angle_error_rad[keep])

    def reference_set(self, T_base_tcp: np.ndarray, *, step_rad: float = REFERENCE_Q7_STEP_RAD) -> np.ndarray:
        """(R, 7) every solution on a q7 grid of ``step_rad``: the exact reference set of a pose."""
        lo, hi = self.robot.q_lower_rad[SWEPT_JOINT], self.robot.q_upper_rad[SWEPT_JOINT]
        return self._exact(check_pose(T_base_tcp), np.arange(lo, hi + 1e-12, step_rad)).q_rad
