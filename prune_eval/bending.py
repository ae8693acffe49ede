"""How stiff the tree is where the robot touches it: each branch as a cantilever from its junction.

Takes a ``prune_data.treegraph.Skeleton`` (the capsules of ``collision.World.from_skeleton``, one
per edge, child end first); gives a ``Bending`` table: for each capsule, the branch it belongs to
(``Skeleton.branches``: the leader, laterals, their shoots) and the arc length from that branch's
junction to the capsule's junction-side end, and for each branch its order and its radius along
its arc. ``Bending.stiffness_n_m`` is the force per metre of push that a point load at a contact
meets: an Euler-Bernoulli cantilever clamped at the junction, tapered as the branch is,

    1 / k = integral_0^s ((s - u)^2 / (E I(u))) du,   I(u) = pi r(u)^4 / 4,

with ``s`` the lever (the arc length from the junction to the contact) and ``E`` the wood's
Young's modulus. The parent is taken as rigid at the junction, which makes a branch stiffer than
it is: the forces are upper bounds.

Usage::

    bending = Bending.from_skeleton(skel)              # rows match World.from_skeleton's capsules
    k = bending.stiffness_n_m(capsule_index, contact_point_m, capsules, youngs_modulus_pa=E)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prune_data.errors import ShapeError

NO_BRANCH = -1
"""``Bending.branch`` of a capsule without a branch (a leftover point, a model without structure):
the contact rule takes it as rigid."""
LEVER_SAMPLES = 64
MIN_RADIUS_M = 5e-4
"""The radius the integral never goes below (a tip's radius of 0 would make it infinitely soft)."""


@dataclass(frozen=True, eq=False)
class Bending:
    """Per capsule: ``branch`` (M,) int64 (``NO_BRANCH`` for none) and ``arc_near_m`` (M,), the arc
    length from the branch's junction to the capsule's end 1 (its junction side). Per branch:
    ``order`` (B,) int64 (0 for the leader with the trunk) and its radius profile, ``profile_arc_m``
    and ``profile_radius_m`` (P,), branch b's samples at ``profile_start[b]:profile_start[b + 1]``,
    arc from 0 at the junction, increasing."""

    branch: np.ndarray
    arc_near_m: np.ndarray
    order: np.ndarray
    profile_start: np.ndarray
    profile_arc_m: np.ndarray
    profile_radius_m: np.ndarray

    def __post_init__(self) -> None:
        m, b = len(self.branch), len(self.order)
        if self.arc_near_m.shape != (m,) or self.profile_start.shape != (b + 1,):
            raise ShapeError(f"bending table: {m} capsules with {self.arc_near_m.shape} arcs, "
                             f"{b} branches with {self.profile_start.shape} profile offsets")
        if self.profile_arc_m.shape != self.profile_radius_m.shape or self.profile_start[-1] != len(self.profile_arc_m):
            raise ShapeError("bending table: the branch profiles' arcs and radii do not match their offsets")
        if m and (self.branch.max() >= b or self.branch.min() < NO_BRANCH):
            raise ShapeError(f"bending table: capsule branches must lie in -1..{b - 1}")

    @classmethod
    def none(cls, n_capsules: int) -> Bending:
        """A table for capsules without structure: every one rigid."""
        z = np.zeros(0)
        return cls(np.full(n_capsules, NO_BRANCH, np.int64), np.zeros(n_capsules), np.zeros(0, np.int64),
                   np.zeros(1, np.int64), z, z)

    @classmethod
    def from_skeleton(cls, skeleton) -> Bending:
        """Rows in ``World.from_skeleton``'s order: one per non-root vertex, the edge into it."""
        xyz, parent = skeleton.xyz_m, skeleton.parent
        r_start, r_end = skeleton.edge_radii()
        branches = skeleton.branches()
        arc_of = np.zeros(skeleton.n_vertices)          # arc from its branch's junction to each vertex
        branch_of = np.full(skeleton.n_vertices, NO_BRANCH, np.int64)
        starts, arcs, radii = [0], [], []
        for br in branches:
            chain = br.vertices
            first = chain[0]
            if br.junction >= 0:
                pts = np.vstack([xyz[br.junction], xyz[chain]])
                rad = np.concatenate([[r_start[first]], r_end[chain]])
            else:
                pts, rad = xyz[chain], r_end[chain]
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            offset = 1 if br.junction >= 0 else 0
            arc_of[chain] = arc[offset:]
            branch_of[chain] = br.index
            arcs.append(arc)
            radii.append(rad)
            starts.append(starts[-1] + len(arc))
        child = np.flatnonzero(parent >= 0)
        edge = np.linalg.norm(xyz[child] - xyz[parent[child]], axis=1)
        return cls(branch_of[child], np.maximum(arc_of[child] - edge, 0.0),
                   np.array([br.order for br in branches], np.int64), np.array(starts, np.int64),
                   np.concatenate(arcs), np.concatenate(radii))

    def subset(self, keep: np.ndarray) -> Bending:
        """The rows of the capsules where ``keep`` is True (the branch profiles stay whole)."""
        keep = np.asarray(keep, bool)
        return Bending(self.branch[keep], self.arc_near_m[keep], self.order, self.profile_start,
                       self.profile_arc_m, self.profile_radius_m)

    def stacked(self, other: Bending) -> Bending:
        """This table's capsules, then ``other``'s, with ``other``'s branches renumbered after these."""
        shift = len(self.order)
        ob = np.where(other.branch >= 0, other.branch + shift, NO_BRANCH)
        return Bending(np.concatenate([self.branch, ob]), np.concatenate([self.arc_near_m, other.arc_near_m]),
                       np.concatenate([self.order, other.order]),
                       np.concatenate([self.profile_start, other.profile_start[1:] + self.profile_start[-1]]),
                       np.concatenate([self.profile_arc_m, other.profile_arc_m]),
                       np.concatenate([self.profile_radius_m, other.profile_radius_m]))

    def digest_bytes(self) -> bytes:
        return b"".join(np.ascontiguousarray(a).tobytes() for a in (
            self.branch, self.arc_near_m, self.order, self.profile_start, self.profile_arc_m, self.profile_radius_m))

    def length_m(self, branch: int) -> float:
        """A branch's arc length from its junction to its tip."""
        return float(self.profile_arc_m[self.profile_start[branch + 1] - 1])

    def lever_m(self, capsule: int, point_m: np.ndarray, capsules: np.ndarray, *, clip: bool = True) -> float:
        """Arc length from the branch's junction to ``point_m``'s projection on the capsule's axis
        (with ``clip=False``, the projection on the axis's line, which may lie past either end)."""
        c = capsules[capsule]
        near, far = c[3:6], c[:3]
        axis = far - near
        length = float(np.linalg.norm(axis))
        t = 0.0 if length < 1e-12 else float((np.asarray(point_m) - near) @ axis / length)
        return float(self.arc_near_m[capsule]) + (float(np.clip(t, 0.0, length)) if clip else t)

    def stiffness_n_m(self, capsule: int, point_m: np.ndarray, capsules: np.ndarray, *,
                      youngs_modulus_pa: float) -> float:
        """Force per metre of push at ``point_m`` on ``capsule`` (inf for a capsule without a branch,
        or a contact at the junction itself)."""
        b = int(self.branch[capsule])
        if b < 0:
            return float("inf")
        s = self.lever_m(capsule, point_m, capsules)
        if s <= 0.0:
            return float("inf")
        lo, hi = self.profile_start[b], self.profile_start[b + 1]
        u = (np.arange(LEVER_SAMPLES) + 0.5) * (s / LEVER_SAMPLES)       # midpoint rule
        r = np.maximum(np.interp(u, self.profile_arc_m[lo:hi], self.profile_radius_m[lo:hi]), MIN_RADIUS_M)
        compliance = float(np.sum((s - u) ** 2 / (youngs_modulus_pa * np.pi * r ** 4 / 4.0)) * (s / LEVER_SAMPLES))
        return 1.0 / compliance
