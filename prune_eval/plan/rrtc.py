"""Vectorized RRT-Connect in the VAMP spirit: the whole search loop compiled.

Takes a start configuration, one or several goal configurations (the holistic method hands over
its best few) and a ``CollisionChecker``; gives a ``PlanResult``. Sampling, nearest neighbour
(a linear scan, which for trees of a few thousand nodes beats any index), extend and connect, and
the raked motion checks at the checker's resolution (eight states per SIMD batch) all run in the
checker's compiled C++ (``Kernel.rrtc_chunk`` in ``prune_eval/_fastcheck.cpp``, with its own seeded
xoshiro256+ generator); Python only enforces the time limit between chunks of iterations and
grows the trees' storage. It searches as Kuffner and LaValle's RRT-Connect by default, or with
VAMP's dynamic domain, tree balancing and connect step (``RRTCConfig``; docs/planning.md).

Usage::

    result = plan_rrtc(checker, q_start, q_goals, config=RRTCConfig(timeout_s=1.0, seed=0))
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields

import numpy as np

from prune_eval.collision import ENDS_INVALID_GOAL, ENDS_INVALID_START, LIB, CollisionChecker
from prune_eval.errors import PruneEvalError
from prune_eval.plan.result import PlanResult, PlanStatus
from prune_eval.plan.smooth import shortcut

RUNNING, SOLVED, FULL = 0, 1, 2
"""``Kernel.rrtc_chunk``'s answers: the iterations ran out, the trees met, a tree's storage is full."""


@dataclass(frozen=True)
class RRTCConfig:
    """RRT-Connect parameters.

    ``range_rad`` is the longest edge an extension adds (VAMP and OMPL call it the range);
    ``chunk_iterations`` bounds how long the compiled loop runs between time checks.

    ``dynamic_domain`` (Yershova et al. 2005, as VAMP's RRT-Connect has it) drops a sample farther
    from its nearest node than that node's radius: a node's first failed extension sets its radius
    to ``domain_radius_rad``, each further failure shrinks it by a factor ``1 - domain_alpha`` down
    to ``domain_min_radius_rad``, each success grows a finite radius by ``1 + domain_alpha``.
    With ``balance`` the trees take turns, save that the tree that extended last extends again
    while the other has at least ``1 + tree_ratio`` times its nodes (VAMP's rule for a ratio of 1
    or more; below 1, VAMP also lets the larger tree go again). ``connect_from_new`` is the
    connect step VAMP takes: the tree that just grew goes on from its new node to the other
    tree's nearest node, in equal steps of at most ``range_rad``, where Kuffner and LaValle's (and
    OMPL's) grows the other tree towards the new node. Only our planner has these; OMPL's
    RRTConnect takes the range, the time limit and the seed.
    """

    range_rad: float = 1.0
    timeout_s: float = 30.0
    max_iterations: int = 1_000_000
    seed: int = 0
    chunk_iterations: int = 256
    shortcut_attempts: int = 200
    capacity: int = 4096
    dynamic_domain: bool = False
    domain_radius_rad: float = 4.0
    domain_alpha: float = 1e-4
    domain_min_radius_rad: float = 1.0
    balance: bool = False
    tree_ratio: float = 1.0
    connect_from_new: bool = False

    def __post_init__(self) -> None:
        if not (self.range_rad > 0 and self.tree_ratio > 0 and self.timeout_s >= 0):
            raise PruneEvalError(f"range_rad and tree_ratio must be positive and timeout_s at least 0, got "
                                 f"{self.range_rad}, {self.tree_ratio} and {self.timeout_s}")
        if not (0 < self.domain_min_radius_rad <= self.domain_radius_rad and 0 <= self.domain_alpha < 1):
            raise PruneEvalError("the dynamic domain needs 0 < domain_min_radius_rad <= domain_radius_rad and "
                                 f"0 <= domain_alpha < 1, got {self.domain_min_radius_rad}, {self.domain_radius_rad} "
                                 f"and {self.domain_alpha}")

    def search_settings(self, states_per_rad: float, build=LIB):
        """The compiled loop's ``SearchSettings`` (named fields, the same names as here), of the
        checker's build (``CollisionChecker.build``: each build has its own type)."""
        out = build.SearchSettings()
        out.states_per_rad = float(states_per_rad)
        for f in fields(self):
            if hasattr(out, f.name):  # the compiled loop's settings; the rest is Python's (time, storage)
                setattr(out, f.name, getattr(self, f.name))
        return out


def _trace(nodes: np.ndarray, parent: np.ndarray, i: int) -> list[np.ndarray]:
    out = []
    while i >= 0:
        out.append(nodes[i].copy())
        i = int(parent[i])
    return out


def _grow(a: np.ndarray) -> np.ndarray:
    """Twice the storage, the old entries kept (the compiled loop writes every entry it adds
    before it reads it, so the new ones stay unset)."""
    out = np.empty((2 * a.shape[0],) + a.shape[1:], dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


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


def plan_rrtc(checker: CollisionChecker, q_start: np.ndarray, q_goals: np.ndarray, *,
              config: RRTCConfig = RRTCConfig()) -> PlanResult:
    """Plan from ``q_start`` (7,) to any of ``q_goals`` (G, 7) with RRT-Connect; see ``PlanResult``."""
    t0 = time.perf_counter()
    start, goals, goal_ids, done = validated_ends(checker, q_start, q_goals, t0, try_direct=True)
    if done is not None:
        return done
    cap = max(config.capacity, 2 * len(goals) + 2)
    dof = checker.robot.dof
    # unset storage (filling it cost as much as a short search): the loop reads only the nodes it
    # wrote, and the roots are set here, parentless with an unbounded domain
    nodes_s, parent_s, radius_s = np.empty((cap, dof)), np.empty(cap, np.int64), np.empty(cap)
    nodes_g, parent_g, radius_g = np.empty((cap, dof)), np.empty(cap, np.int64), np.empty(cap)
    nodes_s[0], parent_s[0], radius_s[0] = start, -1, np.inf
    nodes_g[: len(goals)], parent_g[: len(goals)], radius_g[: len(goals)] = goals, -1, np.inf
    counts = np.array([1, len(goals), 0], np.int64)
    state = np.zeros(3, np.int64)
    rng = LIB.seed(config.seed)
    settings = config.search_settings(checker.states_per_rad, checker.build)
    status = RUNNING
    while True:
        budget = min(config.chunk_iterations, config.max_iterations - counts[2])
        if budget <= 0 or time.perf_counter() - t0 > config.timeout_s:
            break
        status = checker.core.rrtc_chunk(nodes_s, parent_s, radius_s, nodes_g, parent_g, radius_g, counts, state,
                                         int(budget), settings, rng)
        if status == SOLVED:
            break
        if status == FULL:
            nodes_s, parent_s, radius_s = _grow(nodes_s), _grow(parent_s), _grow(radius_s)
            nodes_g, parent_g, radius_g = _grow(nodes_g), _grow(parent_g), _grow(radius_g)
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
