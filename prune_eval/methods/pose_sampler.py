"""Pose sampler stage: the poses of the pruner at a cut (Algorithm 2, line 2 of the paper).

Takes a cut (point and branch normal, world frame), the base pose and a ``PoseSamplerConfig``;
gives ``PoseSet``s, one per search: the approach pose (r_a from the cut) and the cut pose (r_c
from it) at angles on a circle in the branch's normal plane, or the one pose facing the base. With
``widen``, the searches a trial tries after the first one, in order, when no candidate of the
earlier ones is valid or passes the pre-check.

Usage::

    for poses in searches(PoseSamplerConfig(widen=True), cut, T_world_base):
        poses.T_world_app   # (K, 4, 4)
"""

from __future__ import annotations

import enum
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from prune_eval.errors import PruneEvalError
from prune_eval.methods.common import Cut
from prune_eval.poses import facing_theta, pose_generating, tilted_normals


class PoseMode(enum.Enum):
    CIRCLE = "circle"  # n_theta angles on the circle (the two-stage methods)
    ONE = "one"  # the one angle facing the base (the elementary methods)


@dataclass(frozen=True)
class PoseSamplerConfig:
    """Where the pruner's poses at a cut lie.

    r_approach_m, r_cut_m: radii of the approach and cut poses' circles (r_a >= r_c).
    n_theta: angles on the circle (``mode: circle``).
    widen: when no configuration is valid, or no candidate's approach passes the pre-check, search
    again at the angles halfway between, then at all of them on a circle of two thirds of r_a.
    tilt_deg: with ``widen``, after the other searches, the circles whose plane is tilted this far
    out of the branch's normal plane (four of them: both ways about both circle axes), as pruners
    cut a shoot a little off square; 0 keeps every cut pose in the normal plane, as the paper's.
    """

    mode: PoseMode = PoseMode.CIRCLE
    r_approach_m: float = 0.12
    r_cut_m: float = 0.01
    n_theta: int = 16
    widen: bool = False
    tilt_deg: float = 0.0

    def __post_init__(self) -> None:
        if not self.r_approach_m >= self.r_cut_m > 0:
            raise PruneEvalError(f"poses: need r_approach_m >= r_cut_m > 0, got {self.r_approach_m} and {self.r_cut_m}")
        if self.n_theta < 1:
            raise PruneEvalError(f"poses.n_theta must be at least 1, got {self.n_theta}")
        if not 0 <= self.tilt_deg < 90:
            raise PruneEvalError(f"poses.tilt_deg must be in [0, 90), got {self.tilt_deg}")


@dataclass(frozen=True)
class PoseSet:
    """The poses of one search: angles ``thetas`` (K,) on the circle of radius ``r_approach_m``
    around the cut in the plane normal to ``normal`` (3,); ``T_world_app`` and ``T_world_cut``
    (K, 4, 4) are the approach and cut poses of the TCP at those angles."""

    thetas: np.ndarray
    r_approach_m: float
    normal: np.ndarray
    T_world_app: np.ndarray
    T_world_cut: np.ndarray


def pose_set(config: PoseSamplerConfig, cut: Cut, thetas: np.ndarray, r_approach_m: float,
             normal: np.ndarray) -> PoseSet:
    """The approach and cut poses at ``thetas`` on the circles normal to ``normal``."""
    return PoseSet(thetas, r_approach_m, normal, pose_generating(cut.position_m, normal, r_approach_m, thetas),
                   pose_generating(cut.position_m, normal, config.r_cut_m, thetas))


def first_angles(config: PoseSamplerConfig, cut: Cut, T_world_base: np.ndarray) -> np.ndarray:
    """The angles of the first search: the whole circle, or the one facing the base."""
    if config.mode is PoseMode.CIRCLE:
        return np.linspace(-np.pi, np.pi, config.n_theta, endpoint=False)
    return np.array([facing_theta(cut.position_m, cut.normal, T_world_base[:3, 3])])


def wider(thetas: np.ndarray, config: PoseSamplerConfig, normal: np.ndarray):
    """The searches ``widen`` adds, in order, as (angles, r_a, cut normal): the angles halfway
    between the first ones at the same radius, then all of them at two thirds of the radius; with
    ``tilt_deg``, then all of them at r_a on each of the four circles whose plane is tilted that
    far out of the branch's normal plane."""
    step = 2 * np.pi / max(len(thetas), 1)
    between = thetas + step / 2
    both = np.concatenate([thetas, between])
    yield between, config.r_approach_m, normal
    yield both, config.r_approach_m * 2 / 3, normal
    if config.tilt_deg > 0:
        for tilted in tilted_normals(normal, np.radians(config.tilt_deg)):
            yield both, config.r_approach_m, tilted


def searches(config: PoseSamplerConfig, cut: Cut, T_world_base: np.ndarray) -> Iterator[PoseSet]:
    """The first search's poses, then (with ``widen``) each wider search's, in order."""
    thetas = first_angles(config, cut, T_world_base)
    yield pose_set(config, cut, thetas, config.r_approach_m, cut.normal)
    if config.widen:
        for more, r_a, normal in wider(thetas, config, cut.normal):
            yield pose_set(config, cut, more, r_a, normal)
