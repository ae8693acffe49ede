"""Planner stage: a collision-free path from the ready pose to a candidate (Algorithm 2, line 9).

Takes the candidates in the order to try them, the checker to plan against and a
``PlannerConfig``; gives a ``Planned``: the first candidate a path was found to within the
trial's time (RRT-Connect, ours vectorized or OMPL's) and the path, or the last planner status. A
method with ``fallback`` > 1 tries the next cheapest candidates when planning one fails. ``accept``
may refuse a found path (holistic-plus: one through soft shoots that pushes them too hard on the
model); that candidate is then planned again on ``hard_checker``.

Usage::

    planned = plan_first(PlannerConfig(), order, cands.q_rad, checker, t0=time.perf_counter(), seed=7)
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field, replace

import numpy as np

from prune_eval.collision import CollisionChecker
from prune_eval.errors import PruneEvalError
from prune_eval.methods.cost import Candidates
from prune_eval.plan.result import PlanStatus
from prune_eval.plan.rrtc import RRTCConfig
from prune_eval.robot import Q_READY_RAD


class PlannerName(enum.Enum):
    VAMP = "vamp"  # our vectorized RRT-Connect (the paper's VAMP role)
    OMPL = "ompl"  # OMPL's RRT-Connect through its Python bindings


class SearchMode(enum.Enum):
    """How our RRT-Connect searches (``prune_eval.plan.rrtc.RRTCConfig``)."""

    CONNECT = "connect"  # Kuffner and LaValle's: the trees take turns, the other tree connects
    VAMP = "vamp"  # VAMP's: dynamic domain, tree balancing, the new node's tree connects


SEARCH_SETTINGS = {SearchMode.CONNECT: {},
                   SearchMode.VAMP: {"dynamic_domain": True, "balance": True, "connect_from_new": True}}
"""``RRTCConfig`` settings of each search mode (the domain's radii and the ratio are VAMP's defaults)."""


@dataclass(frozen=True)
class PlannerConfig:
    """name: the planner. timeout_s: the trial's whole planning time, IK and cost included (the
    paper's 30 s). fallback: candidates tried in cost order when planning or the pre-check fails.
    range_rad: RRT-Connect's step. search: how our planner searches (OMPL's RRTConnect has only
    ``connect``)."""

    name: PlannerName = PlannerName.VAMP
    timeout_s: float = 30.0
    fallback: int = 1
    range_rad: float = 1.0
    search: SearchMode = SearchMode.CONNECT

    def __post_init__(self) -> None:
        # a setting given by its value ("vamp") is checked here before validation turns it into the enum
        if PlannerName(self.name) is PlannerName.OMPL and SearchMode(self.search) is not SearchMode.CONNECT:
            raise PruneEvalError(f"planner.search={SearchMode(self.search).value} is our planner's; OMPL's "
                                 f"RRTConnect searches as {SearchMode.CONNECT.value!r}")
        if not (self.timeout_s > 0 and self.range_rad > 0):
            raise PruneEvalError(f"planner.timeout_s and planner.range_rad must be positive, got {self.timeout_s} and "
                                 f"{self.range_rad}")
        if self.fallback < 1:
            raise PruneEvalError(f"planner.fallback must be at least 1, got {self.fallback}")

    def rrtc(self, *, seed: int, timeout_s: float | None = None) -> RRTCConfig:
        """The planner's ``RRTCConfig`` for one plan."""
        return RRTCConfig(range_rad=self.range_rad, seed=seed, timeout_s=self.timeout_s if timeout_s is None else timeout_s,
                          **SEARCH_SETTINGS[SearchMode(self.search)])


@dataclass
class Planned:
    """``chosen``: the candidate planned to (-1: none); ``plan``: its plan, or the last one tried
    (None when no time was left to plan); ``notes``: what happened on the way, for the trace."""

    plan: object | None = None
    chosen: int = -1
    notes: list[str] = field(default_factory=list)


def cheapest(cands: Candidates, fallback: int) -> list[int]:
    """The ``fallback`` cheapest valid candidates, cheapest first."""
    order = np.argsort(cands.cost, kind="stable")[: max(fallback, 1)]
    return [int(i) for i in order[np.isfinite(cands.cost[order])]]


def plan_order(passing: list[int], fallback: list[int]) -> list[int]:
    """The candidates to plan to: those that passed the pre-check first, then the ``fallback``
    ones, which are all there is when none passed."""
    return list(passing) + [i for i in fallback if i not in passing]


def plan_first(config: PlannerConfig, order: list[int], q_goals_rad: np.ndarray, checker: CollisionChecker, *,
               t0: float, seed: int, accept=None, hard_checker: CollisionChecker | None = None) -> Planned:
    """Plan from the ready pose to each candidate of ``order`` in turn until one is found, within
    ``timeout_s`` of ``t0`` (``time.perf_counter()``). A path ``accept(plan)`` refuses is planned
    again on ``hard_checker``."""
    from prune_eval.plan.ompl_rrtc import plan_ompl_rrtc
    from prune_eval.plan.rrtc import plan_rrtc

    planner = plan_rrtc if config.name is PlannerName.VAMP else plan_ompl_rrtc
    rrtc_config = config.rrtc(seed=seed)
    out = Planned()
    for idx in order:
        remaining = config.timeout_s - (time.perf_counter() - t0)
        if remaining <= 0:
            break
        out.plan = planner(checker, Q_READY_RAD, q_goals_rad[idx][None], config=replace(rrtc_config, timeout_s=remaining))
        if out.plan.status is PlanStatus.SOLVED and accept is not None and not accept(out.plan):
            out.notes.append("a path through soft shoots pushed too hard on the model; planned around them")
            cfg = replace(rrtc_config, timeout_s=max(config.timeout_s - (time.perf_counter() - t0), 1e-3))
            out.plan = planner(hard_checker, Q_READY_RAD, q_goals_rad[idx][None], config=cfg)
        if out.plan.status is PlanStatus.SOLVED:
            out.chosen = int(idx)
            break
    return out
