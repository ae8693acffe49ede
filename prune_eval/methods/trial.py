"""One trial of a method: one cut from one base pose, the stages run in turn (Algorithm 2 of the paper).

Takes a tree (planning model, optional true model, cuts), a base pose, one cut and a
``MethodConfig``; gives a ``TrialResult`` (one row of ``results.parquet``) and a ``TrialTrace``
(what the recording shows). The trial is a loop over the method's stages:

1. the pose sampler's searches (``pose_sampler``), each in turn until one gives a candidate:
   IK of its goal poses (``ik_stage``), the cost of every solution (``cost``) and, where the
   method has one, the dry run of the cheapest candidates' approach (``precheck``);
2. planning from the ready pose to the candidates in order (``planner``);
3. execution on the true tree under the contact rule (``executor``).

Usage::

    result, trace = run_trial(tree, base_index=0, cut_index=3, config=METHODS["holistic"],
                              solvers=Solvers.load(), seed=7)
"""

from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np

from prune_eval.contact import ContactRule, TouchedPart
from prune_eval.methods import cost as cost_stage
from prune_eval.methods import ik_stage
from prune_eval.methods import planner as planner_stage
from prune_eval.methods.cache import cached, checker_of, scene_of
from prune_eval.methods.common import Cut, Failure, TreeModel, TrialResult, TrialTrace, sub_seed
from prune_eval.methods.config import MethodConfig
from prune_eval.methods.cost import Candidates
from prune_eval.methods.executor import execute_plan, path_pushes_ok
from prune_eval.methods.ik_stage import Solvers
from prune_eval.methods.planner import plan_first
from prune_eval.methods.pose_sampler import searches
from prune_eval.methods.precheck import DryRun
from prune_eval.plan.result import PlanStatus
from prune_eval.robot import Q_READY_RAD, SHOULDER_HEIGHT_M
from prune_eval.scene import Obstacle

# farthest the TCP gets from the shoulder (max over 200k random configurations: 0.993 m); a cut
# farther than that is unreachable from this base
REACH_M = 0.995
# nothing of the robot (links, pruner, spheres) gets farther than this from the shoulder; obstacles
# beyond it are left out of a trial's checker and scene
BODY_REACH_M = 1.3
REJECTED_SHOWN = 3
"""Colliding IK solutions a trace keeps, for the recording to draw."""


def _show(trace: TrialTrace, cands: Candidates, checker, cut_checker) -> None:
    trace.approach_poses, trace.cut_poses = cands.T_app, cands.T_cut
    trace.approach_valid = checker.tool_free(cands.T_app)
    trace.cut_valid = cut_checker.tool_free(cands.T_cut)
    trace.rejected_q_rad = cands.q_rad[~np.isfinite(cands.cost)][:REJECTED_SHOWN]


def _describe(result: TrialResult, trace: TrialTrace, cands: Candidates, chosen: int, cut: Cut) -> None:
    """The chosen candidate's angle, cut-plane tilt and manipulability into the result and trace."""
    k = int(cands.pose_idx[chosen])
    result.theta_rad = float(cands.thetas[k])
    # the cut pose's x axis is the normal of its circle (pose_generating): its angle to the cut's normal
    x = cands.T_cut[k][:3, 0]
    result.cut_tilt_rad = float(np.arccos(np.clip(abs(x @ cut.normal) / np.linalg.norm(cut.normal), 0.0, 1.0)))
    result.manipulability = float(cands.manipulability[chosen])
    trace.q_chosen = cands.q_rad[chosen]


@contextmanager
def _timing(result: TrialResult, stage: str):
    """Add the wall seconds of the block to ``result``'s ``<stage>`` time."""
    t = time.perf_counter()
    try:
        yield
    finally:
        setattr(result, stage, getattr(result, stage) + time.perf_counter() - t)


def _note(trace: TrialTrace, *notes: str) -> None:
    trace.message = "; ".join(m for m in (trace.message, *notes) if m)


def run_trial(tree: TreeModel, base_index: int, cut_index: int, config: MethodConfig, solvers: Solvers, *,
              seed: int, execute_trial: bool = True) -> tuple[TrialResult, TrialTrace]:
    """Plan and execute one cut from one base pose with one method."""
    T_world_base = tree.bases()[base_index]
    cut = tree.cuts[cut_index]
    result = TrialResult(tree.tree_id, base_index, cut_index, config.name, seed)
    if tree.cut_on_true_wood is not None:
        result.cut_on_true_wood = bool(tree.cut_on_true_wood[cut_index])
    trace = TrialTrace(T_world_base, cut_position_m=np.asarray(cut.position_m, np.float64),
                       cut_normal=np.asarray(cut.normal, np.float64), q_start_rad=Q_READY_RAD.copy())
    shoulder = T_world_base[:3, 3] + [0, 0, SHOULDER_HEIGHT_M]
    if np.linalg.norm(cut.position_m - shoulder) > REACH_M:
        result.reachable = False
        result.failure = Failure.UNREACHABLE
        trace.message = "cut beyond the arm's reach"
        return result, trace

    # set-up, before the clock starts: on a cache miss (the first trial of a pose) building the
    # checker, the soft obstacles and the model's scene is not planning, nor is loading the flow
    world = tree.planning.around(shoulder, BODY_REACH_M)
    if config.cost.leftovers and len(tree.leftover_points_m):
        world = world.with_points(tree.leftover_points_m)
    checker = checker_of(world, T_world_base)
    soft = None
    if config.cost.soft_diameter_m > 0 and config.contact.rule is ContactRule.WRENCH:
        from prune_eval.soft import SoftObstacles

        soft = cached(f"soft-{config.cost.soft_diameter_m}-{config.contact}", world, T_world_base,
                      lambda: SoftObstacles(world, T_world_base, config.contact, config.cost.soft_diameter_m))
        soft = soft if len(soft.index) else None
    # the planner passes through soft capsules; the model's scene still holds them for the dry runs
    plan_checker = checker.ignoring(soft.mask) if soft is not None else checker
    needs_scene = config.two_stage and config.precheck.needs_model_scene or soft is not None
    model_scene = scene_of(world, T_world_base, kind="plan-scene") if needs_scene else None
    solvers.prepare(config.ik)

    t0 = time.perf_counter()
    target = world.cut_branch(cut.position_m)
    model_target = set(np.flatnonzero(target).tolist())
    cut_checker = plan_checker.ignoring(target)
    # the elementary methods plan straight to the cut, where the branch being cut is in the jaw
    goal_checker = plan_checker if config.two_stage else cut_checker
    T_base_world = np.linalg.inv(T_world_base)
    dry_run = DryRun.build(config.precheck, model_scene=model_scene, cut_checker=cut_checker,
                           target_capsules=model_target, cut_point_m=cut.position_m, servo=config.executor.servo,
                           contact=config.contact, fallback=config.planner.fallback) if config.two_stage else None

    # 1. each search in turn: IK, cost and the dry run of its cheapest candidates, until one passes
    cands, passing, checked, rounds, fallback = None, [], 0, -1, None
    for rounds, poses in enumerate(searches(config.poses, cut, T_world_base)):
        goals = poses.T_world_app if config.two_stage else poses.T_world_cut
        with _timing(result, "ik_time_s"):
            ik = ik_stage.solve(config.ik, solvers, T_base_world @ goals, seed if rounds == 0 else sub_seed(seed, 1000 + rounds))
        with _timing(result, "cost_time_s"):
            more = cost_stage.evaluate(poses, ik, goal_checker, soft)
        cands = more if cands is None else cands.extended(more)
        if not np.isfinite(cands.cost).any():
            continue  # no valid configuration yet: widen
        if fallback is None:
            # the fallback is what holistic would plan to: the cheapest of the first searches with
            # a valid candidate, not of the wider ones the pre-check adds
            fallback = planner_stage.cheapest(cands, config.planner.fallback)
        if dry_run is None:
            break
        with _timing(result, "precheck_time_s"):
            passing = dry_run.passing(cands, checked, T_base_world)
        checked = len(cands.q_rad)
        if passing:
            break
    _show(trace, cands, plan_checker, cut_checker)
    result.ik_solutions = len(cands.q_rad)
    if len(cands.q_rad) == 0:
        result.failure = Failure.NO_IK
        result.planning_time_s = time.perf_counter() - t0
        trace.message = "no IK solution for any pose"
        return result, trace
    result.valid_configs = int(np.isfinite(cands.cost).sum())
    if not np.isfinite(cands.cost).any():
        result.failure = Failure.NO_VALID_CONFIG
        result.planning_time_s = time.perf_counter() - t0
        trace.message = f"{len(cands.q_rad)} IK solutions, none collision-free"
        return result, trace
    if dry_run is not None:
        widened = f", the search widened {rounds} times" if rounds else ""
        if passing:
            trace.message = f"a dry run passed{widened}" if rounds else ""
        else:
            trace.message = f"no candidate passed the approach dry run{widened}; tried the cheapest"

    # 2. a path to the first candidate that passed, else to the cheapest ones
    accept, hard_checker = None, None
    if soft is not None:
        def accept(plan) -> bool:
            return path_pushes_ok(plan, model_scene, model_target, cut.position_m, config.executor, config.contact)

        # a path refused for its pushes is planned again with every capsule hard
        hard_checker = checker if config.two_stage else checker.ignoring(target)
    with _timing(result, "planner_time_s"):
        planned = plan_first(config.planner, planner_stage.plan_order(passing, fallback), cands.q_rad,
                             goal_checker, t0=t0, seed=seed, accept=accept, hard_checker=hard_checker)
    _note(trace, *planned.notes)
    result.planning_time_s = time.perf_counter() - t0
    plan, chosen = planned.plan, planned.chosen
    if chosen < 0:
        result.failure = ({PlanStatus.INVALID_START: Failure.INVALID_START, PlanStatus.INVALID_GOAL: Failure.INVALID_GOAL}
                          .get(plan.status if plan else None, Failure.PLAN_TIMEOUT))
        trace.message = f"planning failed ({plan.status.value if plan else 'no time left'})"
        return result, trace
    result.planning_success = result.planning_time_s <= config.planner.timeout_s
    _describe(result, trace, cands, chosen, cut)
    result.path_length_rad = plan.path_length_rad
    trace.path_rad = plan.path_rad
    if not result.planning_success:
        result.failure = Failure.PLAN_TIMEOUT
        return result, trace
    if not execute_trial:
        return result, trace

    # 3. execution on the true tree
    exec_world = tree.execution.around(shoulder, BODY_REACH_M)
    exec_target = set(np.flatnonzero(exec_world.cut_branch(cut.position_m)).tolist())
    scene = scene_of(exec_world, T_world_base)
    result.execution_wall_s = 0.0
    with _timing(result, "execution_wall_s"):
        done = execute_plan(config, plan.path_rad, cands, chosen, cut, scene=scene, exec_target=exec_target, model=world,
                            model_target=model_target, soft=soft, result=result, trace=trace, seed=seed)
    if done.chosen != chosen:
        _describe(result, trace, cands, done.chosen, cut)
    ex, ok = done.ex, done.ok
    result.final_position_error_m, result.final_angle_error_rad = done.final_position_error_m, done.final_angle_error_rad
    result.execution_time_s = float(ex.t_s[-1]) if len(ex.t_s) else 0.0
    result.failure = done.failure
    if ok and result.cut_on_true_wood is False:
        # executed as planned, but the cut the dataset defined is not on the tree's wood: the
        # reconstruction or the cut defining put it where nothing is to cut
        ok = False
        result.failure = Failure.MISSED_CUT
        _note(trace, "the defined cut lies off the true wood")
    result.overall_success = ok
    _record_contacts(result, trace, ex, world, config)
    return result, trace


def _record_contacts(result: TrialResult, trace: TrialTrace, ex, model, config: MethodConfig) -> None:
    """The execution's touches and its stopping contact into the result and trace, and the trace's
    message: the outcome, the contact with both bodies and its force, then the trial's notes."""
    result.max_contact_force_n = ex.max_contact_force_n
    strongest = max(ex.touches, key=lambda t: np.nan_to_num(t.force_n, nan=-1.0), default=None)
    result.touched_part = ex.contact_part if ex.contact is not None else (strongest.part if strongest else TouchedPart.NONE)
    trace.exec_t_s, trace.exec_q_rad, trace.exec_force_n = ex.t_s, ex.q_rad, ex.force_n
    if ex.touches:
        trace.touch_world_m = np.array([t.position_world_m for t in ex.touches])
        trace.touch_force_n = np.array([t.force_n for t in ex.touches])
        trace.touch_text = np.array([t.text for t in ex.touches])
    contact = ""
    if ex.contact is not None:
        trace.contact_world_m = np.asarray(ex.contact.position_world, np.float64)
        trace.contact_depth_m = -float(ex.contact.distance_m)
        trace.contact_force_n = ex.contact_force_n
        what = (f"{ex.contact.obstacle.value} {ex.contact.index}" if ex.contact.obstacle is Obstacle.TREE
                else ex.contact.obstacle.value)
        force = ""
        if ex.contact_by_force:
            force = f", {ex.contact_force_n:.1f} N over {config.contact.force_threshold_n:.0f} N"
        elif np.isfinite(ex.contact_force_n):
            force = f", {ex.contact_force_n:.2g} N"
        trace.contact_text = f"{ex.contact.frame} touched {what} ({ex.contact_part.value}{force})"
        contact = f" ({trace.contact_text}"
        if ex.contact.obstacle is Obstacle.TREE:
            # whether the plan could have known: the planning model's surface at the contact point
            gap_mm = model.distance_m(np.asarray(ex.contact.position_world)) * 1e3
            contact += f"; the planning model's surface is {gap_mm:.0f} mm from there"
        contact += ")"
    note = f"; {trace.message}" if trace.message else ""
    trace.message = f"{'success' if result.overall_success else result.failure.value}{contact}{note}"
