"""The robot's world as a PyBullet scene (DIRECT mode): for execution, ground truth and pictures.

Takes a ``collision.World`` (tapered capsules, ground height) and the base pose; gives a PyBullet
client with the Panda-with-pruner URDF (its real collision meshes), each capsule as the convex hull
of its two end spheres, the ground plane and the stand, and contact queries that name what touched
what. Self-collision uses exactly the link pairs of the sphere model, so that the two checkers
judge the same question.

Usage::

    with Scene(world, T_world_base) as scene:
        scene.set_q(q_rad)
        hits = scene.contacts()          # list of Contact
        bad = scene.in_collision(q_rad)
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from prune_eval.collision import FIRST_FRAME_VS_GROUND, FIRST_FRAME_VS_STAND, World, stand_box
from prune_eval.robot import FRAME_NAMES, URDF_PATH
from prune_eval.spheres import load_spheres


class Obstacle(Enum):
    TREE = "tree"
    GROUND = "ground"
    STAND = "stand"
    SELF = "self"


@dataclass(frozen=True)
class Contact:
    """One penetrating contact: robot frame, what it touched, the depth (m, negative), the point on
    the robot and the contact normal (unit, from the obstacle towards the robot)."""

    frame: str
    obstacle: Obstacle
    index: int
    distance_m: float
    position_world: tuple[float, float, float]
    normal_world: tuple[float, float, float] = (float("nan"), float("nan"), float("nan"))


def _unit_sphere(subdivisions: int = 2) -> np.ndarray:
    """Vertices of an icosphere inscribed in the unit sphere."""
    t = (1 + 5 ** 0.5) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6),
         (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10),
         (8, 6, 7), (9, 8, 1)]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    for _ in range(subdivisions):
        cache: dict = {}
        nf = []
        for a, b, c in f:
            m = []
            for i, j in ((a, b), (b, c), (c, a)):
                key = (min(i, j), max(i, j))
                if key not in cache:
                    mid = verts[i] + verts[j]
                    verts.append(mid / np.linalg.norm(mid))
                    cache[key] = len(verts) - 1
                m.append(cache[key])
            nf += [(a, m[0], m[2]), (b, m[1], m[0]), (c, m[2], m[1]), (m[0], m[1], m[2])]
        f = nf
    return np.array(verts)


class Scene:
    """A PyBullet DIRECT client holding the robot at ``T_world_base`` and the world's obstacles."""

    def __init__(self, world: World, T_world_base: np.ndarray, *, gui: bool = False) -> None:
        import pybullet as pb

        self.pb = pb
        self.world = world
        self.T_world_base = np.asarray(T_world_base, dtype=np.float64)
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        c = self.client
        quat_xyzw = _quat_xyzw(self.T_world_base[:3, :3])
        self.robot = pb.loadURDF(str(URDF_PATH), basePosition=self.T_world_base[:3, 3].tolist(),
                                 baseOrientation=quat_xyzw, useFixedBase=True,
                                 flags=pb.URDF_USE_SELF_COLLISION, physicsClientId=c)
        checked = {tuple(p) for p in load_spheres().self_pairs.tolist()}
        n_links = pb.getNumJoints(self.robot, physicsClientId=c)
        for a in range(-1, n_links):
            for b in range(a + 1, n_links):
                if (a + 1, b + 1) not in checked:
                    pb.setCollisionFilterPair(self.robot, self.robot, a, b, 0, physicsClientId=c)
        self.obstacle_of_body: dict[int, tuple[Obstacle, int]] = {}
        ground_shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self.ground = pb.createMultiBody(0, ground_shape, basePosition=[0, 0, world.ground_z_m], physicsClientId=c)
        self.obstacle_of_body[self.ground] = (Obstacle.GROUND, 0)
        box = stand_box(self.T_world_base, world.ground_z_m)
        self.stand = None
        if box[5] > box[2]:
            half = (box[3:] - box[:3]) / 2
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half.tolist(), physicsClientId=c)
            self.stand = pb.createMultiBody(0, shape, basePosition=((box[3:] + box[:3]) / 2).tolist(), physicsClientId=c)
            self.obstacle_of_body[self.stand] = (Obstacle.STAND, 0)
        for i in range(-1, n_links):
            frame = i + 1
            if frame < FIRST_FRAME_VS_GROUND:
                pb.setCollisionFilterPair(self.robot, self.ground, i, -1, 0, physicsClientId=c)
            if self.stand is not None and frame < FIRST_FRAME_VS_STAND:
                pb.setCollisionFilterPair(self.robot, self.stand, i, -1, 0, physicsClientId=c)
        sphere = _unit_sphere(1)
        self.tree_bodies = []
        for k, cap in enumerate(world.capsules):
            p0, p1, r0, r1 = cap[:3], cap[3:6], cap[6], cap[7]
            axis = p1 - p0
            length = float(np.linalg.norm(axis))
            pos = (p0 + p1) / 2
            orientation = [0.0, 0.0, 0.0, 1.0]
            if length < 1e-9:
                shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=float(max(r0, r1)), physicsClientId=c)
            elif abs(r0 - r1) < 1e-6:
                # an untapered capsule is one of PyBullet's primitives (along its z axis)
                shape = pb.createCollisionShape(pb.GEOM_CAPSULE, radius=float(r0), height=length, physicsClientId=c)
                orientation = _quat_z_to(axis / length)
            else:
                # a round cone: the convex hull of its two end spheres (icospheres inside them)
                verts = np.vstack([p0 + r0 * sphere, p1 + r1 * sphere]) - pos
                shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=verts.tolist(), physicsClientId=c)
            body = pb.createMultiBody(0, shape, basePosition=pos.tolist(), baseOrientation=orientation,
                                      physicsClientId=c)
            self.tree_bodies.append(body)
            self.obstacle_of_body[body] = (Obstacle.TREE, k)

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.client is not None:
            self.pb.disconnect(self.client)
            self.client = None

    def set_q(self, q_rad: np.ndarray) -> None:
        for j, v in enumerate(np.asarray(q_rad, dtype=np.float64)):
            self.pb.resetJointState(self.robot, j, float(v), physicsClientId=self.client)

    def contacts(self) -> list[Contact]:
        """Penetrating contacts of the robot at its current configuration.

        ``performCollisionDetection`` keeps contact manifolds from earlier configurations and can
        report a stale contact after a jump; each reported pair is therefore confirmed by a fresh,
        stateless ``getClosestPoints`` query on that pair of links.
        """
        pb = self.pb
        c_id = self.client
        pb.performCollisionDetection(physicsClientId=c_id)
        out, seen = [], set()
        for c in pb.getContactPoints(bodyA=self.robot, physicsClientId=c_id):
            key = (c[2], c[3], c[4])
            if c[8] >= 0 or key in seen:
                continue
            seen.add(key)
            fresh = pb.getClosestPoints(self.robot, c[2], 0.0, linkIndexA=c[3], linkIndexB=c[4], physicsClientId=c_id)
            fresh = [p for p in fresh if p[8] < 0]
            if not fresh:
                continue
            deepest = min(fresh, key=lambda p: p[8])
            frame = FRAME_NAMES[c[3] + 1]
            # getClosestPoints(robot, other): position 5 lies on the robot, normal 7 points from the other to it
            if c[2] == self.robot:
                out.append(Contact(frame, Obstacle.SELF, c[4] + 1, float(deepest[8]), tuple(deepest[5]),
                                   tuple(deepest[7])))
            else:
                kind, index = self.obstacle_of_body.get(c[2], (Obstacle.TREE, -1))
                out.append(Contact(frame, kind, index, float(deepest[8]), tuple(deepest[5]), tuple(deepest[7])))
        return out

    def in_collision(self, q_rad: np.ndarray) -> bool:
        self.set_q(q_rad)
        return bool(self.contacts())

    def in_collision_batch(self, q_rad: np.ndarray) -> np.ndarray:
        """(N,) bool: PyBullet finds a penetrating contact at each configuration."""
        return np.array([self.in_collision(q) for q in np.atleast_2d(q_rad)])

    def any_contact_batch(self, q_rad: np.ndarray) -> np.ndarray:
        """(N,) bool by PyBullet's quickest path for the boolean: all joints set in one call,
        collision detection, any penetrating contact of the robot. PyBullet has no call for many
        configurations at once, so this is a Python loop of three calls each. It skips the stale-
        manifold confirmation of :meth:`contacts`, so it may report a contact that is not there."""
        pb, c_id, robot = self.pb, self.client, self.robot
        joints = list(range(pb.getNumJoints(robot, physicsClientId=c_id)))[: np.shape(q_rad)[-1]]
        out = np.zeros(len(np.atleast_2d(q_rad)), bool)
        for k, q in enumerate(np.atleast_2d(q_rad)):
            pb.resetJointStatesMultiDof(robot, joints, [[float(v)] for v in q], physicsClientId=c_id)
            pb.performCollisionDetection(physicsClientId=c_id)
            out[k] = any(c[8] < 0 for c in pb.getContactPoints(bodyA=robot, physicsClientId=c_id))
        return out


def _quat_z_to(direction: np.ndarray) -> list[float]:
    """quat_xyzw of the shortest rotation taking +z to ``direction`` (a unit vector)."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ direction)
    if c < -1 + 1e-12:
        return [1.0, 0.0, 0.0, 0.0]
    v = np.cross(z, direction)
    q = np.array([v[0], v[1], v[2], 1.0 + c])
    return (q / np.linalg.norm(q)).tolist()


def _quat_xyzw(R: np.ndarray) -> list[float]:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat().tolist()
