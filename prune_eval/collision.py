"""Vectorized collision checking of the Panda with pruner against a tree, the ground and the stand.

Takes the robot's spheres (``spheres``), a world of tapered capsules (one per skeleton edge or
model cylinder, plus leftover points as small spheres), the ground height and the stand under the
base, and the base pose; gives a validity mask for a batch of configurations and for motions
between configurations, checked at a fixed resolution in a raked (bisection) order so that a
collision in the middle of a motion is found after few states.

The checks run in compiled C++ (``_fastcheck.cpp``, built at install), eight configurations at a
time in SIMD lanes as VAMP does; the planners call it through ``checker.core``, a ``LIB.Kernel``. ``LIB``
is the best of its builds (AVX-512, AVX2, the x86-64 baseline) that the CPU runs, or the one
``$PRUNE_EVAL_SIMD`` names; every build gives the same answers. This
module builds what it reads (``checker.kernel``): the robot's spheres in three levels (a
bounding sphere per link, clusters of a few spheres, the spheres) and a grid over the tree that
stores, per cell, a lower bound of the distance from the cell centre to the nearest capsule and
the capsules close enough to matter. The narrow phase is the exact distance from a sphere centre
to a round cone (the convex hull of a capsule's two end spheres).

Usage::

    world = World.from_skeleton(skel, ground_z_m=0.0)
    checker = CollisionChecker(world, T_world_base)
    ok = checker.valid(q_rad)                          # (N,) bool
    ok_edge = checker.valid_motion(q_a, q_b)           # bool, 32 states per radian by default
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from prune_data.errors import ShapeError
from prune_eval.bending import Bending
from prune_eval.errors import PruneEvalError
from prune_eval.native import LIB, SIMD_LEVEL, SIMD_LEVELS, cpu_builds, load_build  # noqa: F401 (re-exported)
from prune_eval.robot import FRAME_NAMES, Robot, load_robot
from prune_eval.spheres import SphereModel, load_spheres

STATES_PER_RAD = 32.0
DISTANCE_BLOCK = 256
"""Points per call of the compiled capsule distance in ``World.distances_m``."""
ENDS_INVALID_START, ENDS_INVALID_GOAL, ENDS_NO_STRAIGHT_MOTION = -3, -2, -1
"""``CollisionChecker.check_ends``'s answers other than the index of the goal a straight motion reaches."""
FEW_BALLS = LIB.FEW_BALLS
"""A world of at most this many capsules, all of them balls, is checked without the grid: every
ball across the eight lanes at once by squared distances, as VAMP tests its spheres."""
GRID_CELL_M = 0.04
PAIR_TABLE_STEP_RAD = 0.02
"""Cells of a self-pair table (``self_pair_tables``) per joint, in radians: about 200 x 300 cells for
the pruner against link 5, each a byte; a cell gives up 6.6 mm to the joints' motion within it."""
CLUSTER_SIZE = 5
DIST_QUANTUM_M = 0.002
STAND_HALF_WIDTH_M = 0.12
FIRST_FRAME_VS_GROUND = 1
FIRST_FRAME_VS_STAND = 2
CUT_BRANCH_WITHIN_M = 0.005
"""Capsules whose surface passes this close to a cut point are the branch being cut; its parent,
which a cut leaves a stub's length away, is not."""


@dataclass(frozen=True)
class World:
    """Obstacles in the world frame.

    Attributes
    ----------
    capsules : (M, 8) float64
        ``x0 y0 z0 x1 y1 z1 r0 r1``: a round cone from end 0 to end 1, radii at each end, metres.
    ground_z_m : float
        Height of the ground plane.
    bending : Bending
        Which branch each capsule belongs to and how stiff it is (``prune_eval.bending``); without
        one (capsules without structure) every capsule counts as rigid.
    """

    capsules: np.ndarray
    ground_z_m: float = 0.0
    bending: Bending | None = None

    def __post_init__(self) -> None:
        caps = np.asarray(self.capsules, dtype=np.float64).reshape(-1, 8)
        if not np.isfinite(caps).all():
            raise PruneEvalError("the tree's capsules hold NaN or infinite values")
        if (caps[:, 6:] < 0).any():
            raise PruneEvalError("the tree's capsules have negative radii")
        object.__setattr__(self, "capsules", np.ascontiguousarray(caps))
        if self.bending is None:
            object.__setattr__(self, "bending", Bending.none(len(caps)))
        elif len(self.bending.branch) != len(caps):
            raise ShapeError(f"{len(caps)} capsules but a bending table of {len(self.bending.branch)} rows")

    @cached_property
    def digest(self) -> str:
        """SHA-1 of the capsules, the ground and the bending table: two worlds with one digest are
        the same obstacles."""
        h = hashlib.sha1(self.capsules.tobytes())
        h.update(np.float64(self.ground_z_m).tobytes())
        h.update(self.bending.digest_bytes())
        return h.hexdigest()

    @classmethod
    def from_skeleton(cls, skeleton, *, ground_z_m: float = 0.0, leftover_points_m: np.ndarray | None = None,
                      leftover_radius_m: float = 0.01) -> World:
        """One capsule per edge (child to parent) of a ``prune_data.treegraph.Skeleton``, with the radii
        of ``Skeleton.edge_radii``: a side branch's first capsule starts at the branch's own radius,
        as the scans and the meshes show it, not at its parent's."""
        child = np.flatnonzero(skeleton.parent >= 0)
        par = skeleton.parent[child]
        r_start, r_end = skeleton.edge_radii()
        caps = np.column_stack([skeleton.xyz_m[child], skeleton.xyz_m[par], r_end[child], r_start[child]])
        world = cls(caps, ground_z_m, Bending.from_skeleton(skeleton))
        return world.with_points(leftover_points_m, leftover_radius_m) if leftover_points_m is not None else world

    @classmethod
    def from_cylinders(cls, start_m: np.ndarray, axis_m: np.ndarray, radius_m: np.ndarray, *,
                       ground_z_m: float = 0.0) -> World:
        """One capsule per cylinder of a QSM model (start, axis with the length, radius)."""
        caps = np.column_stack([start_m, start_m + axis_m, radius_m, radius_m])
        return cls(caps, ground_z_m)

    def transformed(self, T_new_old: np.ndarray) -> World:
        """The same obstacles moved by a rigid transform (the ground height is kept)."""
        c = self.capsules.copy()
        for k in (0, 3):
            c[:, k:k + 3] = c[:, k:k + 3] @ T_new_old[:3, :3].T + T_new_old[:3, 3]
        return World(c, self.ground_z_m, self.bending)

    def with_points(self, points_m: np.ndarray, radius_m: float = 0.01) -> World:
        """The world plus small spheres at points (twigs the cylinder model missed; rigid, as
        nothing tells their branch)."""
        caps = _with_points(self.capsules, points_m, radius_m)
        return World(caps, self.ground_z_m, self.bending.stacked(Bending.none(len(caps) - len(self.capsules))))

    def joined(self, other: World) -> World:
        """This world's capsules, then ``other``'s (its branches kept apart from these), on this ground."""
        return World(np.vstack([self.capsules, other.capsules]), self.ground_z_m, self.bending.stacked(other.bending))

    def around(self, point_m: np.ndarray, radius_m: float) -> World:
        """Only the capsules that come within ``radius_m`` of a point (what an arm there can touch)."""
        return self.without(~self.near(point_m, radius_m))

    def without(self, drop: np.ndarray) -> World:
        """The world less the capsules where ``drop`` is True (e.g. the target branch at a cut)."""
        keep = ~np.asarray(drop, bool)
        return World(self.capsules[keep], self.ground_z_m, self.bending.subset(keep))

    def cut_branch(self, cut_point_m: np.ndarray) -> np.ndarray:
        """(M,) bool: the capsules of the branch being cut at ``cut_point_m`` (the jaw may touch them)."""
        return self.near(cut_point_m, CUT_BRANCH_WITHIN_M)

    def distances_m(self, points_m: np.ndarray) -> np.ndarray:
        """(P,) signed distance from each point to the nearest capsule surface (inf with no capsules)."""
        p = np.ascontiguousarray(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
        out = np.full(len(p), np.inf)
        if len(self.capsules):
            # in blocks: the (points, capsules) distance matrix of a whole tree against a tree is large
            for i in range(0, len(p), DISTANCE_BLOCK):
                out[i:i + DISTANCE_BLOCK] = LIB.capsule_distances(p[i:i + DISTANCE_BLOCK], self.capsules).min(axis=1)
        return out

    def distance_m(self, point_m: np.ndarray) -> float:
        """Signed distance from one point to the nearest capsule surface (inf with no capsules)."""
        return float(self.distances_m(point_m)[0])

    def near(self, point_m: np.ndarray, within_m: float) -> np.ndarray:
        """(M,) bool: capsules whose surface comes within ``within_m`` of a point."""
        p = np.asarray(point_m, dtype=np.float64)
        return LIB.capsule_distances(p[None], self.capsules)[0] < float(within_m)

    @property
    def aabb_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of the capsules, radii included."""
        c = self.capsules
        r = np.maximum(c[:, 6], c[:, 7])[:, None]
        lo = np.minimum(c[:, :3], c[:, 3:6]) - r
        hi = np.maximum(c[:, :3], c[:, 3:6]) + r
        return lo.min(0), hi.max(0)


def _with_points(caps: np.ndarray, points: np.ndarray | None, radius_m: float) -> np.ndarray:
    if points is None or len(points) == 0:
        return caps
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return np.vstack([caps, np.column_stack([p, p, np.full(len(p), radius_m), np.full(len(p), radius_m)])])


def build_grid(caps: np.ndarray, lo: np.ndarray, cell_m: float, dims: np.ndarray, reach_m: float,
               dist_cap_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per cell: the distance from its centre to the capsules (capped at ``dist_cap_m``), and the
    capsules within ``reach_m`` as CSR offsets (cells + 1,) and items (compiled: ``LIB.build_grid``).

    ``reach_m`` = half the cell diagonal + the largest robot sphere radius: any capsule that a
    sphere centred in the cell can touch is listed. ``dist_cap_m`` >= ``reach_m`` lets the largest
    link bounding sphere be cleared by one look-up.
    """
    return LIB.build_grid(caps, lo, float(cell_m), np.asarray(dims, np.int64), float(reach_m), float(dist_cap_m))


class CollisionChecker:
    """Validity of configurations and motions of the robot at ``T_world_base`` in ``world``.

    Parameters
    ----------
    world : World
    T_world_base : (4, 4)
        Pose of ``panda_link0``. When it stands above the ground, a stand (a box of
        ``2 * STAND_HALF_WIDTH_M`` square from the ground to the base) is an obstacle too.
    robot, spheres : optional
        The shipped models by default.
    states_per_rad : float
        Resolution of motion checks (VAMP's default of 32 states per radian).

    ``kernel`` holds the compiled checker's arrays by name; ``core`` is the compiled checker built
    from them (``LIB.Kernel``), which the planners call.
    """

    def __init__(self, world: World, T_world_base: np.ndarray, *, robot: Robot | None = None,
                 spheres: SphereModel | None = None, states_per_rad: float = STATES_PER_RAD,
                 cell_m: float = GRID_CELL_M) -> None:
        T_world_base = np.asarray(T_world_base, dtype=np.float64)
        if T_world_base.shape != (4, 4) or not np.isfinite(T_world_base).all():
            raise PruneEvalError(f"T_world_base must be a finite 4x4 matrix, got shape {T_world_base.shape}")
        self.robot = robot or load_robot()
        self.spheres = spheres or load_spheres()
        self.world = world
        self.T_world_base = T_world_base
        self.states_per_rad = float(states_per_rad)
        self.stand_box_m = stand_box(T_world_base, world.ground_z_m)
        self.cell_m = float(cell_m)
        self._set_kernel(self._pack(self.cell_m))

    def _pack(self, cell_m: float) -> tuple:
        sp = self.spheres
        n_frames = self.robot.step_origin.shape[0] + 1
        order, cl_start, frame_cl_start = sphere_clusters(sp.center_link_m, sp.frame, n_frames)
        sph_c, sph_r, frame = sp.center_link_m[order], sp.radius_m[order], sp.frame[order]
        frame_start = np.searchsorted(frame, np.arange(n_frames + 1)).astype(np.int64)
        bs_c, bs_r = bounding_spheres(sph_c, sph_r, frame_start)
        cl_c, cl_r = bounding_spheres(sph_c, sph_r, cl_start)
        caps = self.world.capsules
        half_diag = cell_m * np.sqrt(3) / 2
        reach = half_diag + float(sph_r.max())
        dist_cap = half_diag + float(bs_r.max())
        if len(caps):
            lo, hi = self.world.aabb_m
            pad = float(sph_r.max()) + cell_m
            grid_lo = lo - pad
            dims = np.ceil((hi + pad - grid_lo) / cell_m).astype(np.int64)
            if dims.prod() >= 2**31:  # the compiled checker indexes cells in 32 bits
                raise PruneEvalError(f"the world's grid would have {dims.prod():,} cells of {cell_m} m (at most "
                                     f"2^31); the world spans {hi - lo} m")
            cell_dist, cell_start, cell_items = build_grid(caps, grid_lo, cell_m, dims, reach, dist_cap)
            tree_box = np.concatenate([lo, hi])
        else:
            grid_lo, dims = np.zeros(3), np.ones(3, np.int64)
            cell_dist, cell_start, cell_items = np.full(1, dist_cap), np.zeros(2, np.int64), np.zeros(0, np.int32)
            tree_box = np.array([np.inf, np.inf, np.inf, -np.inf, -np.inf, -np.inf])
        # one byte per cell keeps the distance grid in cache; rounding down keeps it a lower bound
        cell_dist_q = np.floor(np.clip(cell_dist, 0.0, 255 * DIST_QUANTUM_M) / DIST_QUANTUM_M).astype(np.uint8)
        pairs = np.asarray(sp.self_pairs, np.int64).reshape(-1, 2)
        tables = self_pair_tables(self.robot, sph_c, sph_r, frame_start, cl_start, frame_cl_start, pairs)
        return {
            "q_lo": self.robot.q_lower_rad, "q_hi": self.robot.q_upper_rad, "base34": self.T_world_base[:3],
            "step_origin": self.robot.step_origin, "step_joint": self.robot.step_joint, "sph_c": sph_c, "sph_r": sph_r,
            "frame_start": frame_start, "bs_c": bs_c, "bs_r": bs_r,
            "self_pairs": pairs, "cl_c": cl_c, "cl_r": cl_r, **tables,
            "cl_start": cl_start, "frame_cl_start": frame_cl_start, "caps": np.asarray(caps).reshape(-1, 8),
            "tree_box": tree_box, "grid_lo": grid_lo, "dims": dims, "cell_dist_q": cell_dist_q.reshape(-1),
            "cell_start": cell_start.astype(np.int32), "cell_items": cell_items.astype(np.int32),
            "stand": self.stand_box_m, "cell_m": cell_m, "dist_quantum": DIST_QUANTUM_M,
            "ground_z": float(self.world.ground_z_m), "first_vs_ground": FIRST_FRAME_VS_GROUND,
            "first_vs_stand": FIRST_FRAME_VS_STAND,
        }

    def use_build(self, build) -> None:
        """Check with another build of the compiled checker (a module :func:`load_build` gives), on
        the same arrays: how a benchmark times every build on the same problems."""
        self._set_kernel(self.kernel, build)

    def _set_kernel(self, kernel: dict, build=None) -> None:
        """Keep ``kernel`` (the compiled checker's arrays by name) and build the compiled view of it."""
        try:
            self.core = (build or LIB).Kernel(**kernel)
        except ValueError as exc:  # a shape the compiled checker refuses, or a robot larger than it holds
            raise PruneEvalError(str(exc)) from exc
        self.kernel = kernel
        self.build = build or LIB  # the module of core's build, whose types core's methods take

    def check_ends(self, start: np.ndarray, goals: np.ndarray, *, try_direct: bool) -> tuple[int, np.ndarray]:
        """A query's first step in one compiled call: the start (dof,), the goals (G, dof) and,
        with ``try_direct``, the straight motions from the start to the valid goals in order.

        Returns the index of the first goal a straight motion reaches, ``ENDS_NO_STRAIGHT_MOTION``
        when none does (or without ``try_direct``), ``ENDS_INVALID_START`` or ``ENDS_INVALID_GOAL``;
        and (G,) bool, each goal's validity.
        """
        code, ok = self.core.check_ends(start, np.reshape(goals, (-1, self.robot.dof)), self.states_per_rad,
                                        bool(try_direct))
        return int(code), ok

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["core"]  # the compiled view is rebuilt from the arrays
        # the build by name; the default build is the receiving machine's best, as on this one
        state["build"] = None if self.build is LIB else self.build.__name__.rsplit("_", 1)[1]
        return state

    def __setstate__(self, state: dict) -> None:
        level = state.pop("build")
        self.__dict__.update(state)
        self._set_kernel(self.kernel, None if level is None else load_build(level))

    def valid(self, q_rad: np.ndarray) -> np.ndarray:
        """(N,) bool: inside the joint limits and free of collision (a NaN is outside the limits)."""
        q = np.ascontiguousarray(np.atleast_2d(np.asarray(q_rad, dtype=np.float64)))
        if q.ndim != 2 or q.shape[1] != self.robot.dof:
            raise PruneEvalError(f"configurations must be (N, {self.robot.dof}), got {np.shape(q_rad)}")
        return self.core.configs_valid(q)

    def ignoring(self, drop: np.ndarray) -> CollisionChecker:
        """The same checker, blind to the capsules where ``drop`` is True (no grid rebuild), and to
        those this checker is already blind to.

        Used for cut configurations, where the target branch belongs in the jaw, and for soft
        obstacles: the dropped capsules get a radius of minus a kilometre, so no sphere ever
        touches them.
        """
        import copy

        other = copy.copy(self)
        caps = self.kernel["caps"].copy()
        caps[np.asarray(drop, bool), 6:] = -1e3
        other._set_kernel({**self.kernel, "caps": caps})
        return other

    def tool_free(self, T_world_tcp: np.ndarray) -> np.ndarray:
        """(K,) bool: the pruner alone, with its TCP at each pose, touches neither tree nor ground.

        A cheap test of a candidate pose before any inverse kinematics (the arm is ignored).
        """
        T = np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4)
        T_pruner_tcp = np.eye(4)
        T_pruner_tcp[:3] = self.robot.step_origin[-1]
        T_world_pruner = T @ np.linalg.inv(T_pruner_tcp)
        f = FRAME_NAMES.index("pruner")
        s0, s1 = self.kernel["frame_start"][f], self.kernel["frame_start"][f + 1]
        return self.core.tools_free(T_world_pruner[:, :3], int(s0), int(s1))

    def valid_motion(self, q_from: np.ndarray, q_to: np.ndarray) -> bool:
        """Whether the straight joint-space motion is free at ``states_per_rad`` (q_from assumed valid)."""
        return bool(self.valid_motions(q_from, q_to)[0])

    def valid_motions(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """(N,) bool for N motions (a motion with a NaN end is invalid)."""
        a = np.ascontiguousarray(np.atleast_2d(q_from), dtype=np.float64)
        b = np.ascontiguousarray(np.atleast_2d(q_to), dtype=np.float64)
        if a.shape != b.shape or a.shape[1] != self.robot.dof:
            raise PruneEvalError(f"motion ends must be alike, (N, {self.robot.dof}): got {a.shape} and {b.shape}")
        return self.core.motions_valid(a, b, self.states_per_rad)


_PAIR_TABLES: dict[bytes, dict] = {}


def self_pair_tables(robot: Robot, sph_c: np.ndarray, sph_r: np.ndarray, frame_start: np.ndarray,
                     cl_start: np.ndarray, frame_cl_start: np.ndarray, pairs: np.ndarray,
                     step_rad: float = PAIR_TABLE_STEP_RAD) -> dict:
    """Tables that clear a self-collision pair by two joint angles: the compiled checker's arrays.

    Where the pose of frame b relative to frame a depends on two joints only (the pruner against
    link 5: joints 6 and 7), whether their spheres keep clear of each other is a function of
    those two angles. Over cells of ``step_rad`` a side, a cell is *free* when the spheres keep
    apart at its centre by more than the joints' motion within the cell can take away: a sphere of
    b moves at most its distance from each joint's origin times the angle, so by R_0 h_0 + R_1 h_1
    for the half-cell h (R_0 bounded through joint 1's origin by the triangle inequality). The
    centres are checked by the compiled checker itself, b's spheres grown by that slack and the
    pair the only test. A lane in a free cell skips the pair's sphere tests. Arrays by name:
    ``pair_table`` (per pair, its table or -1), ``table_joint``, ``table_lo``, ``table_inv_step``,
    ``table_dims`` (per table, per joint), ``table_start`` and ``table_free`` (per cell, 0 or 1).
    Made once per robot and sphere model per process.
    """
    key = b"".join(np.ascontiguousarray(v).tobytes() for v in (robot.step_origin, robot.step_joint, robot.q_lower_rad,
                                                                 robot.q_upper_rad, sph_c, sph_r, frame_start, pairs))
    key += repr(step_rad).encode()
    if key not in _PAIR_TABLES:
        _PAIR_TABLES[key] = _build_pair_tables(robot, sph_c, sph_r, frame_start, cl_start, frame_cl_start, pairs,
                                               step_rad)
    return _PAIR_TABLES[key]


def _build_pair_tables(robot, sph_c, sph_r, frame_start, cl_start, frame_cl_start, pairs, step_rad) -> dict:
    no_tables = {"table_joint": np.zeros((0, 2), np.int64), "table_lo": np.zeros((0, 2)),
                 "table_inv_step": np.zeros((0, 2)), "table_dims": np.zeros((0, 2), np.int64),
                 "table_start": np.zeros(1, np.int64), "table_free": np.zeros(0, np.uint8)}
    mid = (robot.q_lower_rad + robot.q_upper_rad) / 2  # the other joints anywhere: mid-range, inside the limits
    frames_mid = robot.fk(mid)[0]
    pair_table, joint, lo, dims, free = [], [], [], [], []
    for a, b in pairs:
        moving = [int(j) for j in robot.step_joint[a:b] if j >= 0]  # steps a..b-1 lead from frame a to b
        if len(moving) != 2:
            pair_table.append(-1)
            continue
        # each joint's origin: the frame its step leads to lies on its axis
        origin = [frames_mid[1 + int(np.flatnonzero(robot.step_joint == j)[0]), :3, 3] for j in moving]
        ib = np.arange(frame_start[b], frame_start[b + 1])
        cb = frames_mid[b, :3, :3] @ sph_c[ib].T + frames_mid[b, :3, 3:4]
        reach_1 = float(np.linalg.norm(cb - origin[1][:, None], axis=0).max())
        reach_0 = float(np.linalg.norm(origin[0] - origin[1])) + reach_1
        slack = (reach_0 + reach_1) * step_rad / 2
        lo_ab, hi_ab = robot.q_lower_rad[moving], robot.q_upper_rad[moving]
        n = np.ceil((hi_ab - lo_ab) / step_rad).astype(np.int64)
        q = np.tile(mid, (int(n[0] * n[1]), 1))
        q[:, moving[0]] = np.repeat(lo_ab[0] + (np.arange(n[0]) + 0.5) * step_rad, n[1])
        q[:, moving[1]] = np.tile(lo_ab[1] + (np.arange(n[1]) + 0.5) * step_rad, n[0])
        grown = sph_r.copy()
        grown[ib] += slack
        bs_c, bs_r = bounding_spheres(sph_c, grown, frame_start)
        cl_c, cl_r = bounding_spheres(sph_c, grown, cl_start)
        kernel = LIB.Kernel(
            q_lo=robot.q_lower_rad, q_hi=robot.q_upper_rad, base34=np.eye(4)[:3], step_origin=robot.step_origin,
            step_joint=robot.step_joint, sph_c=sph_c, sph_r=grown, frame_start=frame_start, bs_c=bs_c, bs_r=bs_r,
            self_pairs=np.array([[a, b]], np.int64), cl_c=cl_c, cl_r=cl_r, cl_start=cl_start,
            frame_cl_start=frame_cl_start, caps=np.zeros((0, 8)),
            tree_box=np.array([np.inf, np.inf, np.inf, -np.inf, -np.inf, -np.inf]), grid_lo=np.zeros(3),
            dims=np.ones(3, np.int64), cell_dist_q=np.zeros(1, np.uint8), cell_start=np.zeros(2, np.int32),
            cell_items=np.zeros(0, np.int32), stand=np.zeros(6), pair_table=np.full(1, -1, np.int64), **no_tables,
            cell_m=1.0, dist_quantum=DIST_QUANTUM_M, ground_z=-np.inf, first_vs_ground=0, first_vs_stand=0)
        pair_table.append(len(joint))
        joint.append(moving)
        lo.append(lo_ab)
        dims.append(n)
        free.append(kernel.configs_valid(q).astype(np.uint8))
    if not joint:
        return {"pair_table": np.asarray(pair_table, np.int64), **no_tables}
    return {"pair_table": np.asarray(pair_table, np.int64), "table_joint": np.asarray(joint, np.int64),
            "table_lo": np.asarray(lo, np.float64), "table_inv_step": np.full((len(joint), 2), 1.0 / step_rad),
            "table_dims": np.asarray(dims, np.int64), "table_start": np.cumsum([0] + [len(f) for f in free]),
            "table_free": np.concatenate(free)}


def sphere_clusters(center: np.ndarray, frame: np.ndarray, n_frames: int, *, size: int = CLUSTER_SIZE):
    """Order spheres by frame, then in clusters of at most ``size`` along each frame's main axis.

    Returns the sphere order, the clusters' start offsets (C + 1,) into the ordered spheres, and
    each frame's first cluster (n_frames + 1,).
    """
    order, cl_start, frame_cl_start = [], [0], [0]
    for f in range(n_frames):
        idx = np.flatnonzero(frame == f)
        if len(idx):
            c = center[idx] - center[idx].mean(0)
            axis = np.linalg.svd(c, full_matrices=False)[2][0] if len(idx) > 1 else np.array([1.0, 0, 0])
            idx = idx[np.argsort(c @ axis, kind="stable")]
            order.extend(idx)
            for k in range(0, len(idx), size):
                cl_start.append(cl_start[-1] + min(size, len(idx) - k))
        frame_cl_start.append(len(cl_start) - 1)
    return np.array(order, dtype=np.int64), np.array(cl_start, dtype=np.int64), np.array(frame_cl_start, dtype=np.int64)


def bounding_spheres(center: np.ndarray, radius: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One sphere around each group ``start[g]:start[g + 1]`` of spheres (radius 0 when empty)."""
    n = len(start) - 1
    c_out, r_out = np.zeros((n, 3)), np.zeros(n)
    for g in range(n):
        a, b = start[g], start[g + 1]
        if b > a:
            lo, hi = (center[a:b] - radius[a:b, None]).min(0), (center[a:b] + radius[a:b, None]).max(0)
            c_out[g] = (lo + hi) / 2
            r_out[g] = (np.linalg.norm(center[a:b] - c_out[g], axis=1) + radius[a:b]).max()
    return c_out, r_out


def stand_box(T_world_base: np.ndarray, ground_z_m: float) -> np.ndarray:
    """(6,) ``xmin ymin zmin xmax ymax zmax`` of the stand under the base; empty when on the ground."""
    x, y, z = T_world_base[:3, 3]
    h = STAND_HALF_WIDTH_M
    top = z if z > ground_z_m + 1e-3 else ground_z_m
    return np.array([x - h, y - h, ground_z_m, x + h, y + h, top])
