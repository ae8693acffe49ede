"""The seven methods of the paper (DESIGN.md section 5) and ours beyond it, and one trial of a method.

Takes a tree (planning model, optional true model, cuts), a base pose, one cut and a method; gives
a ``TrialResult`` (one row of ``results.parquet``) and a ``TrialTrace`` (what the recording shows).

A trial, for the two-stage methods (Algorithm 2 of the paper): approach poses on the circle of
radius r_a around the cut (or the one pose facing the base), an IK set for each, the cost
L = H + J over all configurations (H infinite when colliding, J = 1 / translational manipulability),
the best configuration q*, a path from the ready pose to q*, then PBS to the cut pose at the same
angle. The elementary methods plan straight to an IK solution of the cut pose, where the target
branch is allowed in the jaw. ``holistic-plus`` also collides against the points the cylinder
model leaves unexplained, dry-runs the approach stage of its candidates (the cheapest of each
angle first) on PyBullet's exact geometry of the planning model before choosing one, widens the
search when none passes, and falls back to the next candidates when planning fails.

Usage::

    config = METHODS["holistic"]
    result, trace = run_trial(tree, base_index=0, cut_index=3, config=config, solvers=Solvers.load(), seed=7)
"""

from __future__ import annotations

import enum
import time
from collections import OrderedDict
from dataclasses import dataclass, field, fields, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from prune_eval.collision import CollisionChecker, World
from prune_eval.errors import PruneEvalError
from prune_eval.plan.result import PlanStatus
from prune_eval.plan.rrtc import RRTCConfig
from prune_eval.plan.smooth import time_parameterize
from prune_eval.poses import BasePoseConfig, base_poses, facing_theta, pose_generating, tilted_normals
from prune_eval.robot import Q_READY_RAD, QDD_MAX_RAD_S2, SHOULDER_HEIGHT_M, load_robot
from prune_eval.scene import Obstacle
from prune_eval.contact import ContactConfig, ContactRule, TouchedPart
from prune_eval.servo import ExecStatus, ServoConfig, offending_contact

# farthest the TCP gets from the shoulder (max over 200k random configurations: 0.993 m); a cut
# farther than that is unreachable from this base
REACH_M = 0.995
# nothing of the robot (links, pruner, spheres) gets farther than this from the shoulder; obstacles
# beyond it are left out of a trial's checker and scene
BODY_REACH_M = 1.3
# candidates (the cheapest of each angle first) whose approach stage holistic-plus dry-runs before giving up
PRECHECK_POOL = 64
PRECHECK_STEPS = 12
REJECTED_SHOWN = 3
"""Colliding IK solutions a trace keeps, for the recording to draw."""
EXACT_PRECHECK_STEPS = 24  # 5 mm of TCP travel a step over the 11 cm approach: twigs are 4 mm and up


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


class PoseMode(enum.Enum):
    CIRCLE = "circle"
    ONE = "one"


class IKMode(enum.Enum):
    FLOW = "ikflow"
    TRACIK = "tracik"
    ANALYTIC = "analytic"  # frankik's closed form over a q7 sweep (prune_eval.ik.analytic); no paper method uses it


class PlannerName(enum.Enum):
    VAMP = "vamp"
    OMPL = "ompl"


@dataclass(frozen=True)
class MethodConfig:
    """Parameters of one method. The paper's choices where it gives them (timeout 30 s); ours elsewhere.

    r_approach_m, r_cut_m: circle radii of approach and cut poses (r_a >= r_c).
    n_theta: angles on the circle. ik_set: IK solutions per approach pose (the flow's, or the
    analytic solver's with ``ik: analytic``).
    tracik_seeds: TRAC-IK calls (random seeds) per pose until one solution is found.
    approach: PBS to the cut pose (two-stage) or plan straight to the cut configuration.
    fallback: candidates tried in cost order when planning or the approach pre-check fails.
    leftovers: collide against unexplained points as well as the cylinders.
    precheck_approach: dry-run the approach stage of the candidates, the cheapest of each angle first; with
    precheck_exact, on PyBullet's exact geometry of the planning model rather than the spheres,
    whose margins (up to 1 cm at the jaw) close the narrow approaches there are.
    widen: when no configuration is valid, or no candidate's approach passes the dry run, search
    again at the angles halfway between, then at all of them on a circle of two thirds of r_a.
    reobserve: in-hand re-observation at the approach pose (``prune_eval.observe``): a frame of a
    ToF camera on the pruner adds the wood the model lacks, the approach is checked again on it,
    and another approach is planned for and driven to when it is blocked.
    soft_diameter_m: under the wrench rule, the planning model's pliable capsules thinner than this
    are soft obstacles (``prune_eval.soft``): the planner passes through them, a candidate's cost
    grows with the force its spheres push them with (refused past the threshold), and a path is
    kept only if it runs on the model's scene under the contact rule, else planned again around
    them; 0 keeps every capsule hard, as the paper's methods do.
    tilt_deg: with ``widen``, after the other searches, the circles whose plane is tilted this far
    out of the branch's normal plane (four of them: both ways about both circle axes), as pruners
    cut a shoot a little off square; 0 keeps every cut pose in the normal plane, as the paper's.
    precheck_servo: confirm each candidate that passes the dry run by running the approach stage's
    servoing itself on the planning model (the execution's controller, steps and rules). The dry
    run's steps stay inside the joint limits and slide along them; the servoing does not.
    contact: the contact rule of execution and of the dry runs (``prune_eval.contact``): ``wrench``,
    the real robot's, by default; ``rigid``, the paper's simulation.
    """

    name: str
    pose_mode: PoseMode = PoseMode.CIRCLE
    ik: IKMode = IKMode.FLOW
    planner: PlannerName = PlannerName.VAMP
    approach: bool = True
    r_approach_m: float = 0.12
    r_cut_m: float = 0.01
    n_theta: int = 16
    ik_set: int = 256
    tracik_seeds: int = 8
    timeout_s: float = 30.0
    fallback: int = 1
    precheck_approach: bool = False
    precheck_exact: bool = False
    widen: bool = False
    precheck_servo: bool = False
    leftovers: bool = False
    reobserve: bool = False
    tilt_deg: float = 0.0
    soft_diameter_m: float = 0.0
    speed_fraction: float = 0.5
    range_rad: float = 1.0
    servo: ServoConfig = field(default_factory=ServoConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)


METHODS: dict[str, MethodConfig] = {
    "ompl-rrtc": MethodConfig("ompl-rrtc", PoseMode.ONE, IKMode.TRACIK, PlannerName.OMPL, approach=False),
    "ompl-rrtc-pbs": MethodConfig("ompl-rrtc-pbs", PoseMode.ONE, IKMode.TRACIK, PlannerName.OMPL),
    "vamp-rrtc": MethodConfig("vamp-rrtc", PoseMode.ONE, IKMode.TRACIK, PlannerName.VAMP, approach=False),
    "vamp-rrtc-pbs": MethodConfig("vamp-rrtc-pbs", PoseMode.ONE, IKMode.TRACIK, PlannerName.VAMP),
    "ae1": MethodConfig("ae1", PoseMode.ONE, IKMode.FLOW, PlannerName.VAMP),
    "ae2": MethodConfig("ae2", PoseMode.CIRCLE, IKMode.TRACIK, PlannerName.VAMP),
    "holistic": MethodConfig("holistic"),
    "holistic-plus": MethodConfig("holistic-plus", fallback=5, precheck_approach=True, precheck_exact=True,
                                  widen=True, precheck_servo=True, leftovers=True, tilt_deg=15.0,
                                  soft_diameter_m=0.012, reobserve=True),
}
PAPER_METHODS = ("ompl-rrtc", "ompl-rrtc-pbs", "vamp-rrtc", "vamp-rrtc-pbs", "ae1", "ae2", "holistic")


def method_config(name: str, **overrides) -> MethodConfig:
    """The named method's config with overrides; a clear error lists the valid names."""
    if name not in METHODS:
        raise PruneEvalError(f"--method must be one of {', '.join(METHODS)}; got {name!r}")
    known = [f.name for f in fields(MethodConfig) if f.name != "name"]
    unknown = sorted(set(overrides) - set(known))
    if unknown:
        raise PruneEvalError(f"unknown method setting(s) {', '.join(unknown)}; valid ones are {', '.join(known)}")
    return replace(METHODS[name], **overrides)


def method_from_dict(data: dict) -> MethodConfig:
    """A method config as ``config.json`` stores it (enums as their values), rebuilt and type-checked."""
    import pydantic

    if "contact" not in data:
        # a run from before the contact rule existed: every touch was a collision
        data = {**data, "contact": {"rule": ContactRule.RIGID.value}}
    try:
        return pydantic.TypeAdapter(MethodConfig).validate_python(data)
    except pydantic.ValidationError as exc:
        first = exc.errors()[0]
        raise PruneEvalError(f"method config: {'.'.join(map(str, first['loc']))}: {first['msg']}") from exc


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
        lo, hi = self.crown_box(config.crown_quantile)
        return base_poses(lo, hi, config, ground_z_m=self.planning.ground_z_m)


@dataclass
class TrialResult:
    """One row of ``results.parquet`` (DESIGN.md section 4), failure as an enum."""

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


class Solvers:
    """The IK solvers a worker loads once: our flow (shipped weights) and TRAC-IK."""

    def __init__(self, weights: str | None = None) -> None:
        from prune_eval.ik.solvers import TracIKSolver

        self.weights = weights
        self._flow = None
        self._analytic = None
        self.tracik = TracIKSolver(timeout_s=0.005)

    @property
    def flow(self):
        """The flow solver, loaded on first use (the TRAC-IK methods never need it)."""
        if self._flow is None:
            from prune_eval.ik.flow import WEIGHTS_PATH, load_flow
            from prune_eval.ik.solvers import FlowSolver

            self._flow = FlowSolver(load_flow(Path(self.weights) if self.weights else WEIGHTS_PATH))
        return self._flow

    @property
    def analytic(self):
        """The analytic solver, made on first use."""
        if self._analytic is None:
            from prune_eval.ik.analytic import AnalyticSolver

            self._analytic = AnalyticSolver()
        return self._analytic

    @classmethod
    @lru_cache(maxsize=2)
    def load(cls, weights: str | None = None) -> Solvers:
        return cls(weights)


def _exec_failure(status: ExecStatus) -> Failure:
    return {ExecStatus.JOINT_LIMIT: Failure.JOINT_LIMIT, ExecStatus.VELOCITY_LIMIT: Failure.VELOCITY_LIMIT,
            ExecStatus.COLLISION: Failure.COLLISION, ExecStatus.NOT_CONVERGED: Failure.NOT_CONVERGED,
            ExecStatus.MISSED_CUT: Failure.MISSED_CUT}.get(status, Failure.NONE)


def _plan_failure(status: PlanStatus | None) -> Failure:
    """The failure of a trial whose planning ended with ``status`` (None: no time was left to plan)."""
    return {PlanStatus.INVALID_START: Failure.INVALID_START,
            PlanStatus.INVALID_GOAL: Failure.INVALID_GOAL}.get(status, Failure.PLAN_TIMEOUT)


def _approach_precheck(free, q: np.ndarray, T_base_cut: np.ndarray, robot, steps: int = PRECHECK_STEPS,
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


@dataclass
class _Candidates:
    """Approach and cut poses on the circle, and the IK set of each with its cost L = H + J.

    ``pose_idx[i]`` is the pose (row of ``thetas``, ``T_app``, ``T_cut``) of configuration i.
    """

    thetas: np.ndarray
    T_app: np.ndarray
    T_cut: np.ndarray
    q_rad: np.ndarray
    pose_idx: np.ndarray
    manipulability: np.ndarray
    cost: np.ndarray

    def extended(self, more: _Candidates) -> _Candidates:
        return _Candidates(np.concatenate([self.thetas, more.thetas]), np.concatenate([self.T_app, more.T_app]),
                           np.concatenate([self.T_cut, more.T_cut]), np.vstack([self.q_rad, more.q_rad]),
                           np.concatenate([self.pose_idx, more.pose_idx + len(self.thetas)]),
                           np.concatenate([self.manipulability, more.manipulability]),
                           np.concatenate([self.cost, more.cost]))


def sub_seed(seed: int, *keys: int) -> int:
    """A seed of its own for each (seed, keys): the poses of a round, each try of a pose and each
    widening round draw from streams that never overlap (plain offsets did: round 1's first tries
    repeated round 0's second)."""
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1)[0] & 0x7FFFFFFF)


def _candidates(cut: Cut, thetas: np.ndarray, r_approach_m: float, config: MethodConfig, solvers: Solvers,
                T_base_world: np.ndarray, goal_checker: CollisionChecker, seed: int,
                normal: np.ndarray | None = None, *, soft=None) -> _Candidates:
    """Lines 1-8 of Algorithm 2: poses at the angles (on the circle normal to ``normal``, the cut's
    own by default), an IK set for each goal pose, and the cost; with ``soft`` obstacles
    (``prune_eval.soft``), each valid configuration's cost is multiplied by its push force's
    factor (infinite past the contact threshold)."""
    robot = load_robot()
    normal = cut.normal if normal is None else normal
    T_app = pose_generating(cut.position_m, normal, r_approach_m, thetas)
    T_cut = pose_generating(cut.position_m, normal, config.r_cut_m, thetas)
    T_b = T_base_world @ (T_app if config.approach else T_cut)
    if config.ik is IKMode.FLOW:
        sets = solvers.flow.solve_poses(T_b, config.ik_set, seed=seed)
    elif config.ik is IKMode.ANALYTIC:
        sets = [solvers.analytic.solve(T_b[k], config.ik_set, seed=sub_seed(seed, k, 0)) for k in range(len(T_b))]
    else:
        sets = []
        for k in range(len(T_b)):
            res = solvers.tracik.solve(T_b[k], 1, seed=sub_seed(seed, k, 0))
            if len(res) == 0:
                res = solvers.tracik.solve(T_b[k], config.tracik_seeds, seed=sub_seed(seed, k, 1))
                res = type(res)(res.q_rad[:1], res.position_error_m[:1], res.angle_error_rad[:1])
            sets.append(res)
    q_all = [res.q_rad for res in sets]
    pose_of = [np.full(len(res), k) for k, res in enumerate(sets)]
    q = np.vstack(q_all) if q_all else np.zeros((0, 7))
    pose_idx = np.concatenate(pose_of).astype(np.int64) if pose_of else np.zeros(0, np.int64)
    if len(q) == 0:
        return _Candidates(thetas, T_app, T_cut, q, pose_idx, np.zeros(0), np.zeros(0))
    valid = goal_checker.valid(q)
    manip = robot.manipulability(q)
    cost = np.where(valid, 1.0 / np.maximum(manip, 1e-12), np.inf)
    if soft is not None and valid.any():
        cost[valid] *= soft.cost_factor(soft.push_force_n(q[valid]))
    return _Candidates(thetas, T_app, T_cut, q, pose_idx, manip, cost)


def _show(trace: TrialTrace, cands: _Candidates, checker: CollisionChecker, cut_checker: CollisionChecker) -> None:
    trace.approach_poses, trace.cut_poses = cands.T_app, cands.T_cut
    trace.approach_valid = checker.tool_free(cands.T_app)
    trace.cut_valid = cut_checker.tool_free(cands.T_cut)
    trace.rejected_q_rad = cands.q_rad[~np.isfinite(cands.cost)][:REJECTED_SHOWN]


def _dry_run(cands: _Candidates, first: int, free, T_base_world: np.ndarray, robot, steps: int,
             config: MethodConfig, wanted: int, confirm=None) -> list[int]:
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
        if (_approach_precheck(free, cands.q_rad[idx], T_base_world @ T_world_cut, robot, steps, config.servo)
                and (confirm is None or confirm(cands.q_rad[idx], T_world_cut))):
            passing.append(idx)
    return passing


def _execute_reobserving(scene, traj, cands: _Candidates, chosen: int, cut: Cut, model: World, exec_world: World,
                         exec_target: set[int], model_target: set[int], soft, config: MethodConfig,
                         result: TrialResult, trace: TrialTrace, seed: int):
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

    robot = load_robot()
    T_world_base = scene.T_world_base
    tracker = ContactTracker(scene.world, config.contact, frozenset(exec_target), cut.position_m,
                             config.servo.allowed_radius_m)
    rules = dict(target_capsules=exec_target, config=config.servo, contact=config.contact, tracker=tracker)
    moving = execute(scene, traj, None, cut.position_m, **rules)
    if moving.status not in (ExecStatus.SUCCESS, ExecStatus.MISSED_CUT):  # MISSED_CUT: not at the cut yet, as planned
        return moving, chosen
    q_a = moving.q_rad[-1]
    # the ray-cast scene of the true tree is the same for every trial of this tree and base pose
    camera_scene = _cached("camera-scene", exec_world, T_world_base, lambda: ray_cast_scene(exec_world))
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
            confirm = servo_dry_run(seen_scene, seen_target, cut.position_m, config.servo, config.contact)
            if not confirm(q_a, cands.T_cut[k]):
                # blocked by what the camera saw: another candidate whose approach passes on that model
                checker = CollisionChecker(seen_model, T_world_base)
                if soft is not None:  # the soft shoots stay soft for the planner, as before
                    checker = checker.ignoring(np.concatenate([soft.mask, np.zeros(len(extra), bool)]))
                T_base_world = np.linalg.inv(T_world_base)
                others = replace(cands, cost=np.where(checker.valid(cands.q_rad), cands.cost, np.inf))
                others.cost[chosen] = np.inf
                free = exact_step_free(seen_scene, seen_target, cut.position_m, config.servo, config.contact)
                passing = _dry_run(others, 0, free, T_base_world, robot, EXACT_PRECHECK_STEPS, config, 1, confirm)
                trace.message = "; ".join(m for m in (trace.message, f"the in-hand camera saw {len(extra)} "
                                                      "pieces of wood the model lacked, blocking the approach") if m)
                if passing:
                    plan = plan_rrtc(checker, q_a, cands.q_rad[passing[0]][None],
                                     config=RRTCConfig(range_rad=config.range_rad, seed=sub_seed(seed, 78),
                                                       timeout_s=config.timeout_s))
                    if plan.status is PlanStatus.SOLVED:
                        result.replanned = True
                        trace.message += "; replanned to another approach"
                        detour = execute(scene, _timed(plan.path_rad, robot, config), None, cut.position_m, **rules)
                        moving = moving.then(detour)
                        chosen = passing[0]
                        if detour.status not in (ExecStatus.SUCCESS, ExecStatus.MISSED_CUT):
                            return moving, chosen
                        q_a, k = moving.q_rad[-1], int(cands.pose_idx[chosen])
    approach = execute(scene, None, cands.T_cut[k], cut.position_m, q_start=q_a, **rules)
    return moving.then(approach), chosen


def _timed(path_rad: np.ndarray, robot, config: MethodConfig):
    """A planned path timed as execution runs it: 20 ms samples at the method's share of the limits."""
    return time_parameterize(path_rad, robot.qd_max_rad_s, QDD_MAX_RAD_S2, dt_s=0.02, speed_fraction=config.speed_fraction)


def _describe(result: TrialResult, trace: TrialTrace, cands: _Candidates, chosen: int, cut: Cut) -> None:
    """The chosen candidate's angle, cut-plane tilt and manipulability into the result and trace."""
    k = int(cands.pose_idx[chosen])
    result.theta_rad = float(cands.thetas[k])
    # the cut pose's x axis is the normal of its circle (pose_generating): its angle to the cut's normal
    x = cands.T_cut[k][:3, 0]
    result.cut_tilt_rad = float(np.arccos(np.clip(abs(x @ cut.normal) / np.linalg.norm(cut.normal), 0.0, 1.0)))
    result.manipulability = float(cands.manipulability[chosen])
    trace.q_chosen = cands.q_rad[chosen]


def _path_pushes_ok(plan, scene, target: set[int], cut_point_m: np.ndarray, robot, config: MethodConfig) -> bool:
    """Whether the planned path, timed as execution times it, runs on the planning model's scene
    under the contact rule without a collision (the soft shoots it passes pushed below the threshold)."""
    from prune_eval.servo import execute

    ex = execute(scene, _timed(plan.path_rad, robot, config), None, cut_point_m, target_capsules=target,
                 config=config.servo, contact=config.contact)
    return ex.status is not ExecStatus.COLLISION


def _wider(thetas: np.ndarray, config: MethodConfig, normal: np.ndarray):
    """The searches ``widen`` adds, in order, when no candidate's approach passes, as (angles, r_a,
    cut normal): the angles halfway between the first ones at the same radius, then all of them at
    two thirds of the radius; with ``tilt_deg``, then all of them at r_a on each of the four
    circles whose plane is tilted that far out of the branch's normal plane."""
    step = 2 * np.pi / max(len(thetas), 1)
    between = thetas + step / 2
    both = np.concatenate([thetas, between])
    yield between, config.r_approach_m, normal
    yield both, config.r_approach_m * 2 / 3, normal
    if config.tilt_deg > 0:
        for tilted in tilted_normals(normal, np.radians(config.tilt_deg)):
            yield both, config.r_approach_m, tilted


def angle_diverse_order(cost: np.ndarray, theta_idx: np.ndarray) -> np.ndarray:
    """Finite-cost candidates: the cheapest of every angle (cheapest angle first), then every angle's
    second cheapest, and so on.

    The candidates of one angle share its approach corridor, so a dry run in plain cost order can
    spend its whole pool on the two or three angles whose wood blocks the way.
    """
    finite = np.flatnonzero(np.isfinite(cost))
    by_cost = finite[np.argsort(cost[finite], kind="stable")]
    rank = np.empty(len(by_cost), np.int64)
    seen: dict[int, int] = {}
    for n, i in enumerate(by_cost):
        k = int(theta_idx[i])
        rank[n] = seen.get(k, 0)
        seen[k] = rank[n] + 1
    return by_cost[np.argsort(rank, kind="stable")]


_CACHE: OrderedDict = OrderedDict()
CACHE_PER_KIND = 2
"""Checkers and scenes kept per kind: the trials of one (tree, base) pose follow each other."""


def _cached(kind: str, world: World, T_world_base: np.ndarray, make):
    """One checker or scene per (world, base pose), keyed by their content, so that another tree
    (another dataset or version with the same tree id, a Ray worker's next task) never gets it."""
    key = (kind, world.digest, np.ascontiguousarray(T_world_base, dtype=np.float64).tobytes())
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    same_kind = [k for k in _CACHE if k[0] == kind]
    for old in same_kind[: max(len(same_kind) - CACHE_PER_KIND + 1, 0)]:
        stale = _CACHE.pop(old)
        if hasattr(stale, "close"):
            stale.close()
    _CACHE[key] = make()
    return _CACHE[key]


def _checker(world: World, T_world_base: np.ndarray) -> CollisionChecker:
    return _cached("checker", world, T_world_base, lambda: CollisionChecker(world, T_world_base))


def _scene(world: World, T_world_base: np.ndarray, kind: str = "scene"):
    """The PyBullet scene of a world (``kind``: "scene" for execution, "plan-scene" for the model)."""
    from prune_eval.scene import Scene

    return _cached(kind, world, T_world_base, lambda: Scene(world, T_world_base))


def run_trial(tree: TreeModel, base_index: int, cut_index: int, config: MethodConfig, solvers: Solvers, *,
              seed: int, execute_trial: bool = True) -> tuple[TrialResult, TrialTrace]:
    """Plan and execute one cut from one base pose with one method."""
    from prune_eval.plan.ompl_rrtc import plan_ompl_rrtc
    from prune_eval.plan.rrtc import plan_rrtc

    robot = load_robot()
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
    world = tree.planning.around(shoulder, BODY_REACH_M)
    if config.leftovers and len(tree.leftover_points_m):
        world = world.with_points(tree.leftover_points_m)
    # the checker and the model's PyBullet scene are built before the clock starts: on a cache miss
    # (the first trial of a pose) their construction is set-up, not planning
    checker = _checker(world, T_world_base)
    soft = None
    if config.soft_diameter_m > 0 and config.contact.rule is ContactRule.WRENCH:
        from prune_eval.soft import SoftObstacles

        soft = _cached(f"soft-{config.soft_diameter_m}-{config.contact}", world, T_world_base,
                       lambda: SoftObstacles(world, T_world_base, config.contact, config.soft_diameter_m))
        soft = soft if len(soft.index) else None
    # the planner passes through soft capsules; the model's scene still holds them for the dry runs
    plan_checker = checker.ignoring(soft.mask) if soft is not None else checker
    dry_run_scene = (config.precheck_approach and config.approach and (config.precheck_exact or config.precheck_servo)
                     or soft is not None)
    model_scene = _scene(world, T_world_base, kind="plan-scene") if dry_run_scene else None
    if config.ik is IKMode.FLOW:
        solvers.flow  # noqa: B018 (loaded once per worker: set-up, not planning, like the checker)
    t0 = time.perf_counter()
    target = world.cut_branch(cut.position_m)
    model_target = set(np.flatnonzero(target).tolist())
    cut_checker = plan_checker.ignoring(target)
    if config.pose_mode is PoseMode.CIRCLE:
        thetas = np.linspace(-np.pi, np.pi, config.n_theta, endpoint=False)
    else:
        thetas = np.array([facing_theta(cut.position_m, cut.normal, T_world_base[:3, 3])])
    T_base_world = np.linalg.inv(T_world_base)
    goal_checker = plan_checker if config.approach else cut_checker
    cands = _candidates(cut, thetas, config.r_approach_m, config, solvers, T_base_world, goal_checker, seed, soft=soft)
    # the searches that widening adds: first when no configuration is valid at all, then (below)
    # when no candidate's approach passes the dry run
    wider = iter(_wider(thetas, config, cut.normal) if config.widen else ())
    rounds = 0
    while not np.isfinite(cands.cost).any():
        search = next(wider, None)
        if search is None:
            break
        rounds += 1
        more_thetas, r_a, normal = search
        cands = cands.extended(_candidates(cut, more_thetas, r_a, config, solvers, T_base_world, goal_checker,
                                           sub_seed(seed, 1000 + rounds), normal, soft=soft))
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
    order = np.argsort(cands.cost, kind="stable")[: max(config.fallback, 1)]
    order = order[np.isfinite(cands.cost[order])]
    plan = None
    chosen = -1
    rrtc_config = RRTCConfig(range_rad=config.range_rad, seed=seed)
    candidates = [int(i) for i in order]
    if config.precheck_approach and config.approach:
        if config.precheck_exact:
            free = exact_step_free(model_scene, model_target, cut.position_m, config.servo, config.contact)
            steps = EXACT_PRECHECK_STEPS
        else:
            free, steps = cut_checker.valid_motion, PRECHECK_STEPS
        confirm = (servo_dry_run(model_scene, model_target, cut.position_m, config.servo, config.contact)
                   if config.precheck_servo else None)
        # a servoing dry run costs about 0.2 s, and planning nearly always succeeds on the first candidate
        wanted = 1 if confirm else max(config.fallback, 1)
        passing = _dry_run(cands, 0, free, T_base_world, robot, steps, config, wanted, confirm)
        shown = rounds
        for more_thetas, r_a, normal in wider:
            if passing:
                break
            rounds += 1
            more = _candidates(cut, more_thetas, r_a, config, solvers, T_base_world, goal_checker,
                               sub_seed(seed, 1000 + rounds), normal, soft=soft)
            first = len(cands.q_rad)
            cands = cands.extended(more)
            passing = _dry_run(cands, first, free, T_base_world, robot, steps, config, wanted, confirm)
        if rounds > shown:
            _show(trace, cands, plan_checker, cut_checker)
            result.ik_solutions = len(cands.q_rad)
            result.valid_configs = int(np.isfinite(cands.cost).sum())
        # the passing candidates first, then the cheapest ones, which are all there is when none passes
        candidates = passing + [i for i in candidates if i not in passing]
        widened = f", the search widened {rounds} times" if rounds else ""
        if passing:
            trace.message = f"a dry run passed{widened}" if rounds else ""
        else:
            trace.message = f"no candidate passed the approach dry run{widened}; tried the cheapest"
    for idx in candidates:
        remaining = config.timeout_s - (time.perf_counter() - t0)
        if remaining <= 0:
            break
        cfg = replace(rrtc_config, timeout_s=remaining)
        planner = plan_rrtc if config.planner is PlannerName.VAMP else plan_ompl_rrtc
        plan = planner(plan_checker if config.approach else cut_checker, Q_READY_RAD, cands.q_rad[idx][None], config=cfg)
        if plan.status is PlanStatus.SOLVED and soft is not None and not _path_pushes_ok(
                plan, model_scene, model_target, cut.position_m, robot, config):
            # the path through the soft shoots pushes them past the threshold on the model: plan
            # this candidate again with every capsule hard
            trace.message = "; ".join(m for m in (trace.message, "a path through soft shoots pushed too hard on the "
                                                  "model; planned around them") if m)
            cfg = replace(rrtc_config, timeout_s=max(config.timeout_s - (time.perf_counter() - t0), 1e-3))
            hard = checker if config.approach else checker.ignoring(target)
            plan = planner(hard, Q_READY_RAD, cands.q_rad[idx][None], config=cfg)
        if plan.status is PlanStatus.SOLVED:
            chosen = int(idx)
            break
    result.planning_time_s = time.perf_counter() - t0
    if chosen < 0:
        result.failure = _plan_failure(plan.status if plan else None)
        trace.message = f"planning failed ({plan.status.value if plan else 'no time left'})"
        return result, trace
    k = int(cands.pose_idx[chosen])
    T_cut = cands.T_cut
    result.planning_success = result.planning_time_s <= config.timeout_s
    _describe(result, trace, cands, chosen, cut)
    result.path_length_rad = plan.path_length_rad
    trace.path_rad = plan.path_rad
    if not result.planning_success:
        result.failure = Failure.PLAN_TIMEOUT
        return result, trace
    if not execute_trial:
        return result, trace
    from prune_eval.servo import execute

    traj = _timed(plan.path_rad, robot, config)
    exec_world = tree.execution.around(shoulder, BODY_REACH_M)
    exec_target = set(np.flatnonzero(exec_world.cut_branch(cut.position_m)).tolist())
    scene = _scene(exec_world, T_world_base)
    if config.reobserve and config.approach:
        ex, chosen = _execute_reobserving(scene, traj, cands, chosen, cut, world, exec_world, exec_target,
                                          model_target, soft, config, result, trace, seed)
        k = int(cands.pose_idx[chosen])
        _describe(result, trace, cands, chosen, cut)
    else:
        ex = execute(scene, traj, T_cut[k] if config.approach else None, cut.position_m,
                     target_capsules=exec_target, config=config.servo, contact=config.contact)
    if not config.approach and ex.status is ExecStatus.SUCCESS:
        # straight to the cut configuration: the end pose is the cut pose up to the IK tolerance
        final = robot.tcp_pose(ex.q_rad[-1], T_world_base)[0]
        from prune_eval.servo import cut_in_jaw, pose_error

        e = pose_error(final, T_cut[k])
        result.final_position_error_m = float(np.linalg.norm(e[:3]))
        result.final_angle_error_rad = float(np.linalg.norm(e[3:]))
        ok = cut_in_jaw(final, cut.position_m)
    else:
        result.final_position_error_m = ex.final_position_error_m
        result.final_angle_error_rad = ex.final_angle_error_rad
        ok = ex.success
    result.execution_time_s = float(ex.t_s[-1]) if len(ex.t_s) else 0.0
    result.failure = Failure.NONE if ok else (_exec_failure(ex.status) if ex.status is not ExecStatus.SUCCESS
                                              else Failure.MISSED_CUT)
    off_wood = result.cut_on_true_wood is False
    if ok and off_wood:
        # executed as planned, but the cut the dataset defined is not on the tree's wood: the
        # reconstruction or the cut defining put it where nothing is to cut
        ok = False
        result.failure = Failure.MISSED_CUT
        trace.message = "; ".join(m for m in (trace.message, "the defined cut lies off the true wood") if m)
    result.overall_success = ok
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
            gap_mm = world.distance_m(np.asarray(ex.contact.position_world)) * 1e3
            contact += f"; the planning model's surface is {gap_mm:.0f} mm from there"
        contact += ")"
    note = f"; {trace.message}" if trace.message else ""
    trace.message = f"{'success' if ok else result.failure.value}{contact}{note}"
    return result, trace
