"""Planning results shared by every planner: a status enum and one result dataclass.

Usage::

    if result.status is PlanStatus.SOLVED:
        follow(result.path_rad)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class PlanStatus(enum.Enum):
    SOLVED = "solved"
    TIMEOUT = "timeout"
    INVALID_START = "invalid_start"
    INVALID_GOAL = "invalid_goal"


@dataclass(frozen=True)
class PlanResult:
    """Outcome of one planning query.

    Attributes
    ----------
    status : PlanStatus
    path_rad : (P, 7)
        The simplified collision-free path from the start to the reached goal (empty unless solved).
    raw_path_rad : (P0, 7)
        The planner's path before shortcutting.
    goal_index : int
        Which of the given goals was reached (-1 unless solved).
    iterations : int
    planning_time_s : float
        Wall time of the search alone, as the caller sees it (the Python call, without the shortcutting).
    simplify_time_s : float
    search_time_s : float
        The planner's own clock of the same search, from inside its compiled code: the ends' checks,
        the search and the raw path, without the call's conversions (the span VAMP's
        ``PlanningResult.nanoseconds`` times). NaN for a planner without one (OMPL through Python).
    """

    status: PlanStatus
    path_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    raw_path_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    goal_index: int = -1
    iterations: int = 0
    planning_time_s: float = 0.0
    simplify_time_s: float = 0.0
    search_time_s: float = float("nan")

    @property
    def solved(self) -> bool:
        return self.status is PlanStatus.SOLVED

    @property
    def path_length_rad(self) -> float:
        if len(self.path_rad) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.path_rad, axis=0), axis=1).sum())
