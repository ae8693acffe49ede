"""Factories for the evaluator's tests: a small capsule tree with the robot in front of it."""

from __future__ import annotations

import numpy as np
import pytest

from prune_eval.collision import World


def small_tree_capsules(seed: int = 0, n_branches: int = 14) -> np.ndarray:
    """(M, 8) capsules: a 1.8 m trunk and seeded side branches growing towards -y (the robot)."""
    rng = np.random.default_rng(seed)
    caps = [[0, 0, 0, 0, 0, 0.9, 0.06, 0.045], [0, 0, 0.9, 0, 0, 1.8, 0.045, 0.02]]
    for _ in range(n_branches):
        z = rng.uniform(0.4, 1.7)
        r = 0.035 * (1.8 - z) / 1.4 + 0.006
        yaw = rng.uniform(-np.pi, np.pi)
        length = rng.uniform(0.3, 0.7)
        d = np.array([np.cos(yaw), np.sin(yaw), rng.uniform(0.1, 0.6)])
        d /= np.linalg.norm(d)
        end = np.array([0, 0, z]) + length * d
        caps.append([0, 0, z, *end, r, r * 0.4])
    return np.array(caps, dtype=np.float64)


@pytest.fixture
def small_world() -> World:
    return World(small_tree_capsules())


CUTS = [
    {"position": np.array([0.0, -0.2, 0.85]), "normal": np.array([0.0, -0.4, 0.1]) / np.linalg.norm([0.0, -0.4, 0.1]),
     "radius": 0.0115, "vertex": 3, "source": "test"},
    {"position": np.array([0.2, 0.0, 1.05]), "normal": np.array([0.4, 0.0, 0.5]) / np.linalg.norm([0.4, 0.0, 0.5]),
     "radius": 0.012, "vertex": 5, "source": "test"},
]


NEIGHBOUR_CUT = {"position": np.array([0.85, 0.0, 1.0]), "normal": np.array([1.0, 0.0, 0.0]), "radius": 0.008,
                 "vertex": 8, "source": "test"}


def tree_record(tree_id: str = "t0"):
    """A dataset row: a trunk and two side branches with one cut each; the truth has an extra twig,
    the model a neighbour's branch (with a cut of the neighbour's) that the truth does not hold."""
    from prune_data.dataset import TreeRecord

    xyz = np.array([[0, 0, 0], [0, 0, 0.8], [0, 0, 1.6], [0, -0.2, 0.85], [0, -0.4, 0.9], [0.2, 0, 1.05], [0.4, 0, 1.3]])
    parent = np.array([-1, 0, 1, 1, 3, 1, 5])
    radius = np.array([0.05, 0.04, 0.02, 0.0115, 0.008, 0.012, 0.008])
    t_xyz = np.vstack([xyz, [[0.0, 0.25, 1.2]]])
    t_parent = np.append(parent, 1)
    t_radius = np.append(radius, 0.006)
    # the neighbour's wood, as the scan and so the model have it: not connected in truth, a
    # branch of the model's one skeleton here
    xyz = np.vstack([xyz, [[0.7, 0.0, 1.0], [1.0, 0.0, 1.0]]])
    parent = np.append(parent, [1, 7])
    radius = np.append(radius, [0.01, 0.008])
    rng = np.random.default_rng(0)
    pts = []
    for v in range(1, len(xyz)):
        a, b = xyz[parent[v]], xyz[v]
        t = rng.uniform(0, 1, 200)[:, None]
        pts.append(a + t * (b - a) + rng.normal(0, radius[v] / 2, (200, 3)))
    points = np.vstack(pts)
    return TreeRecord(tree_id=tree_id, origin=np.array([1000.0, 2000.0, 0.0]), before_xyz=points,
                      before_label=np.zeros(len(points), np.uint8), skeleton=(xyz, parent, radius),
                      cuts=[*CUTS, NEIGHBOUR_CUT],
                      truth={"skeleton": (t_xyz, t_parent, t_radius), "cuts": CUTS}, meta={"source": "synthetic"})


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> str:
    """A Lance tree dataset on disk holding two copies of the test tree."""
    from prune_data.dataset import write_records

    path = tmp_path_factory.mktemp("ds") / "trees.lance"
    write_records(path, [tree_record("t0"), tree_record("t1")], message="test trees", properties={"tool": "test"})
    return str(path)


def approach_configuration(checker, T_world_tcp: np.ndarray) -> np.ndarray:
    """The test's approach configuration: seeded damped least squares, unlike TRAC-IK (whose two
    solvers race each other) the same on every run and under any load."""
    from prune_eval.ik.solvers import free_ik_farthest_from_limits

    q = free_ik_farthest_from_limits(checker, T_world_tcp)
    assert q is not None, "no collision-free IK solution of the test's approach pose"
    return q
