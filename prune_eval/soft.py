"""Pliable shoots as soft obstacles in planning (``holistic-plus``; the paper's methods keep every capsule hard).

The paper's limitations: "the planning tends to fail when the collision model becomes
over-detailed ... the method needs to allow collision between the robot and some pliable
branches". Takes the planning world (its ``Bending`` table), the contact rule and a diameter;
gives the capsules that are soft (pliable under the contact rule and thinner than
``soft_diameter_m`` where they are touched) and, for candidate goal configurations, the force the
robot's spheres would push them with: the contact rule's cantilever stiffness times each soft
capsule's deepest sphere penetration, summed. The planner passes through soft capsules; the
candidates' cost carries that force (``cost_factor``), a candidate whose force passes the
threshold is refused, and the planned path is dry-run on the model under the contact rule before
it is kept (``prune_eval.methods``).

Usage::

    soft = SoftObstacles(world, T_world_base, ContactConfig(), soft_diameter_m=0.012)
    checker_soft = checker.ignoring(soft.mask)
    force_n = soft.push_force_n(q_rad)                      # (N,)
"""

from __future__ import annotations

import numpy as np

from prune_eval.collision import CollisionChecker
from prune_eval.contact import ContactConfig, pliable_capsules
from prune_eval.native import LIB
from prune_eval.robot import load_robot
from prune_eval.spheres import load_spheres

CONFIG_BLOCK = 256
"""Configurations whose frames are computed at once."""


class SoftObstacles:
    """The soft capsules of a world, and the push force against them of configurations of the
    robot at ``T_world_base``."""

    def __init__(self, world, T_world_base: np.ndarray, contact: ContactConfig, soft_diameter_m: float) -> None:
        self.world, self.contact = world, contact
        self.T_world_base = np.asarray(T_world_base, np.float64)
        caps = world.capsules
        thin = 2 * np.maximum(caps[:, 6], caps[:, 7]) < soft_diameter_m
        self.mask = pliable_capsules(world.bending, contact) & thin
        self.index = np.flatnonzero(self.mask)
        # the compiled checker of the soft capsules alone tells which configurations touch any
        self._touching = CollisionChecker(world.without(~self.mask), self.T_world_base) if len(self.index) else None
        c = caps[self.index]
        r = np.maximum(c[:, 6], c[:, 7])[:, None]
        self._lo = np.minimum(c[:, :3], c[:, 3:6]) - r
        self._hi = np.maximum(c[:, :3], c[:, 3:6]) + r

    def push_force_n(self, q_rad: np.ndarray) -> np.ndarray:
        """(N,) the summed force of the soft capsules the robot's spheres penetrate at each
        configuration (0 where none), N. Each capsule's push is its deepest sphere's penetration."""
        q = np.atleast_2d(np.asarray(q_rad, np.float64))
        out = np.zeros(len(q))
        if self._touching is None or len(q) == 0:
            return out
        hits = np.flatnonzero(~self._touching.valid(q))
        robot, spheres = load_robot(), load_spheres()
        reach = float(spheres.radius_m.max())
        for i in range(0, len(hits), CONFIG_BLOCK):
            block = hits[i:i + CONFIG_BLOCK]
            T = robot.fk(q[block], self.T_world_base)[:, spheres.frame]                     # (n, S, 4, 4)
            centres = np.einsum("nsij,sj->nsi", T[:, :, :3, :3], spheres.center_link_m) + T[:, :, :3, 3]
            for c, config in enumerate(block):
                lo, hi = centres[c].min(axis=0) - reach, centres[c].max(axis=0) + reach
                near = np.flatnonzero(((self._lo <= hi) & (self._hi >= lo)).all(axis=1))
                if len(near) == 0:
                    continue
                d = LIB.capsule_distances(np.ascontiguousarray(centres[c]), self.world.capsules[self.index[near]])
                depth = spheres.radius_m[:, None] - d                                        # (S, near)
                for j in np.flatnonzero((depth > 0).any(axis=0)):
                    deepest = int(np.argmax(depth[:, j]))
                    k = int(self.index[near[j]])
                    stiffness = self.world.bending.stiffness_n_m(k, centres[c, deepest], self.world.capsules,
                                                                 youngs_modulus_pa=self.contact.youngs_modulus_pa)
                    out[config] += stiffness * float(depth[deepest, j])
        return out

    def cost_factor(self, force_n: np.ndarray) -> np.ndarray:
        """(N,) what a candidate's cost is multiplied by: 1 + force / threshold, inf past the
        threshold (the real robot would stop there)."""
        f = np.asarray(force_n, np.float64)
        return np.where(f > self.contact.force_threshold_n, np.inf, 1.0 + f / self.contact.force_threshold_n)
