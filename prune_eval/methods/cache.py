"""Per-process caches of a trial's set-up: collision checkers, PyBullet scenes and the like.

Takes a world and a base pose; gives the object built for them, built once per process and kept
while the trials of one (tree, base pose) follow each other. Keyed by the world's content, so
another tree with the same id (another dataset or version, a Ray worker's next task) never gets it.

Usage::

    checker_of(world, T_world_base)                 # a CollisionChecker
    scene_of(world, T_world_base, kind="plan-scene")  # PyBullet's scene of the planning model
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from prune_eval.collision import CollisionChecker, World

_CACHE: OrderedDict = OrderedDict()
CACHE_PER_KIND = 2
"""Checkers and scenes kept per kind: the trials of one (tree, base) pose follow each other."""


def cached(kind: str, world: World, T_world_base: np.ndarray, make):
    """``make()``'s object for (kind, world, base pose), built on the first call; the oldest of a
    kind is closed (when it can be) once ``CACHE_PER_KIND`` newer ones are kept."""
    key = (kind, world.digest, np.ascontiguousarray(T_world_base, dtype=np.float64).tobytes())
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    same_kind = [k for k in _CACHE if k[0] == kind]
    for old in same_kind[: max(len(same_kind) - CACHE_PER_KIND + 1, 0)]:
        stale = _CACHE.pop(old)
        if hasattr(stale, "close"):
            stale.close()
    _CACHE[key] = make()
    return _CACHE[key]


def checker_of(world: World, T_world_base: np.ndarray) -> CollisionChecker:
    """The compiled collision checker of ``world`` seen from the base pose."""
    return cached("checker", world, T_world_base, lambda: CollisionChecker(world, T_world_base))


def scene_of(world: World, T_world_base: np.ndarray, kind: str = "scene"):
    """The PyBullet scene of a world (``kind``: "scene" for execution, "plan-scene" for the model)."""
    from prune_eval.scene import Scene

    return cached(kind, world, T_world_base, lambda: Scene(world, T_world_base))
