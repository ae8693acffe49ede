"""Pose generating around a cut (paper, Section III-B-1) and the 8 base poses on both sides of a tree.

Takes a cut (position ``t_c`` and normal ``v_c``, the branch direction through the cut), a radius
and angles; gives TCP poses on the circle of that radius around the cut in the plane normal to
``v_c``, each with its approach axis z pointing at the cut and its x axis along ``v_c``. Takes a
tree's crown box (``TreeModel.crown_box``); gives the base poses of DESIGN.md section 5.

The paper writes the rotation as the columns (v_c, v_c x v_a, v_a); that matrix has determinant
-1 (it is a reflection), so the y column here is v_a x v_c, which makes the frame right-handed and
leaves the x and z columns exactly as the paper's.

Usage::

    T_world_tcp = pose_generating(t_c, v_c, 0.15, np.linspace(-np.pi, np.pi, 16, endpoint=False))
    T_world_bases = base_poses(aabb_min, aabb_max)        # (8, 4, 4)
    T_world_bases = clear_of_wood(T_world_bases, planning_world)  # each moved back until the ready pose is free
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prune_eval.errors import PruneEvalError
from prune_eval.robot import SHOULDER_HEIGHT_M


def circle_axes(v_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors v1, v2 spanning the plane normal to ``v_c`` (the paper's v1, v2, normalized).

    v1 = [v_y, -v_x, 0], v2 = [v_x v_z, v_y v_z, -v_x^2 - v_y^2]; when v_x = v_y = 0 (a vertical
    normal) both vanish and the world x and y axes are used instead.
    """
    v = np.asarray(v_c, dtype=np.float64)
    if v.shape != (3,) or not np.isfinite(v).all() or np.linalg.norm(v) < 1e-12:
        raise PruneEvalError(f"the cut normal must be a finite non-zero 3-vector, got {v_c!r}")
    v = v / np.linalg.norm(v)
    vx, vy, vz = v
    v1 = np.array([vy, -vx, 0.0])
    v2 = np.array([vx * vz, vy * vz, -vx * vx - vy * vy])
    if np.linalg.norm(v1) < 1e-9:
        return np.array([1.0, 0.0, 0.0]), np.array([0.0, np.sign(vz) if vz else 1.0, 0.0])
    return v1 / np.linalg.norm(v1), v2 / np.linalg.norm(v2)


def tilted_normals(v_c: np.ndarray, tilt_rad: float) -> np.ndarray:
    """(4, 3) unit normals ``tilt_rad`` away from ``v_c``, about each of the circle's two axes, both
    ways: the blade plane tilted by that angle out of the branch's normal plane, as a pruner may
    cut a shoot somewhat off square."""
    v1, v2 = circle_axes(v_c)
    v = np.asarray(v_c, dtype=np.float64) / np.linalg.norm(v_c)
    # rotating v about v1 moves it towards v2 (v1 x v = v2 up to sign); about v2, towards v1
    return np.array([np.cos(tilt_rad) * v + s * np.sin(tilt_rad) * w for w in (v2, v1) for s in (1.0, -1.0)])


def pose_generating(t_c: np.ndarray, v_c: np.ndarray, radius_m: float, thetas_rad: np.ndarray) -> np.ndarray:
    """TCP poses on the circle around the cut.

    Parameters
    ----------
    t_c : (3,) cut position, world frame, metres.
    v_c : (3,) cut normal (branch direction), any length.
    radius_m : distance of the TCP from the cut (r_a for approach poses, r_c for cut poses).
    thetas_rad : (K,) angles on the circle.

    Returns
    -------
    (K, 4, 4) T_world_tcp.
    """
    t_c = np.asarray(t_c, dtype=np.float64)
    if t_c.shape != (3,) or not np.isfinite(t_c).all():
        raise PruneEvalError(f"the cut position must be a finite 3-vector, got {t_c!r}")
    if not radius_m > 0:
        raise PruneEvalError(f"the pose radius must be positive, got {radius_m}")
    thetas = np.atleast_1d(np.asarray(thetas_rad, dtype=np.float64))
    v1, v2 = circle_axes(v_c)
    x = np.asarray(v_c, dtype=np.float64) / np.linalg.norm(v_c)
    offset = radius_m * (np.cos(thetas)[:, None] * v1 + np.sin(thetas)[:, None] * v2)
    t_ee = t_c + offset
    v_a = -offset / radius_m
    y = np.cross(v_a, x)
    T = np.tile(np.eye(4), (len(thetas), 1, 1))
    T[:, :3, 0] = x
    T[:, :3, 1] = y / np.linalg.norm(y, axis=1, keepdims=True)
    T[:, :3, 2] = v_a
    T[:, :3, 3] = t_ee
    return T


def facing_theta(t_c: np.ndarray, v_c: np.ndarray, base_xyz: np.ndarray) -> float:
    """The angle on the circle whose TCP position is nearest the robot base ("one pose" of DESIGN.md)."""
    v1, v2 = circle_axes(v_c)
    d = np.asarray(base_xyz, dtype=np.float64) - np.asarray(t_c, dtype=np.float64)
    return float(np.arctan2(d @ v2, d @ v1))


@dataclass(frozen=True)
class BasePoseConfig:
    """Where the robot stands around a tree (DESIGN.md section 5).

    The row runs along the longer horizontal side of the tree's crown box; the robot works from
    both aisles (``sides``: the negative, then the positive side of the other horizontal axis),
    ``standoff_m`` outside the box, facing it (the nearest a pose stands: ``TreeModel.bases`` then
    moves each back until the robot's ready pose is clear of the wood, ``clear_of_wood``). The crown is split in halves along the row and in
    height; a pose stands at the middle of its half along the row (``along_fractions``) with its
    base lifted so that the shoulder is at the middle of its half of the height
    (``shoulder_fractions``, of the box from the ground up), as the paper's stand "can be lifted
    freely in a constrained 2D space". The box is the wood's ``crown_quantile`` to
    ``1 - crown_quantile`` quantiles on the horizontal axes (``TreeModel.crown_box``): one long
    branch does not push the robot away from the rest.
    """

    standoff_m: float = 0.10
    along_fractions: tuple[float, ...] = (1 / 4, 3 / 4)
    shoulder_fractions: tuple[float, ...] = (1 / 4, 3 / 4)
    sides: tuple[int, ...] = (-1, 1)
    row_axis: str = "auto"
    crown_quantile: float = 0.05
    ready_clearance_m: float = 0.02
    back_step_m: float = 0.05
    back_max_m: float = 0.6
    """A pose whose robot, in its ready pose, comes within ``ready_clearance_m`` of the model's wood
    moves straight back across the row by ``back_step_m`` at a time, at most ``back_max_m``, as an
    operator places the robot where it can start; one blocked all the way back stays where it was
    laid out (``clear_of_wood``)."""


def base_poses(aabb_min: np.ndarray, aabb_max: np.ndarray, config: BasePoseConfig = BasePoseConfig(),
               *, ground_z_m: float | None = None) -> np.ndarray:
    """(len(sides) * len(along) * len(shoulder), 4, 4) base poses T_world_base, side-major, then
    along the row, then up.

    The base is lifted so that the shoulder (0.333 m above it) is at each fraction of the box
    height; it never goes below the ground (``ground_z_m``, the box bottom by default). Each base's
    x axis points across the row at the tree.
    """
    lo, hi = np.asarray(aabb_min, dtype=np.float64), np.asarray(aabb_max, dtype=np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or not (hi > lo).all():
        raise PruneEvalError(f"a tree bounding box needs min < max on every axis, got {lo} and {hi}")
    if config.row_axis not in ("auto", "x", "y"):
        raise PruneEvalError(f"row_axis must be one of auto, x, y; got {config.row_axis!r}")
    if not config.sides or any(s not in (-1, 1) for s in config.sides):
        raise PruneEvalError(f"base pose sides must be -1 and/or 1, got {config.sides}")
    size = hi - lo
    row = config.row_axis if config.row_axis != "auto" else ("x" if size[0] >= size[1] else "y")
    along, across = (0, 1) if row == "x" else (1, 0)
    ground = lo[2] if ground_z_m is None else ground_z_m
    out = []
    for side in config.sides:
        # the base's x axis across the row, towards the tree; z up
        x_axis = np.zeros(3)
        x_axis[across] = -side
        R = np.column_stack([x_axis, np.cross([0.0, 0.0, 1.0], x_axis), [0.0, 0.0, 1.0]])
        for fa in config.along_fractions:
            for fs in config.shoulder_fractions:
                T = np.eye(4)
                T[along, 3] = lo[along] + fa * size[along]
                T[across, 3] = lo[across] - config.standoff_m if side < 0 else hi[across] + config.standoff_m
                T[2, 3] = max(lo[2] + fs * size[2] - SHOULDER_HEIGHT_M, ground)
                T[:3, :3] = R
                out.append(T)
    return np.array(out)


def clear_of_wood(T_world_bases: np.ndarray, world, config: BasePoseConfig = BasePoseConfig()) -> np.ndarray:
    """The base poses, each moved straight back from the tree (along its -x axis) until the robot
    in its ready pose keeps ``ready_clearance_m`` from the capsules of ``world`` (the planning
    model), in steps of ``back_step_m``, at most ``back_max_m``; a pose blocked all the way back
    stays where the layout put it, and its trials fail as ``invalid_start``.

    The test is every collision sphere of the robot (the checker's) against the exact capsule
    distances, so that it agrees with the compiled checker without building its grid at each step.
    """
    from prune_eval.robot import Q_READY_RAD, load_robot
    from prune_eval.spheres import load_spheres

    robot, spheres = load_robot(), load_spheres()
    out = np.array(T_world_bases, dtype=np.float64, copy=True)
    if not len(world.capsules):
        return out
    steps = int(round(config.back_max_m / config.back_step_m)) if config.back_step_m > 0 else 0
    for T in out:
        start = T[:3, 3].copy()
        for k in range(steps + 1):
            T[:3, 3] = start - k * config.back_step_m * T[:3, 0]
            centres = spheres.world(robot.fk(Q_READY_RAD, T)[0])
            if (world.distances_m(centres) - spheres.radius_m >= config.ready_clearance_m).all():
                break
        else:
            T[:3, 3] = start  # blocked all the way back: where the layout put it, its start a failure to see
    return out
