"""A small cylinder model of a tree, written by the tests themselves (CearLab QSM text)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def model_cylinders() -> np.ndarray:
    """Rows ``x y z vx vy vz r``: a 1.8 m stem in three pieces, four laterals of two pieces
    each, and on every lateral a vertical shoot (a water sprout) and a sideways one."""
    rows = []
    for k in range(3):
        rows.append([0, 0, 0.6 * k, 0, 0, 0.6, 0.03 - 0.005 * k])
    for j, (z, az) in enumerate(zip((0.5, 0.8, 1.1, 1.4), (0.0, 1.8, 3.6, 5.2))):
        d = np.array([np.cos(az), np.sin(az), 0.25])
        d /= np.linalg.norm(d)
        a = np.array([0.0, 0.0, z])
        for _ in range(2):
            rows.append([*a, *(0.4 * d), 0.012 - 0.002 * j])
            a = a + 0.4 * d
        mid = np.array([0.0, 0.0, z]) + 0.5 * d
        rows.append([*mid, 0, 0, 0.25, 0.005])
        side = np.cross(d, [0.0, 0.0, 1.0])
        rows.append([*(mid - 0.2 * d), *(0.2 * side / np.linalg.norm(side)), 0.005])
    return np.array(rows, dtype=float)


def write_model(path: Path, rows: np.ndarray | None = None) -> Path:
    rows = model_cylinders() if rows is None else rows
    lines = [str(len(rows))] + [" ".join(f"{v:.5f}" for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path
