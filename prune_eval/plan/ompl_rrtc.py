"""OMPL's RRT-Connect on the same problems, with the same collision checker and resolution.

Takes what ``plan_rrtc`` takes; gives the same ``PlanResult``. The state validity checker calls our
compiled configuration check; OMPL's discrete motion validator checks motions at the same 32
states per radian (OMPL's default resolution, 1 % of the space's extent, is far coarser), and the
range is the same. Paths are shortcut with the same routine as ours.

By default this is OMPL's planner as shipped, the paper's baseline. ``direct_first=True`` first
tries the straight motion with our compiled motion check, as our planner (and VAMP) does, so that
only the search differs.

Usage::

    result = plan_ompl_rrtc(checker, q_start, q_goals, config=RRTCConfig(timeout_s=30.0))
"""

from __future__ import annotations

import time

import numpy as np

from prune_eval.collision import ENDS_INVALID_GOAL, ENDS_INVALID_START, CollisionChecker
from prune_eval.plan.result import PlanResult, PlanStatus
from prune_eval.plan.rrtc import RRTCConfig, query_arrays
from prune_eval.plan.smooth import shortcut


def validated_ends(checker: CollisionChecker, q_start: np.ndarray, q_goals: np.ndarray, t0: float, *,
                   try_direct: bool):
    """OMPL's first step: (start, valid goals, their indices in q_goals, result), in one compiled
    call (``CollisionChecker.check_ends``; ours does the same inside ``Kernel.plan``).

    The result is ``INVALID_START`` or ``INVALID_GOAL`` when the query cannot be planned, the
    solved straight path when ``try_direct`` and the straight motion to a goal is free (VAMP tries
    it first; OMPL's RRTConnect does not), else None.
    """
    start, goals = query_arrays(checker, q_start, q_goals)
    code, goal_ok = checker.check_ends(start, goals, try_direct=try_direct)
    if code >= 0:
        path = np.array((start, goals[code]))
        return start, goals, None, PlanResult(PlanStatus.SOLVED, path, path, code, 0, time.perf_counter() - t0)
    if code == ENDS_INVALID_START:
        return start, goals, None, PlanResult(PlanStatus.INVALID_START, planning_time_s=time.perf_counter() - t0)
    if code == ENDS_INVALID_GOAL:
        return start, goals, None, PlanResult(PlanStatus.INVALID_GOAL, planning_time_s=time.perf_counter() - t0)
    goal_ids = np.flatnonzero(goal_ok)
    return start, goals[goal_ids], goal_ids, None


def plan_ompl_rrtc(checker: CollisionChecker, q_start: np.ndarray, q_goals: np.ndarray, *,
                   config: RRTCConfig = RRTCConfig(), direct_first: bool = False) -> PlanResult:
    """Plan from ``q_start`` (7,) to any of ``q_goals`` (G, 7) with OMPL's RRTConnect; see ``PlanResult``."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    t0 = time.perf_counter()
    start, goals, goal_ids, done = validated_ends(checker, q_start, q_goals, t0, try_direct=direct_first)
    if done is not None:
        return done
    res = checker.states_per_rad
    # OMPL's seed generator is process-wide: seeding it before every plan makes each plan follow its
    # own seed, whatever ran before it in the process (it says "changing seed now will not lead to
    # deterministic sampling" after its first use, yet restarts the sequence: tested)
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed((config.seed % 0x7FFFFFFE) + 1)
    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    dof = len(start)
    space = ob.RealVectorStateSpace(dof)
    bounds = ob.RealVectorBounds(dof)
    for j in range(dof):
        bounds.setLow(j, float(checker.robot.q_lower_rad[j]))
        bounds.setHigh(j, float(checker.robot.q_upper_rad[j]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    buf = np.empty(dof)
    check = checker.core.config_valid

    def valid(state) -> bool:
        for j in range(dof):
            buf[j] = state[j]
        return check(buf)

    setup.setStateValidityChecker(valid)
    si = setup.getSpaceInformation()
    si.setStateValidityCheckingResolution(1.0 / (res * space.getMaximumExtent()))
    s = space.allocState()
    for j in range(dof):
        s[j] = float(start[j])
    setup.setStartState(s)
    goal_states = ob.GoalStates(si)
    for q in goals:
        g = space.allocState()
        for j in range(dof):
            g[j] = float(q[j])
        goal_states.addState(g)
    setup.setGoal(goal_states)
    planner = og.RRTConnect(si)
    planner.setRange(config.range_rad)
    setup.setPlanner(planner)
    remaining = config.timeout_s - (time.perf_counter() - t0)
    status = setup.solve(max(remaining, 1e-3))
    t_plan = time.perf_counter() - t0
    exact = status.asString() == "Exact solution" if hasattr(status, "asString") else str(status) == "Exact solution"
    data = ob.PlannerData(si)
    planner.getPlannerData(data)
    iterations = int(data.numVertices())
    if not exact:
        return PlanResult(PlanStatus.TIMEOUT, iterations=iterations, planning_time_s=t_plan)
    path = setup.getSolutionPath()
    raw = np.array([[path.getState(i)[j] for j in range(dof)] for i in range(path.getStateCount())])
    goal_here = int(np.argmin(np.linalg.norm(goals - raw[-1], axis=1)))
    t1 = time.perf_counter()
    simple = shortcut(checker, raw, attempts=config.shortcut_attempts, seed=config.seed)
    return PlanResult(PlanStatus.SOLVED, simple, raw, int(goal_ids[goal_here]), iterations, t_plan,
                      time.perf_counter() - t1)
