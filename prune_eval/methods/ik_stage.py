"""IK stage: configurations of the arm for each goal pose (Algorithm 2, lines 3-5 of the paper).

Takes goal poses of the TCP in the base frame (K, 4, 4), the loaded ``Solvers`` and an
``IKConfig``; gives an ``IKSet``: every solution found (N, 7) with the pose each solves.
The flow (IKFlow's role in the paper) gives a diverse set per pose; TRAC-IK gives one solution,
from up to ``tracik_seeds`` random starts; the analytic solver (frankik's closed form over a q7
sweep) gives an exact diverse set.

Usage::

    solvers = Solvers.load()
    ik = solve(IKConfig(), solvers, T_base_goal, seed=7)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from prune_eval.errors import PruneEvalError
from prune_eval.methods.common import sub_seed


class IKMode(enum.Enum):
    FLOW = "ikflow"
    TRACIK = "tracik"
    ANALYTIC = "analytic"  # frankik's closed form over a q7 sweep (prune_eval.ik.analytic); no paper method uses it


@dataclass(frozen=True)
class IKConfig:
    """mode: the solver. ik_set: solutions per pose (the flow's, or the analytic solver's).
    tracik_seeds: TRAC-IK calls (random seeds) per pose until one solution is found."""

    mode: IKMode = IKMode.FLOW
    ik_set: int = 256
    tracik_seeds: int = 8

    def __post_init__(self) -> None:
        if self.ik_set < 1 or self.tracik_seeds < 1:
            raise PruneEvalError(f"ik.ik_set and ik.tracik_seeds must be at least 1, got {self.ik_set} and {self.tracik_seeds}")


@dataclass(frozen=True)
class IKSet:
    """Solutions ``q_rad`` (N, 7); ``pose_idx`` (N,) is the goal pose each one solves."""

    q_rad: np.ndarray
    pose_idx: np.ndarray


class Solvers:
    """The IK solvers a worker loads once: our flow (shipped weights), TRAC-IK and the analytic one."""

    def __init__(self, weights: str | None = None) -> None:
        from prune_eval.ik.solvers import TracIKSolver

        self.weights = weights
        self._flow = None
        self._analytic = None
        self.tracik = TracIKSolver(timeout_s=0.005)

    @property
    def flow(self):
        """The flow solver, loaded on first use (the TRAC-IK methods never need it)."""
        if self._flow is None:
            from prune_eval.ik.flow import WEIGHTS_PATH, load_flow
            from prune_eval.ik.solvers import FlowSolver

            self._flow = FlowSolver(load_flow(Path(self.weights) if self.weights else WEIGHTS_PATH))
        return self._flow

    @property
    def analytic(self):
        """The analytic solver, made on first use."""
        if self._analytic is None:
            from prune_eval.ik.analytic import AnalyticSolver

            self._analytic = AnalyticSolver()
        return self._analytic

    @classmethod
    @lru_cache(maxsize=2)
    def load(cls, weights: str | None = None) -> Solvers:
        return cls(weights)

    def prepare(self, config: IKConfig) -> None:
        """Load what ``config`` needs now: set-up, not planning (a trial's clock starts after it)."""
        if config.mode is IKMode.FLOW:
            self.flow  # noqa: B018 (the property loads it)


def solve(config: IKConfig, solvers: Solvers, T_base_goal: np.ndarray, seed: int) -> IKSet:
    """Every solution of the goal poses ``T_base_goal`` (K, 4, 4) the configured solver finds."""
    if config.mode is IKMode.FLOW:
        sets = solvers.flow.solve_poses(T_base_goal, config.ik_set, seed=seed)
    elif config.mode is IKMode.ANALYTIC:
        sets = [solvers.analytic.solve(T_base_goal[k], config.ik_set, seed=sub_seed(seed, k, 0))
                for k in range(len(T_base_goal))]
    else:
        sets = []
        for k in range(len(T_base_goal)):
            res = solvers.tracik.solve(T_base_goal[k], 1, seed=sub_seed(seed, k, 0))
            if len(res) == 0:
                res = solvers.tracik.solve(T_base_goal[k], config.tracik_seeds, seed=sub_seed(seed, k, 1))
                res = type(res)(res.q_rad[:1], res.position_error_m[:1], res.angle_error_rad[:1])
            sets.append(res)
    if not sets:
        return IKSet(np.zeros((0, 7)), np.zeros(0, np.int64))
    q = np.vstack([res.q_rad for res in sets])
    pose_idx = np.concatenate([np.full(len(res), k) for k, res in enumerate(sets)]).astype(np.int64)
    return IKSet(q, pose_idx)
