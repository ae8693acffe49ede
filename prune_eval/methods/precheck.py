"""Pre-check stage: dry runs of a candidate's approach stage on the planning model, before planning.

Takes ``Candidates`` and a ``PreCheckConfig``; gives the candidates whose approach passes: a
kinematic dry run moves the TCP in a straight line from the approach pose to the cut pose by small
damped-least-squares steps, each checked on the compiled checker's spheres (``spheres``) or on
PyBullet's exact geometry of the model under the execution's contact rule (``exact``); with
``servo``, a passing candidate is confirmed by running the approach stage's servoing itself on the
model. The paper's methods have no pre-check (``mode: none``).

Usage::

    check = DryRun.build(PreCheckConfig(PreCheckMode.EXACT, servo=True), model_scene=scene, ...)
    passing = check.passing(cands, first=0, T_base_world=T_base_world)
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from prune_eval.contact import ContactConfig
from prune_eval.errors import PruneEvalError
from prune_eval.methods.cost import Candidates, angle_diverse_order
from prune_eval.robot import load_robot
from prune_eval.servo import ServoConfig, offending_contact

PRECHECK_POOL = 64
"""Candidates (the cheapest of each angle first) a search's dry runs visit before giving up."""
PRECHECK_STEPS = 12
EXACT_PRECHECK_STEPS = 24  # 5 mm of TCP travel a step over the 11 cm approach: twigs are 4 mm and up


class PreCheckMode(enum.Enum):
    NONE = "none"
    SPHERES = "spheres"  # the compiled checker's motion check, whose margins reach 1 cm at the jaw
    EXACT = "exact"  # PyBullet's exact geometry of the model, under the contact rule


@dataclass(frozen=True)
class PreCheckConfig:
    """mode: what the dry run's steps are checked on (``none``: no dry run).
    servo: confirm each candidate that passes by running the approach stage's servoing on the
    planning model (the execution's controller, steps and rules). The dry run's steps stay inside
    the joint limits and slide along them; the servoing does not."""

    mode: PreCheckMode = PreCheckMode.NONE
    servo: bool = False

    def __post_init__(self) -> None:
        if self.servo and self.mode is PreCheckMode.NONE:
            raise PruneEvalError("precheck.servo confirms a dry run: it needs precheck.mode spheres or exact")

    @property
    def needs_model_scene(self) -> bool:
        """Whether the dry runs need PyBullet's scene of the planning model."""
        return self.mode is PreCheckMode.EXACT or self.servo


def approach_precheck(free, q: np.ndarray, T_base_cut: np.ndarray, robot, steps: int = PRECHECK_STEPS,
                      servo: ServoConfig = ServoConfig()) -> bool:
    """Kinematic dry run of the approach stage: move the TCP in a straight line to the cut pose by
    small damped-least-squares steps; fail on a joint limit, a jump, or a step that
    ``free(q_from, q_to)`` finds blocked."""
    from prune_eval.ik.solvers import refine_dls

    T0 = robot.tcp_pose(q)[0]
    qk = q.copy()
    for k in range(1, steps + 1):
        T = T0.copy()
        T[:3, 3] = T0[:3, 3] + (T_base_cut[:3, 3] - T0[:3, 3]) * k / steps
        q_next = qk[None].copy()
        pos_err, ang_err = refine_dls(q_next, T[None], 3, 1e-3, robot.q_lower_rad, robot.q_upper_rad,
                                      robot.step_origin, robot.step_joint)
        # the steps stay inside the joint limits, so a limit in the way shows as a pose not reached
        if pos_err[0] > servo.position_tolerance_m or ang_err[0] > servo.angle_tolerance_rad:
            return False
        if np.abs(q_next[0] - qk).max() > 0.5:
            return False
        if not free(qk, q_next[0]):
            return False
        qk = q_next[0]
    return True


def exact_step_free(scene, target_capsules: set[int], cut_point_m: np.ndarray, servo: ServoConfig = ServoConfig(),
                    contact: ContactConfig = ContactConfig()):
    """``free(q_from, q_to)`` for the dry run on PyBullet's exact geometry: the arriving configuration
    is no collision under the execution's contact rule (each push taken as its penetration there)."""

    def free(q_from: np.ndarray, q_to: np.ndarray) -> bool:
        scene.set_q(q_to)
        return offending_contact(scene, scene.contacts(), target_capsules, cut_point_m, servo.allowed_radius_m,
                                 contact) is None

    return free


def servo_dry_run(scene, target_capsules: set[int], cut_point_m: np.ndarray, servo: ServoConfig = ServoConfig(),
                  contact: ContactConfig = ContactConfig()):
    """``ok(q, T_world_cut)``: the approach stage's servoing from q, run on ``scene`` (the planning
    model) with the execution's controller, steps and contact rule, puts the cut in the jaw."""
    from prune_eval.servo import execute

    def ok(q: np.ndarray, T_world_cut: np.ndarray) -> bool:
        return execute(scene, None, T_world_cut, cut_point_m, target_capsules=target_capsules, q_start=q,
                       config=servo, contact=contact).success

    return ok


def dry_run(cands: Candidates, first: int, free, T_base_world: np.ndarray, robot, steps: int,
            servo: ServoConfig, wanted: int, confirm=None) -> list[int]:
    """Up to ``wanted`` candidates from index ``first`` on whose approach passes the dry run (and
    ``confirm(q, T_world_cut)``, when given), visited the cheapest of each angle first (at most
    ``PRECHECK_POOL`` of them)."""
    passing: list[int] = []
    tail = np.arange(first, len(cands.q_rad))
    for j in angle_diverse_order(cands.cost[first:], cands.pose_idx[first:])[:PRECHECK_POOL]:
        if len(passing) >= wanted:
            break
        idx = int(tail[j])
        T_world_cut = cands.T_cut[int(cands.pose_idx[idx])]
        if (approach_precheck(free, cands.q_rad[idx], T_base_world @ T_world_cut, robot, steps, servo)
                and (confirm is None or confirm(cands.q_rad[idx], T_world_cut))):
            passing.append(idx)
    return passing


@dataclass(frozen=True)
class DryRun:
    """The pre-check of one trial: each step checked by ``free(q_from, q_to)``, ``steps`` of them;
    ``confirm(q, T_world_cut)`` or None; ``wanted`` passing candidates end a search."""

    free: Callable
    steps: int
    confirm: Callable | None
    wanted: int
    servo: ServoConfig

    @classmethod
    def build(cls, config: PreCheckConfig, *, model_scene, cut_checker, target_capsules: set[int],
              cut_point_m: np.ndarray, servo: ServoConfig, contact: ContactConfig, fallback: int) -> DryRun | None:
        """The trial's pre-check (None with ``mode: none``); ``cut_checker`` ignores the branch
        being cut, ``model_scene`` is PyBullet's scene of the planning model (``needs_model_scene``)."""
        if config.mode is PreCheckMode.NONE:
            return None
        if config.mode is PreCheckMode.EXACT:
            free, steps = exact_step_free(model_scene, target_capsules, cut_point_m, servo, contact), EXACT_PRECHECK_STEPS
        else:
            free, steps = cut_checker.valid_motion, PRECHECK_STEPS
        confirm = servo_dry_run(model_scene, target_capsules, cut_point_m, servo, contact) if config.servo else None
        # a servoing dry run costs about 0.2 s, and planning nearly always succeeds on the first candidate
        wanted = 1 if confirm else max(fallback, 1)
        return cls(free, steps, confirm, wanted, servo)

    def passing(self, cands: Candidates, first: int, T_base_world: np.ndarray) -> list[int]:
        """The candidates from index ``first`` on that pass (at most ``wanted``)."""
        return dry_run(cands, first, self.free, T_base_world, load_robot(), self.steps, self.servo, self.wanted,
                       self.confirm)
