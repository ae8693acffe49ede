"""Cut defining: where the pruner cut, from a skeleton and the labelled cloud.

Takes a :class:`~prune_data.treegraph.Skeleton` and labelled points (1 removed, 0 kept,
255 ignored) in the same frame, and gives cuts (position, normal, radius, vertex, source):

``algorithm1`` (the paper's Algorithm 1, exactly)
    each vertex takes the label of its nearest labelled point (kd-tree); walking the
    graph from the root, wherever a vertex labelled 0 has a child labelled 1 there is a
    cut with t_c = the child vertex and v_c = child - parent.
``refined``
    a vertex counts as removed where it and most of its subtree are labelled 1 (so a
    lone mislabelled vertex near a junction neither makes a cut nor hides the cuts below
    it); the cut goes where the kept points end and the removed points begin along the
    edge, at least ``collar_m`` past the parent branch's surface when the edge leaves a
    junction, with the branch radius there; one cut per removed subtree.

Usage::

    cuts = define_cuts(skel, points, labels, method=CutMethod.REFINED)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from prune_data.errors import InputError
from prune_data.treegraph import Skeleton

SUBTREE_SHARE = 0.6
"""The refined method calls a vertex removed where this share of its subtree is labelled 1."""


class CutMethod(str, enum.Enum):
    ALGORITHM1 = "algorithm1"
    REFINED = "refined"


@dataclass(frozen=True)
class DefinedCut:
    """``position_m`` (3,), unit ``normal`` (3,) pointing into the removed part, ``radius_m``,
    ``vertex`` (the first removed skeleton vertex), ``source`` (the method)."""

    position_m: np.ndarray
    normal: np.ndarray
    radius_m: float
    vertex: int
    source: str


def vertex_labels(skel: Skeleton, points: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """The label of the nearest labelled (0 or 1) point of every skeleton vertex."""
    assert points.ndim == 2 and points.shape == (len(labels), 3)
    use = (labels == 0) | (labels == 1)
    if not use.any():
        raise InputError("labels", "no point is labelled 0 or 1: cuts need a labelled cloud")
    _, idx = cKDTree(points[use]).query(skel.xyz_m, k=1, workers=-1)
    return labels[use][idx].astype(np.uint8)


def define_cuts(skel: Skeleton, points: np.ndarray, labels: np.ndarray, *, method: CutMethod = CutMethod.REFINED,
                collar_m: float = 0.015) -> list[DefinedCut]:
    """Cuts where vertex labels change from 0 to 1 along the graph; see the module docstring."""
    lv = vertex_labels(skel, points, labels).astype(bool)
    p = skel.parent
    if method is CutMethod.ALGORITHM1:
        change = np.flatnonzero((p >= 0) & lv & ~lv[np.maximum(p, 0)])
        return [DefinedCut(skel.xyz_m[c].copy(), _unit(skel.xyz_m[c] - skel.xyz_m[p[c]]), float(skel.radius_m[c]),
                           int(c), method.value) for c in change]
    n_sub = np.ones(skel.n_vertices)
    n_removed = lv.astype(float)
    for v in range(skel.n_vertices - 1, 0, -1):
        n_sub[p[v]] += n_sub[v]
        n_removed[p[v]] += n_removed[v]
    removed = lv & (n_removed / n_sub >= SUBTREE_SHARE)
    change = np.flatnonzero((p >= 0) & removed & ~removed[np.maximum(p, 0)])
    tree = cKDTree(points)
    out = []
    for c in change:
        a, b = skel.xyz_m[p[c]], skel.xyz_m[c]
        length = float(np.linalg.norm(b - a))
        u = (b - a) / max(length, 1e-12)
        reach = 2.0 * max(skel.radius_m[c], skel.radius_m[p[c]]) + 0.01
        near = np.asarray(tree.query_ball_point(0.5 * (a + b), 0.5 * length + reach), dtype=np.int64)
        t = np.clip((points[near] - a) @ u, 0.0, length) if near.size else np.zeros(0)
        kept_t, removed_t = t[labels[near] == 0], t[labels[near] == 1]
        s = 0.5 * (np.percentile(kept_t, 95) + np.percentile(removed_t, 5)) if kept_t.size and removed_t.size else 0.5 * length
        junction = len(skel.children[p[c]]) > 1
        if junction:
            s = max(s, skel.radius_m[p[c]] + collar_m)
        s = float(np.clip(s, 0.0, length))
        frac = s / max(length, 1e-12)
        r0 = skel.radius_m[c] if junction else skel.radius_m[p[c]]
        out.append(DefinedCut(a + s * u, u, float((1 - frac) * r0 + frac * skel.radius_m[c]), int(c), method.value))
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.array([0.0, 0.0, 1.0])
