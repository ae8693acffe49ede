"""Architecture statistics of a tree skeleton, to hold procedural trees against real ones.

Takes a :class:`~prune_data.treegraph.Skeleton` (a true skeleton of the simulator, procedural or
read from a cylinder model) and gives the statistics ``docs/synth.md`` compares:

``laterals_per_m``
    branches growing from the leader (order 1) per metre of leader;
``lateral_base_diameter_m``
    each lateral's diameter at its first vertex (a list: a distribution);
``branching_angle_deg``
    the angle between each branch's first 10 cm and its parent's direction at the junction
    (a list);
``touching_share``
    the share of branches of order 1 or more whose surface comes within ``TOUCH_M`` of another
    branch that is neither its parent nor its child, away from their junctions (farther than
    ``JUNCTION_M`` from where either grows: siblings touch where they start), the contacts where
    labelling is hardest;
``tips_per_m``
    branch tips per metre of wood (twig density).

Usage::

    stats = tree_statistics(skel)
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from prune_data.treegraph import Skeleton

TOUCH_M = 0.01
"""Surfaces this close count as touching or crossing."""
SAMPLE_M = 0.01
"""Branch axes are sampled this finely for the contact test."""
JUNCTION_M = 0.05


def _direction(skel: Skeleton, vertices: np.ndarray, start: np.ndarray, length_m: float = 0.1) -> np.ndarray:
    pts = skel.xyz_m[vertices]
    far = pts[min(int(np.searchsorted(np.linalg.norm(pts - start, axis=1), length_m)), len(pts) - 1)]
    d = far - start
    n = np.linalg.norm(d)
    return d / n if n > 0 else np.array([0.0, 0.0, 1.0])


def tree_statistics(skel: Skeleton) -> dict:
    """The statistics of the module docstring; lists are per branch."""
    branches = skel.branches()
    leader = branches[0]
    edge = np.zeros(skel.n_vertices)
    edge[1:] = np.linalg.norm(skel.xyz_m[1:] - skel.xyz_m[skel.parent[1:]], axis=1)
    leader_m = float(edge[leader.vertices].sum())
    laterals = [b for b in branches if b.order == 1]
    angles = []
    for b in branches[1:]:
        j = skel.xyz_m[b.junction]
        own = _direction(skel, b.vertices, j)
        p = skel.parent[b.junction]
        parent_dir = skel.xyz_m[b.junction] - skel.xyz_m[p] if p >= 0 else np.array([0.0, 0.0, 1.0])
        parent_dir = parent_dir / max(np.linalg.norm(parent_dir), 1e-12)
        angles.append(float(np.degrees(np.arccos(np.clip(own @ parent_dir, -1.0, 1.0)))))
    return {
        "laterals_per_m": len(laterals) / max(leader_m, 1e-9),
        "lateral_base_diameter_m": [float(2 * skel.radius_m[b.vertices[0]]) for b in laterals],
        "branching_angle_deg": angles,
        "touching_share": _touching_share(skel, branches),
        "tips_per_m": sum(1 for kids in skel.children if not kids) / max(float(edge.sum()), 1e-9),
    }


def _touching_share(skel: Skeleton, branches) -> float:
    """Share of branches (order >= 1) whose surface comes within ``TOUCH_M`` of a non-adjacent branch."""
    owner = np.full(skel.n_vertices, -1)
    for b in branches:
        owner[b.vertices] = b.index
    v = np.flatnonzero(skel.parent >= 0)
    a, b_ = skel.xyz_m[skel.parent[v]], skel.xyz_m[v]
    n = np.maximum(1, np.ceil(np.linalg.norm(b_ - a, axis=1) / SAMPLE_M).astype(int))
    seg = np.repeat(np.arange(len(v)), n)
    t = np.concatenate([(np.arange(k) + 0.5) / k for k in n])
    pts = a[seg] + t[:, None] * (b_[seg] - a[seg])
    radius = skel.radius_m[v][seg]
    br = owner[v][seg]
    start = np.array([skel.xyz_m[b.junction] if b.junction >= 0 else skel.xyz_m[0] for b in branches])
    away = np.linalg.norm(pts - start[br], axis=1) > JUNCTION_M
    pts, radius, br = pts[away], radius[away], br[away]
    parent_branch = np.array([b.parent_branch for b in branches])
    reach = 2 * float(skel.radius_m.max()) + TOUCH_M
    touching = np.zeros(len(branches), dtype=bool)
    for i, j in cKDTree(pts).query_pairs(reach, output_type="ndarray"):
        bi, bj = br[i], br[j]
        if bi == bj or parent_branch[bi] == bj or parent_branch[bj] == bi:
            continue
        if np.linalg.norm(pts[i] - pts[j]) - radius[i] - radius[j] < TOUCH_M:
            touching[bi] = touching[bj] = True
    side = np.array([b.order >= 1 for b in branches])
    return float(touching[side].mean()) if side.any() else 0.0


def summarise(stats: list[dict]) -> dict:
    """Medians over trees (per-tree figures) and pooled quartiles (per-branch lists)."""
    out = {}
    for key in stats[0]:
        values = [s[key] for s in stats]
        if isinstance(values[0], list):
            pooled = np.concatenate([np.asarray(v, float) for v in values if v]) if any(values) else np.zeros(0)
            out[key] = {q: float(np.percentile(pooled, p)) for q, p in (("p25", 25), ("median", 50), ("p75", 75))} if pooled.size else None
        else:
            out[key] = float(np.median(values))
    return out
