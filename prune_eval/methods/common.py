"""What a trial takes and gives: the tree and its cuts, the result row, the trace, the failure classes.

Takes nothing; gives the data types every stage of a trial shares: ``TreeModel`` (planning model,
true model, cuts), ``Cut``, ``TrialResult`` (one row of ``results.parquet``, DESIGN.md section 4),
``TrialTrace`` (what the recording shows), ``Failure`` (a trial's class) and ``sub_seed`` (the
trial's independent random streams).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from prune_eval.collision import World
from prune_eval.contact import TouchedPart
from prune_eval.poses import BasePoseConfig, base_poses, clear_of_wood


class Failure(enum.Enum):
    NONE = "none"
    NO_IK = "no_ik"
    NO_VALID_CONFIG = "no_valid_config"
    PLAN_TIMEOUT = "plan_timeout"
    JOINT_LIMIT = "joint_limit"
    VELOCITY_LIMIT = "velocity_limit"
    COLLISION = "collision"
    NOT_CONVERGED = "not_converged"
    MISSED_CUT = "missed_cut"  # the servoing converged, but the cut point is not in the jaw
    INVALID_START = "invalid_start"  # the ready pose collides where the robot stands
    INVALID_GOAL = "invalid_goal"  # no candidate configuration is valid for the planner's checker
    UNREACHABLE = "unreachable"
    ERROR = "error"  # the trial's code raised: the run records it and goes on


@dataclass(frozen=True)
class Cut:
    position_m: np.ndarray
    normal: np.ndarray
    radius_m: float


@dataclass
class TreeModel:
    """One tree as the evaluator sees it (local frame of the dataset, metres).

    ``planning`` is the reconstructed model the planner collides against; ``truth`` (synthetic
    trees) is what execution collides against; ``leftover_points_m`` are points no cylinder explains;
    ``cut_on_true_wood`` (C,) bool, where there is a truth, says which cuts lie on its wood (a cut
    off it is still a trial, and fails as ``missed_cut`` however well it is executed).
    """

    tree_id: str
    planning: World
    cuts: list[Cut]
    truth: World | None = None
    leftover_points_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cut_on_true_wood: np.ndarray | None = None
    _bases: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def execution(self) -> World:
        return self.truth if self.truth is not None else self.planning

    def extent_aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box of the tree being pruned.

        A scanned orchard tree's model often holds some of its neighbours' wood; the tree being
        pruned is the one with the cuts, so the box covers the capsules within a horizontal radius
        of the cuts' centre (the farthest cut plus 0.3 m), from the ground up.
        """
        caps = self.planning.capsules
        if not self.cuts:
            return self.planning.aabb_m
        pos = np.array([c.position_m for c in self.cuts])
        centre = np.median(pos[:, :2], axis=0)
        radius = float(np.linalg.norm(pos[:, :2] - centre, axis=1).max()) + 0.3
        ends = caps[:, :6].reshape(-1, 3)
        near = np.linalg.norm(ends[:, :2] - centre, axis=1) <= radius
        lo, hi = ends[near].min(0), ends[near].max(0)
        lo[2] = min(lo[2], self.planning.ground_z_m)
        return lo, hi

    def crown_box(self, quantile: float = BasePoseConfig.crown_quantile) -> tuple[np.ndarray, np.ndarray]:
        """The box the base poses stand around: on the horizontal axes, the ``quantile`` and
        ``1 - quantile`` quantiles of the capsule ends in ``extent_aabb`` (so that one long branch
        does not push the robot away from the crown); vertically, the whole of it."""
        lo, hi = self.extent_aabb()
        ends = self.planning.capsules[:, :6].reshape(-1, 3)
        inside = ends[((ends >= lo) & (ends <= hi)).all(axis=1)]
        if quantile <= 0 or len(inside) < 2:
            return lo, hi
        qlo, qhi = np.quantile(inside[:, :2], [quantile, 1 - quantile], axis=0)
        # a box too thin to face (every end on one line) keeps the full extent on that axis
        thin = qhi - qlo < 1e-6
        return np.append(np.where(thin, lo[:2], qlo), lo[2]), np.append(np.where(thin, hi[:2], qhi), hi[2])

    def bases(self, config: BasePoseConfig = BasePoseConfig()) -> np.ndarray:
        """(8, 4, 4) T_world_base: the layout around the crown box, each pose moved back until the
        robot's ready pose is clear of the planning model's wood (``poses.clear_of_wood``);
        computed once per config."""
        if config not in self._bases:
            lo, hi = self.crown_box(config.crown_quantile)
            laid_out = base_poses(lo, hi, config, ground_z_m=self.planning.ground_z_m)
            self._bases[config] = clear_of_wood(laid_out, self.planning, config)
        return self._bases[config].copy()


@dataclass
class TrialResult:
    """One row of ``results.parquet`` (DESIGN.md section 4), failure as an enum.

    The stage times are wall seconds: ``ik_time_s``, ``cost_time_s`` and ``precheck_time_s`` over
    all searches, ``planner_time_s`` of the planner stage (its checks of soft paths included);
    ``planning_time_s`` is all of them and the trial's bookkeeping, from the clock's start to a
    plan; ``execution_wall_s`` is what the executor took to simulate (NaN when nothing ran), against
    ``execution_time_s``, the robot's time.
    """

    tree_id: str
    base_pose: int
    cut_id: int
    method: str
    seed: int
    reachable: bool = True
    cut_on_true_wood: bool | None = None
    planning_success: bool = False
    overall_success: bool = False
    failure: Failure = Failure.NONE
    planning_time_s: float = float("nan")
    ik_solutions: int = 0
    valid_configs: int = 0
    theta_rad: float = float("nan")
    cut_tilt_rad: float = float("nan")
    manipulability: float = float("nan")
    path_length_rad: float = float("nan")
    execution_time_s: float = float("nan")
    final_position_error_m: float = float("nan")
    final_angle_error_rad: float = float("nan")
    max_contact_force_n: float = float("nan")
    touched_part: TouchedPart = TouchedPart.NONE
    reobserved_points: int = 0
    replanned: bool = False
    ik_time_s: float = 0.0
    cost_time_s: float = 0.0
    precheck_time_s: float = 0.0
    planner_time_s: float = 0.0
    execution_wall_s: float = float("nan")

    def row(self) -> dict:
        d = dict(self.__dict__)
        d["failure"] = self.failure.value
        d["touched_part"] = self.touched_part.value
        return d


@dataclass
class TrialTrace:
    """What the recording shows of a trial: candidates, the choice, the path and the execution.

    ``cut_position_m`` and ``cut_normal`` (3,) are the trial's cut, ``q_start_rad`` (7,) the start
    of planning; ``rejected_q_rad`` (R, 7) a few IK solutions rejected as colliding; where execution
    stopped on a contact, ``contact_world_m`` (3,) is its point (NaN otherwise), ``contact_text``
    names both bodies and ``contact_depth_m`` is the penetration, ``contact_force_n`` the external
    force then (NaN where the contact rule models none: rigid wood, ground, stand, self);
    ``touch_world_m`` (K, 3), ``touch_force_n`` (K,) and ``touch_text`` (K,) are every touch of the
    execution at its largest force, ``exec_force_n`` the external force at each executed sample;
    ``seen_world_m`` (K, 3) the wood the in-hand camera saw that the model lacked.
    """

    T_world_base: np.ndarray
    cut_position_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    cut_normal: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    q_start_rad: np.ndarray = field(default_factory=lambda: np.full(7, np.nan))
    rejected_q_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    contact_world_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    contact_depth_m: float = float("nan")
    contact_text: str = ""
    contact_force_n: float = float("nan")
    touch_world_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    touch_force_n: np.ndarray = field(default_factory=lambda: np.zeros(0))
    touch_text: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype="<U1"))
    approach_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    approach_valid: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    cut_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    cut_valid: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    q_chosen: np.ndarray | None = None
    path_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    exec_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    exec_q_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    exec_force_n: np.ndarray = field(default_factory=lambda: np.zeros(0))
    seen_world_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    message: str = ""


def sub_seed(seed: int, *keys: int) -> int:
    """A seed of its own for each (seed, keys): the poses of a round, each try of a pose and each
    widening round draw from streams that never overlap (plain offsets did: round 1's first tries
    repeated round 0's second)."""
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1)[0] & 0x7FFFFFFF)
