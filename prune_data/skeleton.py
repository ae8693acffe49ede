"""Tree reconstruction: from a tree point cloud to a skeleton with radii (AdTree's role).

Takes (N, 3) float64 tree points and gives a :class:`~prune_data.treegraph.Skeleton`
(vertices, parent links, radius per vertex), plus the points no cylinder explains.
Steps, after AdTree (Du et al. 2019) where it is strong and departing where it is weak
for pruning:

1. voxel-downsample to ``voxel_m`` (bounded work at 1M points); a k-nearest-neighbour
   graph with edges up to ``link_m`` (AdTree uses a Delaunay triangulation; the kNN graph
   gives the same shortest paths on scan data and no slivers); pieces that occlusion
   cut off are bridged to the largest one by their closest point within ``bridge_m``
   (a Delaunay graph is connected by construction; this does the same for gaps a tree
   can have); what stays apart is dropped, and counted;
2. the shortest-path tree from the root, the lowest point;
3. level sets of the geodesic distance in steps of ``step_m`` (at least 1.5 point
   spacings): the points of one level
   that hang together form one skeleton vertex (their centroid); its parent is the
   vertex of the level below that holds most of their shortest-path predecessors;
4. branches shorter than ``min_branch_m`` at tips are removed as spurious, chains are
   smoothed (``smooth_passes`` of Laplacian smoothing with junctions fixed);
5. radii fitted to the points where a vertex has at least ``min_fit_points`` (a circle
   fit in the plane across the branch), else by the pipe rule from the fitted radii
   around them (AdTree assigns all radii by an allometric rule from the trunk);
6. points farther than ``leftover_m`` from every cylinder are returned as leftovers,
   so that collision checking can include what the model missed.

Usage::

    result = reconstruct(points_local, ReconstructConfig())
    result.skeleton, result.leftover_points
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from prune_data.errors import ConfigError, ReconstructionError
from prune_data.geometry import check_shape, kdtree, median_spacing, voxel_downsample
from prune_data.treegraph import Skeleton

PIPE_EXPONENT = 2.5
STEP_SPACINGS = 1.5
MIN_SPREAD_POINTS = 3


@dataclass(frozen=True)
class ReconstructConfig:
    """Parameters of :func:`reconstruct` (metres)."""

    voxel_m: float = 0.01
    neighbours: int = 6
    link_m: float = 0.05
    step_m: float = 0.02
    min_branch_m: float = 0.03
    smooth_passes: int = 1
    min_fit_points: int = 12
    min_radius_m: float = 0.002
    leftover_m: float = 0.015
    bridge_m: float = 0.5

    def __post_init__(self) -> None:
        for name in ("voxel_m", "link_m", "step_m", "min_radius_m", "leftover_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if self.neighbours < 2:
            raise ConfigError("neighbours must be at least 2")


@dataclass(frozen=True)
class Reconstruction:
    """``skeleton``; ``leftover_points`` (M, 3) the points farther than ``leftover_m`` from every
    cylinder; ``dropped_points`` how many input points lay outside the largest connected part;
    ``fitted`` (V,) bool, whose radius was fitted to points rather than ruled."""

    skeleton: Skeleton
    leftover_points: np.ndarray
    dropped_points: int
    fitted: np.ndarray


def reconstruct(points: np.ndarray, config: ReconstructConfig = ReconstructConfig()) -> Reconstruction:
    """Reconstruct a skeleton; see the module docstring."""
    points = np.asarray(points, dtype=np.float64)
    check_shape(points, (None, 3), "points")
    if len(points) < 20:
        raise ReconstructionError(f"{len(points)} points are too few to reconstruct a tree (need at least 20)")
    centres, inverse = voxel_downsample(points, config.voxel_m)
    n = len(centres)
    # sparse scans (the AdTree samples have 1.4-2 cm spacing) need wider level sets
    step_m = max(config.step_m, STEP_SPACINGS * median_spacing(centres))
    k = min(config.neighbours + 1, n)
    dist, idx = kdtree(centres).query(centres, k=k, distance_upper_bound=config.link_m, workers=-1)
    ok = np.isfinite(dist[:, 1:])
    rows = np.repeat(np.arange(n), k - 1)[ok.ravel()]
    cols = idx[:, 1:][ok]
    graph = coo_matrix((dist[:, 1:][ok], (rows, cols)), shape=(n, n)).tocsr()
    graph = graph.maximum(graph.T)
    graph = _bridge(graph, centres, config.bridge_m)
    _, comp = connected_components(graph, directed=False)
    main = np.argmax(np.bincount(comp))
    keep = np.flatnonzero(comp == main)
    dropped = int((comp[inverse] != main).sum())
    sub = graph[keep][:, keep]
    c = centres[keep]
    root = int(np.argmin(c[:, 2]))
    geo, pred = dijkstra(sub, directed=False, indices=root, return_predecessors=True)
    level = np.floor(geo / step_m).astype(np.int64)

    # clusters: connected pieces of each level (edges joining two points of one level)
    coo = sub.tocoo()
    same = level[coo.row] == level[coo.col]
    lg = coo_matrix((np.ones(same.sum()), (coo.row[same], coo.col[same])), shape=sub.shape)
    _, cluster = connected_components(lg, directed=False)
    order = np.argsort(level, kind="stable")
    ids, first = np.unique(cluster[order], return_index=True)
    cluster_order = ids[np.argsort(first)]  # clusters by increasing level
    new_id = np.empty(cluster.max() + 1, dtype=np.int64)
    new_id[cluster_order] = np.arange(len(cluster_order))
    cl = new_id[cluster]
    m = len(cluster_order)
    xyz = np.column_stack([np.bincount(cl, weights=c[:, a], minlength=m) for a in range(3)]) / np.bincount(cl, minlength=m)[:, None]
    parent = np.full(m, -1, dtype=np.int64)
    has_pred = pred >= 0
    votes = coo_matrix((np.ones(has_pred.sum()), (cl[has_pred], cl[pred[has_pred]])), shape=(m, m)).tocsr()
    votes.setdiag(0)
    votes.eliminate_zeros()
    for v in range(1, m):
        row = votes.getrow(v)
        if row.nnz:
            parent[v] = row.indices[np.argmax(row.data)]
    root_cl = cl[root]
    parent[root_cl] = -1
    parent[(parent < 0) & (np.arange(m) != root_cl)] = root_cl
    skel_xyz, skel_parent, members = _reorder(xyz, parent, root_cl, cl)
    skel_xyz, skel_parent, members = _prune(skel_xyz, skel_parent, members, config.min_branch_m)
    skel_xyz = _smooth(skel_xyz, skel_parent, config.smooth_passes)
    vertex_of_centre = np.full(len(centres), -1, dtype=np.int64)
    vertex_of_centre[keep] = members
    radius, fitted = _radii(skel_xyz, skel_parent, points, vertex_of_centre[inverse], config)
    skel = Skeleton(skel_xyz, skel_parent, radius)
    leftover = points[_unexplained(skel, points, config.leftover_m)]
    return Reconstruction(skel, leftover, dropped, fitted)


def _reorder(xyz: np.ndarray, parent: np.ndarray, root: int, member: np.ndarray):
    """Breadth-first renumbering from ``root`` (parents precede children)."""
    m = len(xyz)
    kids: list[list[int]] = [[] for _ in range(m)]
    for v in range(m):
        if parent[v] >= 0:
            kids[parent[v]].append(v)
    order, head = [root], 0
    while head < len(order):
        order.extend(kids[order[head]])
        head += 1
    new_of = np.full(m, -1, dtype=np.int64)
    new_of[order] = np.arange(len(order))
    order = np.asarray(order)
    new_parent = np.where(parent[order] >= 0, new_of[np.maximum(parent[order], 0)], -1)
    return xyz[order], new_parent, new_of[member]


def _prune(xyz: np.ndarray, parent: np.ndarray, members: np.ndarray, min_branch_m: float):
    """Remove side branches shorter than ``min_branch_m``; their points join the junction."""
    skel = Skeleton(xyz, parent, np.ones(len(xyz)))
    drop = np.zeros(len(xyz), dtype=bool)
    owner = np.arange(len(xyz))
    for v in range(1, len(xyz)):
        p = parent[v]
        if drop[p]:
            drop[v] = True
            owner[v] = owner[p]
        elif skel.main_child[p] != v and skel.subtree_length_m[v] < min_branch_m:
            drop[v] = True
            owner[v] = p
    keep = np.flatnonzero(~drop)
    new_of = np.full(len(xyz), -1, dtype=np.int64)
    new_of[keep] = np.arange(len(keep))
    new_parent = np.where(parent[keep] >= 0, new_of[np.maximum(parent[keep], 0)], -1)
    return xyz[keep], new_parent, np.where(members >= 0, new_of[owner[np.maximum(members, 0)]], -1)


def _smooth(xyz: np.ndarray, parent: np.ndarray, passes: int) -> np.ndarray:
    """Laplacian smoothing of chain vertices (one parent, one child); ends and junctions stay."""
    n_child = np.bincount(parent[parent >= 0], minlength=len(xyz))
    child = np.full(len(xyz), -1, dtype=np.int64)
    child[parent[parent >= 0]] = np.flatnonzero(parent >= 0)
    inner = np.flatnonzero((parent >= 0) & (n_child == 1))
    out = xyz.copy()
    for _ in range(passes):
        out[inner] = 0.25 * out[parent[inner]] + 0.5 * out[inner] + 0.25 * out[child[inner]]
    return out


def _circle_radius(pts2d: np.ndarray) -> tuple[float, float]:
    """Algebraic (Kasa) circle fit; returns radius and RMS residual."""
    A = np.column_stack([2 * pts2d, np.ones(len(pts2d))])
    b = (pts2d**2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    centre = sol[:2]
    r = float(np.sqrt(max(sol[2] + centre @ centre, 0.0)))
    res = np.linalg.norm(pts2d - centre, axis=1) - r
    return r, float(np.sqrt(np.mean(res**2)))


def _radii(xyz, parent, points, vertex_of_point, config: ReconstructConfig):
    """Fitted radii where a vertex has enough points, the pipe rule elsewhere."""
    v_n = len(xyz)
    radius = np.full(v_n, np.nan)
    spread_r = np.full(v_n, np.nan)
    order = np.argsort(vertex_of_point, kind="stable")
    bounds = np.searchsorted(vertex_of_point[order], np.arange(v_n + 1))
    children = np.full(v_n, -1, dtype=np.int64)
    children[parent[parent >= 0]] = np.flatnonzero(parent >= 0)
    for v in range(v_n):
        idx = order[bounds[v]:bounds[v + 1]]
        other = parent[v] if parent[v] >= 0 else children[v]
        if len(idx) < MIN_SPREAD_POINTS or other < 0:
            continue
        axis = xyz[v] - xyz[other]
        axis /= np.linalg.norm(axis) + 1e-12
        u = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        w = np.cross(axis, u)
        rel = points[idx] - xyz[v]
        spread = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
        if len(idx) >= config.min_fit_points:
            r, rms = _circle_radius(np.column_stack([rel @ u, rel @ w]))
            if np.isfinite(r) and rms < 0.3 * max(r, 1e-6) and r < 2.0 * np.percentile(spread, 95):
                radius[v] = max(r, config.min_radius_m)
                continue
        # too few points for a circle: their median distance from the axis
        spread_r[v] = max(float(np.median(spread)), config.min_radius_m)
    fitted = np.isfinite(radius)
    has_spread = ~fitted & np.isfinite(spread_r)
    radius[has_spread] = spread_r[has_spread]
    length = Skeleton(xyz, parent, np.ones(v_n)).subtree_length_m
    length = np.maximum(length, config.step_m)
    if fitted.sum() >= 3:
        alpha = np.median(np.log(radius[fitted]) - np.log(length[fitted]) / PIPE_EXPONENT)
    else:
        alpha = np.log(0.02) - np.log(length[0]) / PIPE_EXPONENT
    ruled = np.exp(alpha) * length ** (1.0 / PIPE_EXPONENT)
    rule = ~np.isfinite(radius)
    radius[rule] = ruled[rule]
    return np.maximum(radius, config.min_radius_m), fitted


def cylinder_distance(skel: Skeleton, points: np.ndarray, *, sample_m: float = 0.005) -> np.ndarray:
    """Distance (m) from each point to the nearest cylinder surface of the skeleton's edges (< 0 inside)."""
    r_start, r_end = skel.edge_radii()
    v = np.arange(1, skel.n_vertices)
    a, b = skel.xyz_m[skel.parent[v]], skel.xyz_m[v]
    n = np.maximum(2, np.ceil(np.linalg.norm(b - a, axis=1) / sample_m).astype(int))
    seg = np.repeat(np.arange(len(v)), n)
    t = np.concatenate([np.linspace(0, 1, k) for k in n])
    axis_pts = a[seg] + t[:, None] * (b[seg] - a[seg])
    axis_r = r_start[v][seg] + t * (r_end[v][seg] - r_start[v][seg])
    if len(axis_pts) == 0:
        return np.linalg.norm(points - skel.xyz_m[0], axis=1)
    d, i = kdtree(axis_pts).query(points, k=4, workers=-1)
    return (d - axis_r[i]).min(axis=1)


def _unexplained(skel: Skeleton, points: np.ndarray, tolerance_m: float) -> np.ndarray:
    return np.abs(cylinder_distance(skel, points)) > tolerance_m


def _bridge(graph, centres: np.ndarray, bridge_m: float, *, rounds: int = 8):
    """Join components to the largest by their closest pair of points, if closer than
    ``bridge_m``; repeated, so that a piece can join through another that joined before."""
    for _ in range(rounds):
        joined = _bridge_once(graph, centres, bridge_m)
        if joined is graph:
            return graph
        graph = joined
    return graph


def _bridge_once(graph, centres: np.ndarray, bridge_m: float):
    n_comp, comp = connected_components(graph, directed=False)
    if n_comp == 1:
        return graph
    main = np.argmax(np.bincount(comp))
    inside = np.flatnonzero(comp == main)
    outside = np.flatnonzero(comp != main)
    d, j = kdtree(centres[inside]).query(centres[outside], k=1, distance_upper_bound=bridge_m, workers=-1)
    ok = np.isfinite(d)
    if not ok.any():
        return graph
    out_c = comp[outside[ok]]
    order = np.lexsort((d[ok], out_c))
    first = order[np.r_[True, out_c[order][1:] != out_c[order][:-1]]]
    a, b, w = outside[ok][first], inside[j[ok][first]], d[ok][first]
    bridges = coo_matrix((np.r_[w, w] + 1e-9, (np.r_[a, b], np.r_[b, a])), shape=graph.shape).tocsr()
    return graph + bridges
