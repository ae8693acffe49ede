"""Execution in PyBullet: follow a timed path (moving stage), then position-based servoing to the cut.

Takes a ``Scene`` (the world execution collides against: the true tree where one exists), a timed
trajectory, the cut pose and cut point; gives an ``ExecutionResult`` that says whether the cut
point ended inside the jaw or why not, as the paper classifies failures: a joint limit, a joint
velocity limit (which also catches singularities, where J^+ blows up), a collision, or no
convergence within the time limit. Which touches are collisions is the contact rule's
(``prune_eval.contact``): under ``wrench`` a pliable branch may be pushed until the external
force passes the threshold, under ``rigid`` every touch is one; under both the pruner may touch
the branch being cut (the ``target_capsules``, normally ``World.cut_branch``) within
``allowed_radius_m`` of the cut.

Position-based servoing (Haviland and Corke): q_dot = J(q)^+ K e, K = diag(k_t, k_t, k_t, k_r,
k_r, k_r), e the 6-D pose error (translation, and rotation as angle-axis), with the commanded TCP
speed capped. The robot is moved kinematically (joint states set every ``dt_s``), so execution is
deterministic.

Usage::

    result = execute(scene, trajectory, T_world_cut, cut_point_world, target_capsules=ids)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace

import numpy as np

from prune_eval.contact import ContactConfig, ContactTracker, Touch, TouchedPart
from prune_eval.plan.smooth import Trajectory
from prune_eval.robot import JAW_HALF_DEPTH_M, JAW_HALF_GAP_M, JAW_HALF_THICKNESS_M, load_robot
from prune_eval.scene import Contact, Scene


class ExecStatus(enum.Enum):
    SUCCESS = "success"
    JOINT_LIMIT = "joint_limit"
    VELOCITY_LIMIT = "velocity_limit"
    COLLISION = "collision"
    NOT_CONVERGED = "not_converged"
    MISSED_CUT = "missed_cut"


@dataclass(frozen=True)
class ServoConfig:
    """Gains and limits of the approaching stage (the paper gives none; these are ours)."""

    k_t: float = 2.0
    k_r: float = 2.0
    max_speed_m_s: float = 0.1
    max_angular_rad_s: float = 0.6
    dt_s: float = 0.01
    timeout_s: float = 8.0
    position_tolerance_m: float = 0.002
    angle_tolerance_rad: float = 0.02
    damping: float = 1e-4
    allowed_radius_m: float = 0.05
    max_sweep_m: float = 0.004
    """Contacts are checked between samples too, so that no point of the robot moves more than this
    between two checks: the thinnest twigs are 4 mm thick, and a 20 ms sample of the moving stage
    moves link frames 9-31 mm."""


LINK_REACH_M = 0.35
"""How far a point of a link lies from its frame's origin at most: the bound of how far a rotation
moves it (the sweep is |frame origin's move| + angle * LINK_REACH_M)."""


def sweep_m(robot, q0: np.ndarray, q1: np.ndarray, T_world_base: np.ndarray) -> float:
    """An upper bound of how far any point of the robot moves from ``q0`` to ``q1``, m (frames'
    origins and rotations; linear in between, as the interpolation is)."""
    from scipy.spatial.transform import Rotation

    f = robot.fk(np.vstack([q0, q1]), T_world_base)
    move = np.linalg.norm(f[1, :, :3, 3] - f[0, :, :3, 3], axis=1)
    angle = Rotation.from_matrix(np.einsum("fij,fkj->fik", f[1, :, :3, :3], f[0, :, :3, :3])).magnitude()
    return float((move + angle * LINK_REACH_M).max())


@dataclass(frozen=True)
class ExecutionResult:
    """What happened when the plan ran.

    ``t_s``, ``q_rad``, ``qd_rad_s``: the executed samples of both stages; ``approach_start``: index
    where the approaching stage began (len(t_s) without one); ``contact``: the offending contact,
    ``contact_part`` what it touched and ``contact_force_n`` the external force then (NaN where the
    rule models none); ``force_n``: the external force at each sample; ``max_contact_force_n`` the
    largest over the execution (its checks between samples included); ``touches``: every touch,
    at its largest force; ``contact_by_force``: the stop came from the summed force passing the
    threshold (the wrench rule), not from a touch of rigid wood or a rigid-rule touch.
    """

    status: ExecStatus
    t_s: np.ndarray
    q_rad: np.ndarray
    qd_rad_s: np.ndarray
    approach_start: int
    final_position_error_m: float
    final_angle_error_rad: float
    cut_in_jaw: bool
    contact: Contact | None = None
    converge_time_s: float = float("nan")
    contact_part: TouchedPart = TouchedPart.NONE
    contact_force_n: float = float("nan")
    contact_by_force: bool = False
    force_n: np.ndarray = field(default_factory=lambda: np.zeros(0))
    max_contact_force_n: float = 0.0
    touches: tuple[Touch, ...] = ()

    @property
    def success(self) -> bool:
        return self.status is ExecStatus.SUCCESS

    def then(self, later: ExecutionResult) -> ExecutionResult:
        """This execution followed by ``later`` (which started where this one ended), as one: the
        samples joined on one clock, ``later``'s outcome and approach start, the touches of both."""
        offset = float(self.t_s[-1]) if len(self.t_s) else 0.0
        drop = 1 if len(self.t_s) and len(later.t_s) else 0  # later's first sample repeats our last
        n = len(self.t_s)
        touches = {}
        for t in self.touches + later.touches:  # one per (frame, obstacle), at its largest force
            key = (t.frame, t.obstacle, t.index)
            if key not in touches or np.nan_to_num(t.force_n, nan=-1.0) > np.nan_to_num(touches[key].force_n, nan=-1.0):
                touches[key] = t
        return replace(later, t_s=np.concatenate([self.t_s, later.t_s[drop:] + offset]),
                       q_rad=np.vstack([self.q_rad, later.q_rad[drop:]]) if n else later.q_rad,
                       qd_rad_s=np.vstack([self.qd_rad_s, later.qd_rad_s[drop:]]) if n else later.qd_rad_s,
                       force_n=np.concatenate([self.force_n, later.force_n[drop:]]),
                       approach_start=n + max(later.approach_start - drop, 0),
                       max_contact_force_n=max(self.max_contact_force_n, later.max_contact_force_n),
                       touches=tuple(touches.values()))


def pose_error(T_world_tcp: np.ndarray, T_world_target: np.ndarray) -> np.ndarray:
    """6-D error from the TCP to the target in the world frame: translation, then angle-axis."""
    from scipy.spatial.transform import Rotation

    e = np.empty(6)
    e[:3] = T_world_target[:3, 3] - T_world_tcp[:3, 3]
    e[3:] = Rotation.from_matrix(T_world_target[:3, :3] @ T_world_tcp[:3, :3].T).as_rotvec()
    return e


def pbs_velocity(J: np.ndarray, e: np.ndarray, config: ServoConfig) -> np.ndarray:
    """q_dot = J^+ K e with the commanded TCP linear and angular speeds capped."""
    v = np.concatenate([config.k_t * e[:3], config.k_r * e[3:]])
    speed, ang = np.linalg.norm(v[:3]), np.linalg.norm(v[3:])
    scale = min(1.0, config.max_speed_m_s / max(speed, 1e-12), config.max_angular_rad_s / max(ang, 1e-12))
    v = v * scale
    JJt = J @ J.T + config.damping * np.eye(6)
    return J.T @ np.linalg.solve(JJt, v)


def cut_in_jaw(T_world_tcp: np.ndarray, cut_point_world: np.ndarray) -> bool:
    """Whether the cut point lies inside the open jaw (between blade and anvil, throat to tips)."""
    p = np.linalg.inv(T_world_tcp) @ np.append(cut_point_world, 1.0)
    return bool(abs(p[0]) <= JAW_HALF_THICKNESS_M and abs(p[1]) <= JAW_HALF_GAP_M and abs(p[2]) <= JAW_HALF_DEPTH_M)


def offending_contact(scene: Scene, contacts: list[Contact], target: set[int], cut_point: np.ndarray | None,
                      radius: float, contact: ContactConfig = ContactConfig()) -> Contact | None:
    """The contact that makes a configuration on its own a collision under the contact rule (each
    branch's push is its penetration there), or None."""
    tracker = ContactTracker(scene.world, contact, frozenset(target), cut_point, radius)
    stop = tracker.judge(contacts)
    return None if stop is None else stop.contact


def execute(scene: Scene, trajectory: Trajectory | None, T_world_cut: np.ndarray | None,
            cut_point_world: np.ndarray | None, *, target_capsules: set[int] | frozenset = frozenset(),
            q_start: np.ndarray | None = None, config: ServoConfig = ServoConfig(),
            contact: ContactConfig = ContactConfig(), tracker: ContactTracker | None = None) -> ExecutionResult:
    """Run the moving stage (``trajectory``), then PBS to ``T_world_cut`` when it is given, under
    the contact rule ``contact``; ``tracker``, the tracker of an execution this one continues (on
    the same scene), carries its pushes and touches on."""
    robot = load_robot()
    T_world_base = scene.T_world_base
    cut_point = None if cut_point_world is None else np.asarray(cut_point_world, dtype=np.float64)
    ts: list[float] = []
    qs: list[np.ndarray] = []
    qds: list[np.ndarray] = []
    forces: list[float] = []
    if tracker is None:
        tracker = ContactTracker(scene.world, contact, frozenset(target_capsules), cut_point, config.allowed_radius_m)

    def finish(status, stop=None, converge=float("nan")):
        q_last = qs[-1]
        T_tcp = robot.tcp_pose(q_last, T_world_base)[0]
        if T_world_cut is not None:
            e = pose_error(T_tcp, T_world_cut)
            pe, ae = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
        else:
            pe = ae = float("nan")
        in_jaw = cut_point is not None and cut_in_jaw(T_tcp, cut_point)
        if status is ExecStatus.SUCCESS and cut_point is not None and not in_jaw:
            status = ExecStatus.MISSED_CUT
        return ExecutionResult(status, np.array(ts), np.array(qs), np.array(qds), approach_start, pe, ae, in_jaw,
                               stop.contact if stop else None, converge,
                               stop.part if stop else TouchedPart.NONE, stop.force_n if stop else float("nan"),
                               bool(stop and stop.by_force), np.array(forces), tracker.max_force_n,
                               tuple(tracker.touches.values()))

    def collides(q):
        scene.set_q(q)
        found = scene.contacts()
        # the frames carry pushes on: needed where something touches, or a branch is still bent
        return tracker.judge(found, robot.fk(q, T_world_base)[0] if found or tracker.pushing else None)

    def sample(t, q, qd) -> None:
        ts.append(t)
        qs.append(q.copy())
        qds.append(qd.copy())
        forces.append(tracker.force_n)

    def check(q, qd, t):
        limit = None
        if not robot.within_limits(q)[0]:
            limit = ExecStatus.JOINT_LIMIT
        elif (np.abs(qd) > robot.qd_max_rad_s * (1 + 1e-9)).any():
            limit = ExecStatus.VELOCITY_LIMIT
        if qs and limit is None:
            # the motion since the last sample, at steps that move no point more than max_sweep_m:
            # a twig thinner than a sample's move cannot slip between two checks
            q_prev, t_prev = qs[-1], ts[-1]
            n = int(np.ceil(sweep_m(robot, q_prev, q, T_world_base) / config.max_sweep_m))
            for k in range(1, n):
                q_k = q_prev + (k / n) * (q - q_prev)
                bad = collides(q_k)
                if bad is not None:  # the robot is recorded where it hit
                    sample(t_prev + (k / n) * (t - t_prev), q_k, qd)
                    return ExecStatus.COLLISION, bad
        if limit is None:
            bad = collides(q)
            sample(t, q, qd)
            return (ExecStatus.COLLISION, bad) if bad is not None else (None, None)
        sample(t, q, qd)
        return limit, None

    approach_start = 0
    t = 0.0
    if trajectory is not None and len(trajectory.t_s):
        for tk, qk, qdk in zip(trajectory.t_s, trajectory.q_rad, trajectory.qd_rad_s):
            status, stop = check(qk, qdk, float(tk))
            if status is not None:
                approach_start = len(ts)
                return finish(status, stop)
        t = float(trajectory.t_s[-1])
        q = trajectory.q_rad[-1].copy()
    else:
        q = np.asarray(q_start, dtype=np.float64).copy()
        status, stop = check(q, np.zeros_like(q), t)
        if status is not None:
            return finish(status, stop)
    approach_start = len(ts)
    if T_world_cut is None:
        return finish(ExecStatus.SUCCESS)
    t_begin = t
    while True:
        T_tcp = robot.tcp_pose(q, T_world_base)[0]
        e = pose_error(T_tcp, T_world_cut)
        if np.linalg.norm(e[:3]) < config.position_tolerance_m and np.linalg.norm(e[3:]) < config.angle_tolerance_rad:
            return finish(ExecStatus.SUCCESS, converge=t - t_begin)
        if t - t_begin > config.timeout_s:
            return finish(ExecStatus.NOT_CONVERGED)
        qd = pbs_velocity(robot.jacobian(q, T_world_base)[0], e, config)
        q = q + qd * config.dt_s
        t += config.dt_s
        status, stop = check(q, qd, t)
        if status is not None:
            return finish(status, stop)
