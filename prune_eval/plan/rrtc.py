"""Vectorized RRT-Connect in the VAMP spirit: the whole search loop compiled.

Takes a start configuration, one or several goal configurations (the holistic method hands over
its best few) and a ``CollisionChecker``; gives a ``PlanResult``. Sampling, nearest neighbour
(a linear scan, which for trees of a few thousand nodes beats any index), extend and connect, and
the raked motion checks at the checker's resolution (eight states per SIMD batch) all run in the
checker's compiled C++ (``Kernel.plan`` in ``prune_eval/_fastcheck.cpp``, with its own seeded
xoshiro256+ generator), in one call per query with the ends' checks first: the loop reads the clock
between chunks of iterations and doubles the trees' storage when full. Python shortcuts the
path (``prune_eval.plan.smooth``). It searches as Kuffner and LaValle's RRT-Connect by default, or with
VAMP's dynamic domain, tree balancing and connect step (``RRTCConfig``; docs/planning.md).

Usage::

    result = plan_rrtc(checker, q_start, q_goals, config=RRTCConfig(timeout_s=1.0, seed=0))
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, fields

import numpy as np

from prune_eval.collision import ENDS_INVALID_GOAL, ENDS_INVALID_START, LIB, CollisionChecker
from prune_eval.errors import PruneEvalError
from prune_eval.plan.result import PlanResult, PlanStatus
from prune_eval.plan.smooth import shortcut

SOLVED = 1
"""``Kernel.plan``'s status of a solved query; the others name why it is not."""
_UNSOLVED = {0: PlanStatus.TIMEOUT, ENDS_INVALID_START: PlanStatus.INVALID_START,
             ENDS_INVALID_GOAL: PlanStatus.INVALID_GOAL}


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
        # the compiled settings by (resolution, build), made on first use (search_settings)
        object.__setattr__(self, "_compiled", {})
        if not (self.range_rad > 0 and self.tree_ratio > 0 and self.timeout_s >= 0):
            raise PruneEvalError(f"range_rad and tree_ratio must be positive and timeout_s at least 0, got "
                                 f"{self.range_rad}, {self.tree_ratio} and {self.timeout_s}")
        if not (0 < self.domain_min_radius_rad <= self.domain_radius_rad and 0 <= self.domain_alpha < 1):
            raise PruneEvalError("the dynamic domain needs 0 < domain_min_radius_rad <= domain_radius_rad and "
                                 f"0 <= domain_alpha < 1, got {self.domain_min_radius_rad}, {self.domain_radius_rad} "
                                 f"and {self.domain_alpha}")

    def search_settings(self, states_per_rad: float, build=LIB):
        """The compiled loop's ``SearchSettings`` (named fields, the same names as here), of the
        checker's build (``CollisionChecker.build``: each build has its own type). Made once per
        search (the settings the compiled type has), resolution and build, and kept by this config:
        a plan's time limit and seed do not enter it, and making one costs a few µs (tens after
        other work has left the caches), a tenth of a short search."""
        key = (states_per_rad, build)
        settings = self._compiled.get(key)
        if settings is None:
            settings = build.SearchSettings()
            settings.states_per_rad = float(states_per_rad)
            for name in _compiled_names(build):
                setattr(settings, name, getattr(self, name))
            self._compiled[key] = settings
        return settings

    def __getstate__(self) -> dict:
        # the compiled settings do not pickle (a Ray worker makes its own)
        return {k: v for k, v in self.__dict__.items() if k != "_compiled"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _compiled={})


@functools.lru_cache(maxsize=8)
def _compiled_names(build) -> tuple[str, ...]:
    """The ``RRTCConfig`` fields a build's compiled ``SearchSettings`` has; the rest is Python's (time, storage)."""
    compiled = set(dir(build.SearchSettings()))
    return tuple(f.name for f in fields(RRTCConfig) if f.name in compiled)


def query_arrays(checker: CollisionChecker, q_start: np.ndarray, q_goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A query's start (dof,) and goals (G, dof) as contiguous float64, their shapes checked."""
    start = np.ascontiguousarray(q_start, dtype=np.float64).reshape(-1)
    goals = np.ascontiguousarray(np.atleast_2d(q_goals), dtype=np.float64)
    dof = checker.robot.dof
    if start.shape != (dof,) or goals.ndim != 2 or goals.shape[1] != dof:
        raise PruneEvalError(f"a plan needs a ({dof},) start and (G, {dof}) goals, got {np.shape(q_start)} "
                             f"and {np.shape(q_goals)}")
    return start, goals


def plan_rrtc(checker: CollisionChecker, q_start: np.ndarray, q_goals: np.ndarray, *,
              config: RRTCConfig = RRTCConfig()) -> PlanResult:
    """Plan from ``q_start`` (7,) to any of ``q_goals`` (G, 7) with RRT-Connect; see ``PlanResult``.

    One compiled call (``Kernel.plan``) checks the ends, tries the straight motion to each valid
    goal and searches, reading the clock every ``chunk_iterations``; Python then shortcuts the path.
    ``planning_time_s`` is this function's wall time up to the shortcutting, ``search_time_s`` the
    compiled call's own clock.
    """
    t0 = time.perf_counter()
    settings = config.search_settings(checker.states_per_rad, checker.build)
    args = (settings, config.seed, config.timeout_s, config.max_iterations, config.capacity, config.chunk_iterations)
    try:
        # the compiled call converts the arrays and checks their shapes itself; converting them in
        # Python first costs tens of µs after other work has left the caches, a tenth of a search
        out = checker.core.plan(q_start, q_goals, *args)
    except ValueError:
        out = checker.core.plan(*query_arrays(checker, q_start, q_goals), *args)  # (7,) goals, or the shapes' error
    t_plan = time.perf_counter() - t0
    if out.status != SOLVED:
        return PlanResult(_UNSOLVED[out.status], iterations=out.iterations, planning_time_s=t_plan,
                          search_time_s=out.seconds)
    raw = out.path
    if out.iterations == 0:  # the straight motion: nothing to shorten
        return PlanResult(PlanStatus.SOLVED, raw, raw, out.goal_index, 0, t_plan, search_time_s=out.seconds)
    t1 = time.perf_counter()
    simple = shortcut(checker, raw, attempts=config.shortcut_attempts, seed=config.seed)
    return PlanResult(PlanStatus.SOLVED, simple, raw, out.goal_index, out.iterations, t_plan,
                      time.perf_counter() - t1, out.seconds)
