"""Executor stage: the planned path and the cut driven on the true tree in PyBullet (Algorithm 2, lines 10-11).

Takes a plan, the chosen candidate, the execution's world and an ``ExecutorConfig``; gives an
``Executed``: the execution (``prune_eval.servo.ExecutionResult``), the candidate it ended with,
whether the cut is in the jaw and the failure class. The two-stage methods drive the path at a
share of the joint limits, then servo (PBS) from the approach pose to the cut pose; the elementary
ones drive the path straight to the cut configuration. With ``reobserve`` (holistic-plus), at the
approach pose a frame of the pruner's ToF camera adds the wood the model lacks
(``prune_eval.observe``); an approach it blocks is replanned to another candidate. Every stage runs
under the method's contact rule (``prune_eval.contact``).

Usage::

    done = execute_plan(method, plan.path_rad, cands, chosen, cut, scene=scene, exec_target=target, ...)
    done.ok, done.failure
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from prune_eval.collision import CollisionChecker, World
from prune_eval.contact import ContactConfig
from prune_eval.errors import PruneEvalError
from prune_eval.methods.cache import cached
from prune_eval.methods.common import Cut, Failure, TrialResult, TrialTrace, sub_seed
from prune_eval.methods.cost import Candidates
from prune_eval.methods.precheck import EXACT_PRECHECK_STEPS, dry_run, exact_step_free, servo_dry_run
from prune_eval.plan.result import PlanStatus
from prune_eval.plan.smooth import time_parameterize
from prune_eval.robot import QDD_MAX_RAD_S2, load_robot
from prune_eval.servo import ExecStatus, ServoConfig


@dataclass(frozen=True)
class ExecutorConfig:
    """two_stage: the plan ends at the approach pose and PBS servos to the cut pose (the paper's
    two-stage methods); False: the plan ends at the cut configuration (the elementary methods,
    where the branch being cut is allowed in the jaw).
    speed_fraction: the share of the joint velocity and acceleration limits the path is timed at.
    reobserve: in-hand re-observation at the approach pose (``prune_eval.observe``): a frame of a
    ToF camera on the pruner adds the wood the model lacks, the approach is checked again on it,
    and another approach is planned for and driven to when it is blocked.
    servo: the servoing's gains, limits, tolerances and the jaw's allowance."""

    two_stage: bool = True
    speed_fraction: float = 0.5
    reobserve: bool = False
    servo: ServoConfig = field(default_factory=ServoConfig)

    def __post_init__(self) -> None:
        if not 0 < self.speed_fraction <= 1:
            raise PruneEvalError(f"executor.speed_fraction must be in (0, 1], got {self.speed_fraction}")
        if self.reobserve and not self.two_stage:
            raise PruneEvalError("executor.reobserve looks at the approach pose: it needs executor.two_stage")


@dataclass
class Executed:
    """``ex``: the whole execution; ``chosen``: the candidate it ended with; ``ok``: the cut is in
    the jaw at the end; ``failure``: the class when not; the final pose errors (m, rad)."""

    ex: object
    chosen: int
    ok: bool
    failure: Failure
    final_position_error_m: float
    final_angle_error_rad: float


def timed(path_rad: np.ndarray, robot, config: ExecutorConfig):
    """A planned path timed as execution runs it: 20 ms samples at the method's share of the limits."""
    return time_parameterize(path_rad, robot.qd_max_rad_s, QDD_MAX_RAD_S2, dt_s=0.02, speed_fraction=config.speed_fraction)


def exec_failure(status: ExecStatus) -> Failure:
    """The trial failure of an execution that ended with ``status``."""
    return {ExecStatus.JOINT_LIMIT: Failure.JOINT_LIMIT, ExecStatus.VELOCITY_LIMIT: Failure.VELOCITY_LIMIT,
            ExecStatus.COLLISION: Failure.COLLISION, ExecStatus.NOT_CONVERGED: Failure.NOT_CONVERGED,
            ExecStatus.MISSED_CUT: Failure.MISSED_CUT}.get(status, Failure.NONE)


def path_pushes_ok(plan, scene, target: set[int], cut_point_m: np.ndarray, config: ExecutorConfig,
                   contact: ContactConfig) -> bool:
    """Whether the planned path, timed as execution times it, runs on the planning model's scene
    under the contact rule without a collision (the soft shoots it passes pushed below the threshold)."""
    from prune_eval.servo import execute

    ex = execute(scene, timed(plan.path_rad, load_robot(), config), None, cut_point_m, target_capsules=target,
                 config=config.servo, contact=contact)
    return ex.status is not ExecStatus.COLLISION


def execute_plan(method, path_rad: np.ndarray, cands: Candidates, chosen: int, cut: Cut, *, scene, exec_target: set[int],
                 model: World, model_target: set[int], soft, result: TrialResult, trace: TrialTrace,
                 seed: int) -> Executed:
    """Drive ``path_rad`` (to candidate ``chosen``) and the cut on ``scene`` (the true tree's),
    as ``method`` (a ``MethodConfig``) executes; ``model`` is the planning model the camera's wood
    joins, ``soft`` its soft obstacles (or None)."""
    from prune_eval.servo import cut_in_jaw, execute, pose_error

    config = method.executor
    robot = load_robot()
    traj = timed(path_rad, robot, config)
    if config.reobserve and config.two_stage:
        ex, chosen = _execute_reobserving(method, scene, traj, cands, chosen, cut, model, exec_target, model_target,
                                          soft, result, trace, seed)
    else:
        k = int(cands.pose_idx[chosen])
        ex = execute(scene, traj, cands.T_cut[k] if config.two_stage else None, cut.position_m,
                     target_capsules=exec_target, config=config.servo, contact=method.contact)
    if not config.two_stage and ex.status is ExecStatus.SUCCESS:
        # straight to the cut configuration: the end pose is the cut pose up to the IK tolerance
        final = robot.tcp_pose(ex.q_rad[-1], scene.T_world_base)[0]
        e = pose_error(final, cands.T_cut[int(cands.pose_idx[chosen])])
        ok = cut_in_jaw(final, cut.position_m)
        position_m, angle_rad = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
    else:
        ok, position_m, angle_rad = ex.success, ex.final_position_error_m, ex.final_angle_error_rad
    failure = Failure.NONE if ok else (exec_failure(ex.status) if ex.status is not ExecStatus.SUCCESS
                                       else Failure.MISSED_CUT)
    return Executed(ex, chosen, ok, failure, position_m, angle_rad)


def _execute_reobserving(method, scene, traj, cands: Candidates, chosen: int, cut: Cut, model: World,
                         exec_target: set[int], model_target: set[int], soft, result: TrialResult,
                         trace: TrialTrace, seed: int):
    """Execution with in-hand re-observation (``prune_eval.observe``): the moving stage; at the
    approach pose, one frame of the pruner's ToF camera, whose wood the model lacks joins the model
    as spheres (those within the jaw's allowance of the cut as the branch being cut); the approach
    is dry-run again on that model and, when it is blocked, another candidate whose approach passes
    there is planned for from where the robot stands and driven to; then the approach stage. One
    contact tracker runs through all stages, so a push carries on. Returns the whole execution as
    one ``ExecutionResult`` and the candidate it ended with."""
    from prune_eval.contact import ContactTracker
    from prune_eval.observe import InHandCamera, missing_wood, ray_cast_scene
    from prune_eval.plan.rrtc import plan_rrtc
    from prune_eval.scene import Scene
    from prune_eval.servo import execute

    config, contact = method.executor, method.contact
    robot = load_robot()
    T_world_base = scene.T_world_base
    tracker = ContactTracker(scene.world, contact, frozenset(exec_target), cut.position_m,
                             config.servo.allowed_radius_m)
    rules = dict(target_capsules=exec_target, config=config.servo, contact=contact, tracker=tracker)
    moving = execute(scene, traj, None, cut.position_m, **rules)
    if moving.status not in (ExecStatus.SUCCESS, ExecStatus.MISSED_CUT):  # MISSED_CUT: not at the cut yet, as planned
        return moving, chosen
    q_a = moving.q_rad[-1]
    # the ray-cast scene of the true tree is the same for every trial of this tree and base pose
    camera_scene = cached("camera-scene", scene.world, T_world_base, lambda: ray_cast_scene(scene.world))
    seen = InHandCamera().frame(camera_scene, robot.tcp_pose(q_a, T_world_base)[0], seed=sub_seed(seed, 77))
    extra = missing_wood(seen, model, cut.position_m)
    result.reobserved_points = len(extra)
    trace.seen_world_m = extra
    k = int(cands.pose_idx[chosen])
    if len(extra):
        seen_model = model.with_points(extra)
        # wood seen where the jaw may touch the branch being cut is taken for that branch
        at_cut = np.linalg.norm(extra - cut.position_m, axis=1) <= config.servo.allowed_radius_m
        seen_target = model_target | {len(model.capsules) + int(i) for i in np.flatnonzero(at_cut)}
        with Scene(seen_model, T_world_base) as seen_scene:
            confirm = servo_dry_run(seen_scene, seen_target, cut.position_m, config.servo, contact)
            if not confirm(q_a, cands.T_cut[k]):
                # blocked by what the camera saw: another candidate whose approach passes on that model
                checker = CollisionChecker(seen_model, T_world_base)
                if soft is not None:  # the soft shoots stay soft for the planner, as before
                    checker = checker.ignoring(np.concatenate([soft.mask, np.zeros(len(extra), bool)]))
                T_base_world = np.linalg.inv(T_world_base)
                others = replace(cands, cost=np.where(checker.valid(cands.q_rad), cands.cost, np.inf))
                others.cost[chosen] = np.inf
                free = exact_step_free(seen_scene, seen_target, cut.position_m, config.servo, contact)
                passing = dry_run(others, 0, free, T_base_world, robot, EXACT_PRECHECK_STEPS, config.servo, 1, confirm)
                trace.message = "; ".join(m for m in (trace.message, f"the in-hand camera saw {len(extra)} "
                                                      "pieces of wood the model lacked, blocking the approach") if m)
                if passing:
                    plan = plan_rrtc(checker, q_a, cands.q_rad[passing[0]][None],
                                     config=method.planner.rrtc(seed=sub_seed(seed, 78)))
                    if plan.status is PlanStatus.SOLVED:
                        result.replanned = True
                        trace.message += "; replanned to another approach"
                        detour = execute(scene, timed(plan.path_rad, robot, config), None, cut.position_m, **rules)
                        moving = moving.then(detour)
                        chosen = passing[0]
                        if detour.status not in (ExecStatus.SUCCESS, ExecStatus.MISSED_CUT):
                            return moving, chosen
                        q_a, k = moving.q_rad[-1], int(cands.pose_idx[chosen])
    approach = execute(scene, None, cands.T_cut[k], cut.position_m, q_start=q_a, **rules)
    return moving.then(approach), chosen
