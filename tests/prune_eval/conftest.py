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
