"""One API for every IK solver: ``solve(T_base_tcp, n) -> IKResult``.

Takes a TCP pose in the robot's base frame and how many solutions are wanted; gives joint
configurations with their position and angle errors. ``FlowSolver`` draws from our IKFlow and
refines the draws as IKFlow's own code does (a few batched damped-least-squares steps, then keep
the solutions within 1 mm and 0.5 degrees and inside the joint limits, dropping near duplicates).
``TracIKSolver`` calls TRAC-IK (pytracik) once per solution from seeded random starts.
``DLSSolver`` runs damped least squares from seeded random starts: the same solutions on every
run, where TRAC-IK's two solvers race each other.

Usage::

    solver = FlowSolver(load_flow())
    res = solver.solve(T_base_tcp, 1000, seed=0)   # res.q_rad (K, 7), K <= 1000
    res = TracIKSolver().solve(T_base_tcp, 1, seed=3)
    res = DLSSolver().solve(T_base_tcp, 16, seed=3)   # up to 16, the same on every run
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prune_data.geometry import check_shape
from prune_eval.errors import PruneEvalError
from prune_eval.ik.flow import Precision
from prune_eval.robot import URDF_PATH, Robot, load_robot

POSITION_TOLERANCE_M = 1e-3
ANGLE_TOLERANCE_RAD = np.deg2rad(0.5)
DUPLICATE_RAD = 0.01
# Refinement stops at a tenth of the tolerances, not at them: a solution stopped at the tolerance
# is left up to 1 mm off, and such half-converged draws also escape the duplicate test.
DONE_FRACTION = 0.1
DRAWS_PER_CALL = 2048


@dataclass(frozen=True)
class IKResult:
    """Solutions of one pose: ``q_rad`` (K, 7), ``position_error_m`` (K,), ``angle_error_rad`` (K,)."""

    q_rad: np.ndarray
    position_error_m: np.ndarray
    angle_error_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.q_rad)


def refine_dls(q: np.ndarray, T_target: np.ndarray, steps: int, damping: float, q_lo: np.ndarray, q_hi: np.ndarray,
               step_origin: np.ndarray, step_joint: np.ndarray, frozen: int = -1, done_m: float = 0.0,
               done_rad: float = 0.0, give_up_step: int = -1, give_up_m: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Damped least squares on each row of q (N, 7) towards its pose T_target (N, 4, 4), in place,
    each step projected onto the joint limits [q_lo, q_hi] (compiled: ``LIB.refine_dls``).

    Joint ``frozen`` (if >= 0) keeps its value: the reference set sweeps it. A row stops early once
    its error is below ``done_m`` and ``done_rad``, or when after ``give_up_step`` steps its
    position error is still above ``give_up_m`` (it would not converge in the steps left). ``q``
    must be a C-contiguous float64 array: it is written in place.

    Returns (N,) position errors (m) and (N,) angle errors (rad) after the last step.
    """
    from prune_eval.native import LIB

    try:
        return LIB.refine_dls(q, T_target, int(steps), float(damping), q_lo, q_hi, step_origin, step_joint, int(frozen),
                              float(done_m), float(done_rad), int(give_up_step), float(give_up_m))
    except ValueError as exc:
        raise PruneEvalError(str(exc)) from exc


def check_pose(T_base_tcp: np.ndarray) -> np.ndarray:
    T = np.asarray(T_base_tcp, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise PruneEvalError(f"an IK target must be a finite 4x4 pose, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise PruneEvalError("an IK target's rotation is not a rotation matrix")
    return T


def drop_duplicates(q: np.ndarray, tol_rad: float = DUPLICATE_RAD) -> np.ndarray:
    """Indices of rows of q that are not within ``tol_rad`` (on a grid of that size) of an earlier row."""
    if len(q) == 0:
        return np.zeros(0, dtype=np.int64)
    cells = np.ascontiguousarray(np.round(q / tol_rad).astype(np.int64))
    # each row's cell as one opaque value: a 1-D unique, 3 times faster than ``axis=0``
    rows = cells.view(np.dtype((np.void, cells.itemsize * cells.shape[1]))).ravel()
    _, first = np.unique(rows, return_index=True)
    return np.sort(first)


def refine_and_filter(q0: np.ndarray, T_base_tcp: np.ndarray, robot: Robot, *, steps: int = 4,
                      damping: float = 1e-3, give_up_step: int = -1, give_up_m: float = np.inf) -> IKResult:
    """Refine seeds (M, 7) towards one pose, keep those within the tolerances and limits, drop duplicates.

    A seed stops refining once within a tenth of the tolerances (the next step would only polish
    it), or after ``give_up_step`` steps still over ``give_up_m`` from the pose.
    """
    return refine_and_filter_poses(np.asarray(q0)[None], np.asarray(T_base_tcp)[None], robot, steps=steps,
                                   damping=damping, give_up_step=give_up_step, give_up_m=give_up_m)[0]


def refine_and_filter_poses(q0: np.ndarray, T_base_tcp: np.ndarray, robot: Robot, *, steps: int = 4,
                            damping: float = 1e-3, give_up_step: int = -1,
                            give_up_m: float = np.inf) -> list[IKResult]:
    """``refine_and_filter`` for P poses (P, 4, 4) at once, seeds (P, M, 7): one result per pose."""
    P, M = q0.shape[:2]
    check_shape(T_base_tcp, (P, 4, 4), "TCP poses")
    q = np.ascontiguousarray(q0, dtype=np.float64).reshape(P * M, -1).copy()
    targets = np.ascontiguousarray(np.repeat(T_base_tcp, M, axis=0), dtype=np.float64)
    pos, ang = refine_dls(q, targets, steps, damping, robot.q_lower_rad, robot.q_upper_rad,
                          robot.step_origin, robot.step_joint, -1, DONE_FRACTION * POSITION_TOLERANCE_M,
                          DONE_FRACTION * ANGLE_TOLERANCE_RAD, give_up_step, give_up_m)
    ok = (pos < POSITION_TOLERANCE_M) & (ang < ANGLE_TOLERANCE_RAD) & robot.within_limits(q)
    out = []
    for k in range(P):
        rows = np.flatnonzero(ok[k * M:(k + 1) * M]) + k * M
        keep = rows[drop_duplicates(q[rows])]
        out.append(IKResult(q[keep], pos[keep], ang[keep]))
    return out


class FlowSolver:
    """IKFlow draws plus refinement.

    Parameters
    ----------
    flow : prune_eval.ik.flow.IKFlow
    oversample : float
        Draws per wanted solution (some draws fail the tolerances). 2.0 rather than 1.3: coverage
        0.92 against 0.87 of the reference set for 9 % more time per solution (docs/ik.md).
    refine_steps : int
        Damped-least-squares steps on each draw.
    damping : float
        The steps' damping lambda (lambda^2 is added to J J^T); 1e-2 lets more far-off draws
        converge than 1e-3 (measured in docs/ik.md).
    latent_std : float
        Scale of the latent draws (< 1: more accurate, less diverse).
    give_up_step, give_up_m : int, float
        A draw still more than ``give_up_m`` (m) from the pose after ``give_up_step`` steps is
        dropped: of the shipped flow's draws, 18 % are, and 0.04 % of the solutions are lost with
        them (docs/ik.md).
    precision : prune_eval.ik.flow.Precision
        The flow's arithmetic; ``AUTO`` samples in bfloat16 where the CPU has it natively.
    """

    def __init__(self, flow, *, oversample: float = 2.0, refine_steps: int = 6, damping: float = 1e-2,
                 latent_std: float = 1.0, give_up_step: int = 3, give_up_m: float = 0.4,
                 precision: Precision = Precision.AUTO) -> None:
        self.flow = flow
        self.robot = flow.robot
        self.oversample = oversample
        self.refine_steps = refine_steps
        self.damping = damping
        self.latent_std = latent_std
        self.give_up_step = give_up_step
        self.give_up_m = give_up_m
        self.precision = precision

    def solve(self, T_base_tcp: np.ndarray, n: int, *, seed: int = 0) -> IKResult:
        return self.solve_poses(np.asarray(T_base_tcp)[None], n, seed=seed)[0]

    def solve_poses(self, T_base_tcp: np.ndarray, n: int, *, seed: int = 0) -> list[IKResult]:
        """``solve`` for P poses (P, 4, 4): the flow samples about ``DRAWS_PER_CALL`` draws a call.

        Several poses share a call because a call of a few hundred draws is dominated by fixed
        costs (16 poses × 512 draws: 165 ms in calls of 4 poses, 224 ms one pose a call). The
        k-th call of poses is seeded ``seed + k``, so one pose alone gets the draws of ``solve``.
        """
        T = np.asarray(T_base_tcp, dtype=np.float64)
        if T.ndim != 3 or T.shape[1:] != (4, 4):
            raise PruneEvalError(f"IK targets must be (P, 4, 4) poses (a 4x4 each), got shape {T.shape}")
        if len(T) == 0:
            return []
        T = np.stack([check_pose(t) for t in T])
        m = max(int(np.ceil(n * self.oversample)), 1)
        per_call = max(DRAWS_PER_CALL // m, 1)
        draws = np.concatenate([self.flow.sample(T[c:c + per_call], m, seed=seed + c // per_call,
                                                 latent_std=self.latent_std, precision=self.precision)
                                for c in range(0, len(T), per_call)])
        results = refine_and_filter_poses(draws, T, self.robot, steps=self.refine_steps, damping=self.damping,
                                          give_up_step=self.give_up_step, give_up_m=self.give_up_m)
        return [IKResult(r.q_rad[:n], r.position_error_m[:n], r.angle_error_rad[:n]) for r in results]

    def raw(self, T_base_tcp: np.ndarray, n: int, *, seed: int = 0) -> IKResult:
        """Unrefined draws with their errors (to measure the flow itself)."""
        T = check_pose(T_base_tcp)
        q = self.flow.sample(T, n, seed=seed, latent_std=self.latent_std, precision=self.precision)
        targets = np.ascontiguousarray(np.broadcast_to(T, (n, 4, 4)))
        pos, ang = refine_dls(q.copy(), targets, 0, 0.0, self.robot.q_lower_rad, self.robot.q_upper_rad,
                              self.robot.step_origin, self.robot.step_joint)
        return IKResult(q, pos, ang)


class DLSSolver:
    """Damped least squares from n seeded random starts, refined and filtered as ``FlowSolver``'s draws.

    A solution depends only on the pose and the seed, not on the machine's load: for benchmark
    problems and figures that must come out the same on every run.

    Parameters
    ----------
    steps : int
        Damped-least-squares steps at most; a start stops once within a tenth of the tolerances.
    damping : float
        The steps' damping lambda.
    """

    def __init__(self, *, steps: int = 200, damping: float = 1e-3, robot: Robot | None = None) -> None:
        self.robot = robot or load_robot()
        self.steps = steps
        self.damping = damping

    def solve(self, T_base_tcp: np.ndarray, n: int, *, seed: int = 0) -> IKResult:
        """Up to n distinct solutions, in the order of their random starts."""
        T = check_pose(T_base_tcp)
        starts = self.robot.sample(n, np.random.default_rng(seed))
        return refine_and_filter(starts, T, self.robot, steps=self.steps, damping=self.damping)


def free_ik_farthest_from_limits(checker, T_world_tcp: np.ndarray, *, n_starts: int = 64, seed: int = 0,
                                 robot: Robot | None = None) -> np.ndarray | None:
    """Of a pose's ``DLSSolver`` solutions, the collision-free one farthest from the joint limits.

    Damped least squares slides along the limits it is projected onto, so its first solution is
    often at one; the one with the most room is a goal that is not the solver's artefact.

    Parameters
    ----------
    checker : prune_eval.collision.CollisionChecker
        Its ``T_world_base`` places the robot; its ``valid`` tells the free solutions.
    T_world_tcp : (4, 4) array
        The pose, in the world frame.

    Returns
    -------
    (7,) array (rad), or None when no solution from the ``n_starts`` starts is free.
    """
    solver = DLSSolver(robot=robot)
    q = solver.solve(np.linalg.inv(checker.T_world_base) @ T_world_tcp, n_starts, seed=seed).q_rad
    q = q[checker.valid(q)] if len(q) else q
    return q[np.argmax(solver.robot.limit_margin_rad(q))] if len(q) else None


def _kdl_urdf() -> str:
    """The URDF without the root link's inertia, which KDL cannot use (and warns about)."""
    import re

    text = URDF_PATH.read_text()
    return re.sub(r'(<link name="panda_link0">\s*)<inertial>.*?</inertial>', r"\1", text, count=1, flags=re.S)


class TracIKSolver:
    """TRAC-IK on the same URDF and TCP: one solution per call from a seeded random start.

    Parameters
    ----------
    timeout_s : float
        Per call (TRAC-IK's own default is 5 ms).
    """

    def __init__(self, *, timeout_s: float = 0.005, epsilon: float = 1e-5, robot: Robot | None = None) -> None:
        import pytracik

        self.robot = robot or load_robot()
        self._pt = pytracik
        self._solver = pytracik.TRAC_IK("panda_link0", "pruner_tcp", _kdl_urdf(), timeout_s, epsilon,
                                        pytracik.SolveType.Speed)

    def solve_one(self, T_base_tcp: np.ndarray, q_seed: np.ndarray) -> np.ndarray | None:
        from scipy.spatial.transform import Rotation

        qx, qy, qz, qw = Rotation.from_matrix(T_base_tcp[:3, :3]).as_quat()
        p = T_base_tcp[:3, 3]
        r = self._pt.ik(self._solver, np.asarray(q_seed, dtype=np.float64), p[0], p[1], p[2], qx, qy, qz, qw)
        return np.asarray(r[1:]) if r[0] >= 0 else None

    def solve(self, T_base_tcp: np.ndarray, n: int, *, seed: int = 0) -> IKResult:
        T = check_pose(T_base_tcp)
        rng = np.random.default_rng(seed)
        found = [q for q in (self.solve_one(T, s) for s in self.robot.sample(n, rng)) if q is not None]
        q = np.array(found).reshape(-1, self.robot.dof)
        targets = np.ascontiguousarray(np.broadcast_to(T, (len(q), 4, 4)))
        pos, ang = refine_dls(q.copy(), targets, 0, 0.0, self.robot.q_lower_rad, self.robot.q_upper_rad,
                              self.robot.step_origin, self.robot.step_joint)
        return IKResult(q, pos, ang)
