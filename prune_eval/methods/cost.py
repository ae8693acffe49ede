"""Cost stage: the cost L = H + J of every IK solution (Algorithm 2, lines 6-8 of the paper).

Takes a search's ``PoseSet``, its ``IKSet`` and the checker the goal configurations must pass;
gives ``Candidates``: each configuration with its pose, manipulability and cost, H infinite when
it collides and J = 1 / translational manipulability. With soft obstacles
(``prune_eval.soft``, ``soft_diameter_m``), a valid configuration's cost is multiplied by the
factor of the force its spheres push the soft shoots with (infinite past the contact threshold).
``CostConfig`` also says what H collides against: the cylinder model, and with ``leftovers`` the
points no cylinder explains.

Usage::

    cands = evaluate(poses, ik, goal_checker)
    cands.cost      # (N,), np.inf where colliding
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prune_eval.collision import CollisionChecker
from prune_eval.errors import PruneEvalError
from prune_eval.methods.ik_stage import IKSet
from prune_eval.methods.pose_sampler import PoseSet
from prune_eval.robot import load_robot


@dataclass(frozen=True)
class CostConfig:
    """leftovers: collide against the points the cylinder model leaves unexplained as well.
    soft_diameter_m: under the wrench rule, the planning model's pliable capsules thinner than this
    are soft obstacles: the planner passes through them, a candidate's cost grows with the force
    its spheres push them with (refused past the threshold), and a path is kept only if it runs on
    the model's scene under the contact rule, else planned again around them; 0 keeps every
    capsule hard, as the paper's methods do."""

    leftovers: bool = False
    soft_diameter_m: float = 0.0

    def __post_init__(self) -> None:
        if not self.soft_diameter_m >= 0:
            raise PruneEvalError(f"cost.soft_diameter_m must be 0 (none soft) or more, got {self.soft_diameter_m}")


@dataclass
class Candidates:
    """Approach and cut poses, and the IK set of each with its cost L = H + J.

    ``pose_idx[i]`` is the pose (row of ``thetas``, ``T_app``, ``T_cut``) of configuration i.
    """

    thetas: np.ndarray
    T_app: np.ndarray
    T_cut: np.ndarray
    q_rad: np.ndarray
    pose_idx: np.ndarray
    manipulability: np.ndarray
    cost: np.ndarray

    def extended(self, more: Candidates) -> Candidates:
        return Candidates(np.concatenate([self.thetas, more.thetas]), np.concatenate([self.T_app, more.T_app]),
                          np.concatenate([self.T_cut, more.T_cut]), np.vstack([self.q_rad, more.q_rad]),
                          np.concatenate([self.pose_idx, more.pose_idx + len(self.thetas)]),
                          np.concatenate([self.manipulability, more.manipulability]),
                          np.concatenate([self.cost, more.cost]))


def evaluate(poses: PoseSet, ik: IKSet, goal_checker: CollisionChecker, soft=None) -> Candidates:
    """The cost of each configuration of ``ik``; ``soft``: a ``prune_eval.soft.SoftObstacles``."""
    q = ik.q_rad
    if len(q) == 0:
        return Candidates(poses.thetas, poses.T_world_app, poses.T_world_cut, q, ik.pose_idx, np.zeros(0), np.zeros(0))
    valid = goal_checker.valid(q)
    manip = load_robot().manipulability(q)
    cost = np.where(valid, 1.0 / np.maximum(manip, 1e-12), np.inf)
    if soft is not None and valid.any():
        cost[valid] *= soft.cost_factor(soft.push_force_n(q[valid]))
    return Candidates(poses.thetas, poses.T_world_app, poses.T_world_cut, q, ik.pose_idx, manip, cost)


def angle_diverse_order(cost: np.ndarray, theta_idx: np.ndarray) -> np.ndarray:
    """Finite-cost candidates: the cheapest of every angle (cheapest angle first), then every angle's
    second cheapest, and so on.

    The candidates of one angle share its approach corridor, so a dry run in plain cost order can
    spend its whole pool on the two or three angles whose wood blocks the way.
    """
    finite = np.flatnonzero(np.isfinite(cost))
    by_cost = finite[np.argsort(cost[finite], kind="stable")]
    rank = np.empty(len(by_cost), np.int64)
    seen: dict[int, int] = {}
    for n, i in enumerate(by_cost):
        k = int(theta_idx[i])
        rank[n] = seen.get(k, 0)
        seen[k] = rank[n] + 1
    return by_cost[np.argsort(rank, kind="stable")]
