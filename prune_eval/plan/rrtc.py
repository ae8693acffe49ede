"""Vectorized RRT-Connect in the VAMP spirit: the whole search loop compiled with numba.

Takes a start configuration, one or several goal configurations (the holistic method hands over
its best few) and a ``CollisionChecker``; gives a ``PlanResult``. Sampling, nearest neighbour
(a linear scan, which for trees of a few thousand nodes beats any index), extend and connect, and
the raked motion checks at the checker's resolution all run in compiled code; Python only
enforces the time limit between chunks of iterations and grows the trees' storage.

Usage::

    result = plan_rrtc(checker, q_start, q_goals, config=RRTCConfig(timeout_s=1.0, seed=0))
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from prune_eval.collision import CollisionChecker, config_valid, motion_valid
from prune_eval.errors import PruneEvalError
from prune_eval.plan.result import PlanResult, PlanStatus
from prune_eval.plan.smooth import shortcut

RUNNING, SOLVED, FULL = 0, 1, 2


@dataclass(frozen=True)
class RRTCConfig:
    """RRT-Connect parameters.

    ``range_rad`` is the longest edge an extension adds (VAMP and OMPL call it the range);
    ``chunk_iterations`` bounds how long the compiled loop runs between time checks.
    """

    range_rad: float = 1.0
    timeout_s: float = 30.0
    max_iterations: int = 1_000_000
    seed: int = 0
    chunk_iterations: int = 256
    shortcut_attempts: int = 200
    capacity: int = 4096


@njit(cache=True)
def _seed(seed):
    np.random.seed(seed)


@njit(cache=True, fastmath=True)
def _nearest(nodes, n, q):
    best, best_d = 0, 1e300
    for i in range(n):
        d = 0.0
        for j in range(q.shape[0]):
            t = nodes[i, j] - q[j]
            d += t * t
        if d < best_d:
            best, best_d = i, d
    return best


@njit(cache=True, fastmath=True)
def _steer(q_from, q_to, range_rad, out):
    """Write into ``out`` the point at most ``range_rad`` from q_from towards q_to; True if q_to reached."""
    d = 0.0
    for j in range(q_from.shape[0]):
        d += (q_to[j] - q_from[j]) ** 2
    d = np.sqrt(d)
    if d <= range_rad:
        for j in range(q_from.shape[0]):
            out[j] = q_to[j]
        return True
    s = range_rad / d
    for j in range(q_from.shape[0]):
        out[j] = q_from[j] + s * (q_to[j] - q_from[j])
    return False


@njit(cache=True)
def rrtc_chunk(nodes_s, parent_s, nodes_g, parent_g, counts, state, iterations, range_rad, states_per_rad,
               q_lo, q_hi, K):
    """Run up to ``iterations`` RRT-Connect iterations on the start tree (s) and goal tree (g).

    ``counts`` = [n_s, n_g, iterations so far]; ``state`` = [which tree extends next (0: start),
    connection node in the start tree, connection node in the goal tree]. Returns RUNNING,
    SOLVED or FULL (a tree's storage is full; grow it and call again).
    """
    dof = q_lo.shape[0]
    q_rand = np.empty(dof)
    q_new = np.empty(dof)
    cap = nodes_s.shape[0]
    for _ in range(iterations):
        if counts[0] >= cap - 1 or counts[1] >= cap - 1:
            return FULL
        counts[2] += 1
        for j in range(dof):
            q_rand[j] = q_lo[j] + np.random.random() * (q_hi[j] - q_lo[j])
        from_start = state[0] == 0
        if from_start:
            na, nodes_a, parent_a, nodes_b, parent_b = 0, nodes_s, parent_s, nodes_g, parent_g
        else:
            na, nodes_a, parent_a, nodes_b, parent_b = 1, nodes_g, parent_g, nodes_s, parent_s
        nb = 1 - na
        state[0] = 1 - state[0]
        i = _nearest(nodes_a, counts[na], q_rand)
        _steer(nodes_a[i], q_rand, range_rad, q_new)
        if not motion_valid(nodes_a[i], q_new, states_per_rad, K):
            continue
        ia = counts[na]
        nodes_a[ia] = q_new
        parent_a[ia] = i
        counts[na] += 1
        # connect: grow the other tree towards the new node until it arrives or is blocked
        j = _nearest(nodes_b, counts[nb], q_new)
        while True:
            if counts[nb] >= cap - 1:
                return FULL
            q_next = np.empty(dof)
            reached = _steer(nodes_b[j], q_new, range_rad, q_next)
            if not motion_valid(nodes_b[j], q_next, states_per_rad, K):
                break
            jb = counts[nb]
            nodes_b[jb] = q_next
            parent_b[jb] = j
            counts[nb] += 1
            j = jb
            if reached:
                if from_start:
                    state[1], state[2] = ia, jb
                else:
                    state[1], state[2] = jb, ia
                return SOLVED
    return RUNNING


def _trace(nodes: np.ndarray, parent: np.ndarray, i: int) -> list[np.ndarray]:
    out = []
    while i >= 0:
        out.append(nodes[i].copy())
        i = int(parent[i])
    return out


def _grow(a: np.ndarray, fill) -> np.ndarray:
    out = np.full((2 * a.shape[0],) + a.shape[1:], fill, dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


INVALID_START_CODE, INVALID_GOAL_CODE, NO_DIRECT_CODE = -3, -2, -1


@njit(cache=True)
def _check_ends(start, goals, states_per_rad, K, try_direct, goal_ok):
    """The ends' checks (and the straight motions) in one compiled call: each call from Python
    into a kernel costs about 4 us of argument unpacking, a plan's whole budget is a few hundred.

    Writes each goal's validity into ``goal_ok``; returns ``INVALID_START_CODE``,
    ``INVALID_GOAL_CODE``, the index of the first valid goal the straight motion reaches (when
    ``try_direct``), or ``NO_DIRECT_CODE``.
    """
    if not config_valid(start, K):
        return INVALID_START_CODE
    any_ok = False
    for g in range(goals.shape[0]):
        goal_ok[g] = config_valid(goals[g], K)
        any_ok = any_ok or goal_ok[g]
    if not any_ok:
        return INVALID_GOAL_CODE
    if try_direct:
        for g in range(goals.shape[0]):
            if goal_ok[g] and motion_valid(start, goals[g], states_per_rad, K):
                return g
    return NO_DIRECT_CODE


def validated_ends(checker: CollisionChecker, q_start: np.ndarray, q_goals: np.ndarray, t0: float, *,
                   try_direct: bool):
    """The first step of both planners: (start, valid goals, their indices in q_goals, result).

    The result is ``INVALID_START`` or ``INVALID_GOAL`` when the query cannot be planned, the
    solved straight path when ``try_direct`` and the straight motion to a goal is free (VAMP tries
    it first; OMPL's RRTConnect does not), else None.
    """
    start = np.ascontiguousarray(q_start, dtype=np.float64).reshape(-1)
    goals = np.ascontiguousarray(np.atleast_2d(q_goals), dtype=np.float64)
    dof = checker.robot.dof
    if start.shape != (dof,) or goals.ndim != 2 or goals.shape[1] != dof:
        raise PruneEvalError(f"a plan needs a ({dof},) start and (G, {dof}) goals, got {np.shape(q_start)} "
                             f"and {np.shape(q_goals)}")
    goal_ok = np.zeros(len(goals), np.bool_)
    code = _check_ends(start, goals, checker.states_per_rad, checker.kernel, try_direct, goal_ok)
    goal_ids = np.flatnonzero(goal_ok)
    if code == INVALID_START_CODE:
        return start, goals, goal_ids, PlanResult(PlanStatus.INVALID_START, planning_time_s=time.perf_counter() - t0)
    if code == INVALID_GOAL_CODE:
        return start, goals, goal_ids, PlanResult(PlanStatus.INVALID_GOAL, planning_time_s=time.perf_counter() - t0)
    if code >= 0:
        path = np.vstack([start, goals[code]])
        return start, goals, goal_ids, PlanResult(PlanStatus.SOLVED, path, path, int(code), 0,
                                                  time.perf_counter() - t0)
    return start, goals[goal_ids], goal_ids, None


def plan_rrtc(checker: CollisionChecker, q_start: np.ndarray, q_goals: np.ndarray, *,
              config: RRTCConfig = RRTCConfig()) -> PlanResult:
    """Plan from ``q_start`` (7,) to any of ``q_goals`` (G, 7) with RRT-Connect; see ``PlanResult``."""
    t0 = time.perf_counter()
    start, goals, goal_ids, done = validated_ends(checker, q_start, q_goals, t0, try_direct=True)
    if done is not None:
        return done
    K, res = checker.kernel, checker.states_per_rad
    cap = max(config.capacity, 2 * len(goals) + 2)
    nodes_s, parent_s = np.zeros((cap, 7)), np.full(cap, -1, np.int64)
    nodes_g, parent_g = np.zeros((cap, 7)), np.full(cap, -1, np.int64)
    nodes_s[0] = start
    nodes_g[: len(goals)] = goals
    counts = np.array([1, len(goals), 0], np.int64)
    state = np.zeros(3, np.int64)
    _seed(config.seed)
    status = RUNNING
    while True:
        budget = min(config.chunk_iterations, config.max_iterations - counts[2])
        if budget <= 0 or time.perf_counter() - t0 > config.timeout_s:
            break
        status = rrtc_chunk(nodes_s, parent_s, nodes_g, parent_g, counts, state, budget, config.range_rad, res,
                            checker.robot.q_lower_rad, checker.robot.q_upper_rad, K)
        if status == SOLVED:
            break
        if status == FULL:
            nodes_s, parent_s = _grow(nodes_s, 0.0), _grow(parent_s, -1)
            nodes_g, parent_g = _grow(nodes_g, 0.0), _grow(parent_g, -1)
    t_plan = time.perf_counter() - t0
    if status != SOLVED:
        return PlanResult(PlanStatus.TIMEOUT, iterations=int(counts[2]), planning_time_s=t_plan)
    half_s = _trace(nodes_s, parent_s, int(state[1]))[::-1]
    half_g = _trace(nodes_g, parent_g, int(state[2]))
    raw = np.array(half_s + half_g)
    goal_here = int(np.argmin(np.linalg.norm(goals - raw[-1], axis=1)))
    t1 = time.perf_counter()
    simple = shortcut(checker, raw, attempts=config.shortcut_attempts, seed=config.seed)
    return PlanResult(PlanStatus.SOLVED, simple, raw, int(goal_ids[goal_here]), int(counts[2]), t_plan,
                      time.perf_counter() - t1)
