"""The Franka Panda with a hand-pruner end effector: kinematic model, limits, batched kinematics.

Takes joint configurations ``q_rad`` (N, 7) and a base pose ``T_world_base`` (4, 4); gives the
world pose of every frame (``panda_link0`` .. ``panda_link8`` (the flange), ``pruner``, ``pruner_tcp``), the
geometric Jacobian of the tool centre point (TCP) and the Yoshikawa manipulability of its
translational rows. Everything is read from the URDF shipped in ``prune_eval/assets/panda``, which is
the only place where joint limits live.

Usage::

    robot = load_robot()
    T_world_frames = robot.fk(q_rad)            # (N, 11, 4, 4)
    J = robot.jacobian(q_rad)                   # (N, 6, 7), rows vx vy vz wx wy wz
    m = robot.manipulability(q_rad)             # (N,)
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from prune_eval.errors import PruneEvalError
from prune_eval.shipped import URDF_PATH

FRAME_NAMES = tuple(f"panda_link{k}" for k in range(9)) + ("pruner", "pruner_tcp")
TCP = len(FRAME_NAMES) - 1
SHOULDER_HEIGHT_M = 0.333
Q_READY_RAD = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
# joint acceleration limits are not in a URDF; these are Franka's datasheet values (rad/s^2)
QDD_MAX_RAD_S2 = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
# the open jaw in the TCP frame: between the anvil and blade faces (y), from the throat to the
# tips (z), and within the blade's thickness around the cut plane (x); metres
JAW_HALF_GAP_M = 0.015
JAW_HALF_DEPTH_M = 0.0275
JAW_HALF_THICKNESS_M = 0.005


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """Rotation matrix of URDF roll-pitch-yaw (fixed axes x, then y, then z)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def origin_matrix(element: ET.Element | None) -> np.ndarray:
    """The 4x4 transform of a URDF ``<origin>`` element (identity when absent)."""
    T = np.eye(4)
    if element is not None:
        T[:3, :3] = rpy_matrix(np.array([float(v) for v in element.get("rpy", "0 0 0").split()]))
        T[:3, 3] = [float(v) for v in element.get("xyz", "0 0 0").split()]
    return T


@dataclass(frozen=True)
class Robot:
    """A serial arm as a chain of steps from ``panda_link0`` to the TCP.

    Attributes
    ----------
    urdf_path : Path
    joint_names : tuple of 7 str
    q_lower_rad, q_upper_rad : (7,) float64
        Joint position limits (URDF ``<limit lower upper>``).
    qd_max_rad_s : (7,) float64
        Joint velocity limits (URDF ``<limit velocity>``).
    step_origin : (10, 3, 4) float64
        Transform of step k from frame k to frame k + 1 before the joint rotation.
    step_joint : (10,) int64
        Joint index that rotates about z after step k, or -1 for a fixed step.
    """

    urdf_path: Path
    joint_names: tuple[str, ...]
    q_lower_rad: np.ndarray
    q_upper_rad: np.ndarray
    qd_max_rad_s: np.ndarray
    step_origin: np.ndarray
    step_joint: np.ndarray

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def within_limits(self, q_rad: np.ndarray) -> np.ndarray:
        """(N,) bool: every joint inside its position limits."""
        q = np.atleast_2d(q_rad)
        return ((q >= self.q_lower_rad) & (q <= self.q_upper_rad)).all(axis=1)

    def limit_margin_rad(self, q_rad: np.ndarray) -> np.ndarray:
        """(N,) rad: each configuration's smallest distance to a joint's limit (negative outside)."""
        q = np.atleast_2d(q_rad)
        return np.minimum(q - self.q_lower_rad, self.q_upper_rad - q).min(axis=1)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, 7) configurations uniform within the joint limits."""
        return rng.uniform(self.q_lower_rad, self.q_upper_rad, size=(n, self.dof))

    def fk(self, q_rad: np.ndarray, T_world_base: np.ndarray | None = None) -> np.ndarray:
        """World pose of every frame of ``FRAME_NAMES``.

        Parameters
        ----------
        q_rad : (N, 7) or (7,)
        T_world_base : (4, 4), optional
            Pose of ``panda_link0``; identity by default.

        Returns
        -------
        (N, 11, 4, 4) float64
        """
        q = _as_batch(q_rad, self.dof)
        base = np.eye(4) if T_world_base is None else np.asarray(T_world_base, dtype=np.float64)
        if base.shape != (4, 4):
            raise PruneEvalError(f"T_world_base must be 4x4, got {base.shape}")
        frames34 = fk_batch(q, np.ascontiguousarray(base[:3]), self.step_origin, self.step_joint)
        out = np.zeros(frames34.shape[:2] + (4, 4))
        out[..., :3, :] = frames34
        out[..., 3, 3] = 1.0
        return out

    def tcp_pose(self, q_rad: np.ndarray, T_world_base: np.ndarray | None = None) -> np.ndarray:
        """(N, 4, 4) world pose of the TCP."""
        return self.fk(q_rad, T_world_base)[:, TCP]

    def jacobian(self, q_rad: np.ndarray, T_world_base: np.ndarray | None = None) -> np.ndarray:
        """(N, 6, 7) geometric Jacobian of the TCP in the world frame: linear rows, then angular."""
        frames = self.fk(q_rad, T_world_base)
        return jacobian_from_frames(frames, self.step_joint)

    def manipulability(self, q_rad: np.ndarray, T_world_base: np.ndarray | None = None) -> np.ndarray:
        """(N,) Yoshikawa manipulability of the translational Jacobian, sqrt(det(J_t J_t^T))."""
        J_t = self.jacobian(q_rad, T_world_base)[:, :3]
        det = np.linalg.det(J_t @ np.swapaxes(J_t, 1, 2))
        return np.sqrt(np.clip(det, 0.0, None))


def jacobian_from_frames(frames: np.ndarray, step_joint: np.ndarray) -> np.ndarray:
    """(N, 6, 7) TCP Jacobian from (N, F, 4, 4) frames: joint j turns about z of the frame it moves."""
    moved = [k + 1 for k in range(len(step_joint)) if step_joint[k] >= 0]
    joint_frames = frames[:, moved]
    z = joint_frames[..., :3, 2]
    p = joint_frames[..., :3, 3]
    p_tcp = frames[:, TCP, :3, 3][:, None]
    J = np.empty((frames.shape[0], 6, len(moved)))
    J[:, :3] = np.swapaxes(np.cross(z, p_tcp - p), 1, 2)
    J[:, 3:] = np.swapaxes(z, 1, 2)
    return J


def _as_batch(q_rad: np.ndarray, dof: int) -> np.ndarray:
    q = np.ascontiguousarray(np.atleast_2d(np.asarray(q_rad, dtype=np.float64)))
    if q.ndim != 2 or q.shape[1] != dof:
        raise PruneEvalError(f"joint configurations must be (N, {dof}), got {np.shape(q_rad)}")
    return q


def fk_batch(q: np.ndarray, base34: np.ndarray, step_origin: np.ndarray, step_joint: np.ndarray) -> np.ndarray:
    """(N, F, 3, 4) frames of a batch of configurations (compiled: ``LIB.fk``); frame 0 is the base."""
    from prune_eval.native import LIB

    return LIB.fk(q, base34, step_origin, step_joint)


def _parse(urdf_path: Path) -> Robot:
    root = ET.parse(urdf_path).getroot()
    children = {j.find("parent").get("link"): j for j in root.findall("joint")}
    names, lower, upper, velocity, origins, step_joint = [], [], [], [], [], []
    link = FRAME_NAMES[0]
    for expected in FRAME_NAMES[1:]:
        joint = children.get(link)
        if joint is None or joint.find("child").get("link") != expected:
            raise PruneEvalError(f"{urdf_path}: expected a joint from {link} to {expected}")
        origins.append(origin_matrix(joint.find("origin"))[:3])
        if joint.get("type") == "revolute":
            axis = [float(v) for v in joint.find("axis").get("xyz").split()]
            if axis != [0.0, 0.0, 1.0]:
                raise PruneEvalError(f"{urdf_path}: joint {joint.get('name')} must turn about z")
            limit = joint.find("limit")
            step_joint.append(len(names))
            names.append(joint.get("name"))
            lower.append(float(limit.get("lower")))
            upper.append(float(limit.get("upper")))
            velocity.append(float(limit.get("velocity")))
        else:
            step_joint.append(-1)
        link = expected
    return Robot(urdf_path, tuple(names), np.array(lower), np.array(upper), np.array(velocity),
                 np.ascontiguousarray(np.array(origins)), np.array(step_joint, dtype=np.int64))


@lru_cache(maxsize=None)
def load_robot(urdf_path: Path = URDF_PATH) -> Robot:
    """The Panda with pruner, from the shipped URDF (cached)."""
    return _parse(Path(urdf_path))
