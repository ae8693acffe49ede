"""Small row scans for the split tests: ground, upright trunks with level branches, posts, a wire.

Each surface is sampled densely (about 5 mm apart) with the point's true tree (0: none) kept
beside it, so a test can score what ``prune-data split`` did.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prune_data.io import write_points_las

ORIGIN = np.array([155000.0, 463000.0, 0.0])


def cylinder(rng: np.random.Generator, a, b, radius_m: float, spacing_m: float = 0.005) -> np.ndarray:
    """Points on the side of the cylinder from ``a`` to ``b``."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    u = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    n = max(int(length * 2 * np.pi * radius_m / spacing_m**2), 50)
    t = rng.uniform(0, length, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    return a + t[:, None] * u + radius_m * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)


def tree(rng, x: float, *, height_m: float = 1.8, branches: tuple[tuple[float, float, float], ...] = ((0.8, 0.0, 0.5),
                                                                                                     (1.3, 180.0, 0.5))):
    """A trunk at (x, 0) and level branches (height, azimuth in degrees, length), as points."""
    parts = [cylinder(rng, [x, 0, -0.02], [x, 0, height_m], 0.03)]
    for h, az, length in branches:
        d = np.array([np.cos(np.radians(az)), np.sin(np.radians(az)), 0.15])
        parts.append(cylinder(rng, [x, 0, h], np.array([x, 0, h]) + length * d / np.linalg.norm(d), 0.012))
    return np.concatenate(parts)


def ground(rng, x_lo: float, x_hi: float, spacing_m: float = 0.02) -> np.ndarray:
    n = int((x_hi - x_lo) * 2.0 / spacing_m**2)
    return np.column_stack([rng.uniform(x_lo, x_hi, n), rng.uniform(-1.0, 1.0, n), rng.normal(0, 0.003, n)])


def write_row(path: Path, parts: list[tuple[np.ndarray, int]], *, shift=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Write the points of ``parts`` ((points, true tree) pairs), moved by ``shift``; returns points and true trees."""
    pts = np.concatenate([p for p, _ in parts])
    tree_of = np.concatenate([np.full(len(p), k, np.uint16) for p, k in parts])
    write_points_las(path, pts + ORIGIN + np.asarray(shift), extra={"true_tree": tree_of})
    return pts, tree_of
