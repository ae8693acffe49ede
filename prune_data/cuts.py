"""Cut defining: where the pruner cut, from a skeleton and the labelled cloud.

Takes a :class:`~prune_data.treegraph.Skeleton` and labelled points (1 removed, 0 kept,
255 ignored) in the same frame, and gives cuts (position, normal, radius, vertex, source):

``algorithm1`` (the paper's Algorithm 1, exactly)
    each vertex takes the label of its nearest labelled point (kd-tree); walking the
    graph from the root, wherever a vertex labelled 0 has a child labelled 1 there is a
    cut with t_c = the child vertex and v_c = child - parent.
``refined``
    from the points, not the skeleton: each connected piece of removed points (linked
    within 4 point spacings, at least 10 points: twice a cylinder's five parameters) is one
    removed branch; candidate cuts lie at the large patches where it meets the kept points
    (at least half the size of its largest: the ring around a stub), each at the quarter of
    the patch closest to the kept points (a shoot leaving its parent at a slant stays within
    the contact distance for centimetres, and the cut is where it meets the parent), unless
    removed points lie on both sides of a patch
    (a brush past another branch, not the end of the piece), with the normal along the
    piece's principal axis there and the radius as the points' median distance from that
    axis. The piece's cut is the thickest candidate (a tip resting on another branch is an
    end too, but a thin one); a piece with no candidate is searched again with a three
    times wider contact distance (a junction the scan saw only from afar), and gets no cut
    if it still has none. A piece whose cut has another removed piece on its branch
    within 8 cm behind it (walking back along the cut's axis inside the branch's cylinder,
    before the axis enters other wood) is a fragment beyond a label gap and gets no cut of
    its own. Two removed branches that touch each other make one piece and
    get one cut: the price of not cutting at every brush. A skeleton
    built from sparse points often joins a thin shoot to its parent centimetres from
    where it grows, which would move the cut there; the skeleton vertex just past each
    cut is still reported.

Usage::

    cuts = define_cuts(skel, points, labels, method=CutMethod.REFINED)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from prune_data.errors import ReconstructionError
from prune_data.geometry import check_shape, median_spacing, radius_components
from prune_data.treegraph import Skeleton

LOCAL_M = 0.04
"""Removed points within this of the boundary give the cut's normal and radius."""
LINK_SPACINGS = 4.0
"""Removed points closer than this many point spacings belong to one removed piece."""
CONTACT_SPACINGS = 3.0
"""Removed points this close (in spacings) to a kept point are where the piece was cut."""
MIN_PIECE_POINTS = 10
"""A removed piece needs twice as many points as a cylinder has parameters (axis direction 2,
axis position 2, radius 1) to give a cut's normal and radius; a smaller one is a speck."""
CORE_SHARE = 0.25
"""The quarter of a contact patch closest to the kept points marks where the piece meets them."""
FRAGMENT_GAP_M = 0.08
"""How far behind a cut another removed piece on the same branch makes it a fragment: twice the
local window, longer than the label gaps inside removed branches of the real-geometry orchard."""
BEHIND_M = 0.01
MAX_BEHIND_SHARE = 0.25
"""A contact with more than this share of the nearby removed points 1 cm behind it is a
brush past another branch, not a cut."""
OCCLUDED_CONTACT_SHARE = 3.0
"""A piece with no ending contact is searched again with this many times the contact distance
(the junction was occluded); a piece that still has none gets no cut."""
MIN_PATCH_POINTS = 5
PATCH_SHARE = 0.5
"""Besides the largest, a contact patch this share of it (and 5 points) is a junction of its own."""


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
    check_shape(points, (len(labels), 3), "labelled points")
    use = (labels == 0) | (labels == 1)
    if not use.any():
        raise ReconstructionError("no point is labelled 0 or 1: cuts need a labelled cloud")
    _, idx = cKDTree(points[use]).query(skel.xyz_m, k=1, workers=-1)
    return labels[use][idx].astype(np.uint8)


def define_cuts(skel: Skeleton, points: np.ndarray, labels: np.ndarray, *, method: CutMethod = CutMethod.REFINED) -> list[DefinedCut]:
    """Cuts where vertex labels change from 0 to 1 along the graph; see the module docstring."""
    if method is CutMethod.ALGORITHM1:
        lv = vertex_labels(skel, points, labels).astype(bool)
        p = skel.parent
        change = np.flatnonzero((p >= 0) & lv & ~lv[np.maximum(p, 0)])
        return [DefinedCut(skel.xyz_m[c].copy(), _unit(skel.xyz_m[c] - skel.xyz_m[p[c]]), float(skel.radius_m[c]),
                           int(c), method.value) for c in change]
    if not ((labels == 0) | (labels == 1)).any():
        raise ReconstructionError("no point is labelled 0 or 1: cuts need a labelled cloud")
    cuts = _point_cuts(points, labels, source=method.value)
    if not cuts:
        return []
    # the skeleton vertex just past each cut, for the dataset's cut.vertex
    _, vertex = cKDTree(skel.xyz_m).query(np.array([c.position_m + 0.01 * c.normal for c in cuts]), k=1)
    return [DefinedCut(c.position_m, c.normal, c.radius_m, int(v), c.source) for c, v in zip(cuts, vertex, strict=True)]


def _point_cuts(points: np.ndarray, labels: np.ndarray, *, source: str) -> list[DefinedCut]:
    """One cut per connected piece of removed points, where it meets the kept points."""
    removed = np.flatnonzero(labels == 1)
    kept = np.flatnonzero(labels == 0)
    if removed.size == 0 or kept.size == 0:
        return []
    spacing = median_spacing(points[removed])
    link = max(LINK_SPACINGS * spacing, 0.01)
    comp = radius_components(points[removed], link, voxel_m=link / 3.0)
    gap, near = cKDTree(points[kept]).query(points[removed], k=1, workers=-1)
    contact_m = max(CONTACT_SPACINGS * spacing, 0.005)
    used = np.flatnonzero((labels == 0) | (labels == 1))
    used_tree = cKDTree(points[used])
    # each used point's removed piece, -1 for kept points and for specks (too small to be a piece)
    comp_of = np.full(len(used), -1)
    comp_of[np.searchsorted(used, removed)] = np.where(np.bincount(comp)[comp] >= MIN_PIECE_POINTS, comp, -1)
    used_points = points[used]
    out = []
    for k in np.unique(comp):
        mine = np.flatnonzero(comp == k)
        if mine.size < MIN_PIECE_POINTS:
            continue
        # a junction the scan did not see up close leaves a gap: look wider before giving up
        for reach_m in (contact_m, OCCLUDED_CONTACT_SHARE * contact_m):
            ends = _piece_ends(points, removed, kept, mine, gap, near, reach_m, link, source)
            if ends:
                # a shoot whose tip rests on another branch ends there too, but with its thin
                # tip; its junction shows its base
                cut = max(ends, key=lambda c: c.radius_m)
                if not _is_fragment(used_points, used_tree, comp_of, k, cut, spacing):
                    out.append(cut)
                break
    return out


def _is_fragment(points, tree, comp_of, piece, cut, spacing) -> bool:
    """Whether another removed piece lies on this cut's branch just behind it: walking back along
    the cut's axis for ``FRAGMENT_GAP_M`` inside the branch's cylinder, removed points of another
    piece come before the axis enters other wood. Labels with a gap inside one removed branch
    split it in two; the piece beyond the gap is a fragment and its boundary no cut."""
    r = cut.radius_m
    step = max(spacing, 0.002)
    for t in np.arange(step, FRAGMENT_GAP_M, step):
        c = cut.position_m - t * cut.normal
        idx = np.asarray(tree.query_ball_point(c, r + 1.5 * spacing), dtype=np.int64)
        if idx.size == 0:
            continue
        v = points[idx] - c
        along = v @ cut.normal
        slab = np.abs(along) < step
        if not slab.any():
            continue
        ids = idx[slab]
        if ((comp_of[ids] >= 0) & (comp_of[ids] != piece)).any():
            return True
        radial = np.linalg.norm(v[slab] - np.outer(along[slab], cut.normal), axis=1)
        if (radial < 0.5 * r).any():  # the axis enters other wood: the junction, not a gap
            return False
    return False


def _piece_ends(points, removed, kept, mine, gap, near, contact_m, link, source) -> list[DefinedCut]:
    """The candidate cuts of one removed piece: its contact patches with the kept points that end it."""
    touching = mine[gap[mine] < contact_m]
    if touching.size == 0:
        return []
    # a junction is a large patch of contact (a ring around the stub); a brush past another
    # branch is a small one
    patches = radius_components(points[removed[touching]], 2 * link)
    sizes = np.bincount(patches)
    big = np.flatnonzero((sizes >= max(MIN_PATCH_POINTS, PATCH_SHARE * sizes.max())) | (sizes == sizes.max()))
    ends = []
    for patch in big:
        ring = touching[patches == patch]
        # a shoot leaving its parent at a slant lies within the contact distance for
        # centimetres; the cut is where it meets the kept wood: the patch's closest points
        ring = ring[gap[ring] <= np.quantile(gap[ring], CORE_SHARE)]
        start = 0.5 * (points[removed[ring]].mean(axis=0) + points[kept[near[ring]]].mean(axis=0))
        local = points[removed[mine]][np.linalg.norm(points[removed[mine]] - start, axis=1) < LOCAL_M]
        if len(local) < 5:
            continue
        centred = local - local.mean(axis=0)
        axis = np.linalg.svd(centred, full_matrices=False)[2][0]
        if axis @ (local.mean(axis=0) - start) < 0:
            axis = -axis
        radial = np.linalg.norm(centred - np.outer(centred @ axis, axis), axis=1)
        # a cut ends the removed piece: its points lie beyond the patch, not on both sides of it
        if float(((local - start) @ axis < -BEHIND_M).mean()) <= MAX_BEHIND_SHARE:
            ends.append(DefinedCut(start, axis, max(float(np.median(radial)), 0.001), -1, source))
    return ends


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.array([0.0, 0.0, 1.0])


def write_cuts_parquet(path, positions_m: np.ndarray, normals: np.ndarray, radii_m, vertices, sources, *, overwrite: bool) -> None:
    """Cuts as Parquet: ``cut_id, x, y, z, nx, ny, nz, radius, vertex, source`` (positions in the caller's frame)."""
    import pyarrow as pa

    from prune_data.io import write_parquet
    from prune_data.outputs import Kind

    positions_m = np.asarray(positions_m, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    write_parquet(path, pa.table({
        "cut_id": pa.array(np.arange(len(positions_m), dtype=np.int32)),
        "x": positions_m[:, 0], "y": positions_m[:, 1], "z": positions_m[:, 2],
        "nx": normals[:, 0], "ny": normals[:, 1], "nz": normals[:, 2],
        "radius": pa.array(list(radii_m), pa.float32()), "vertex": pa.array(list(vertices), pa.int32()),
        "source": pa.array(list(sources), pa.string()),
    }), overwrite=overwrite, kind=Kind.CUTS)
