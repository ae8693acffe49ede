"""Cut defining: where the pruner cut, from a skeleton and the labelled cloud.

Takes a :class:`~prune_data.treegraph.Skeleton` and labelled points (1 removed, 0 kept,
255 ignored) in the same frame, and gives cuts (position, normal, radius, vertex, source):

``algorithm1`` (the paper's Algorithm 1, exactly)
    each vertex takes the label of its nearest labelled point (kd-tree); walking the
    graph from the root, wherever a vertex labelled 0 has a child labelled 1 there is a
    cut with t_c = the child vertex and v_c = child - parent.
``refined``
    from the points, not the skeleton: each connected piece of removed points (linked within 4 point
    spacings, at least 10 points: twice a cylinder's five parameters) is one removed branch, and its
    cut is at one of its ends. An end is a point that no point within 2 cm goes past, measured along
    the piece (shortest paths through its voxels of 3.3 mm, from one end of its longest path); a
    branched piece has several, a straight one two. Of the ends that touch the kept points (within 3
    point spacings), the cut is at one the tree's wood enters the piece by: the shortest paths from
    the root (the lowest point of the labelled wood's largest connected part, through its voxels of
    1 cm) reach the end nearest the root first, and an end whose shortest path runs through the
    piece from that one (within a voxel) is a tip. Where the wood reaches more touching ends than
    one from outside the piece, the cut is at the thickest of them: a shoot's base is its thickest
    part, while how much of an end touches says more of how the scan saw the junction than of the
    wood (a base seen from one side touches less than a tip pressed into a limb). The cut sits on
    the piece's axis (the principal axis of the piece within 4 cm of the end) where its points end,
    with the normal along that axis and the radius as the points' median distance from it. Where
    that window is less than 1.5 times as long as it is wide (its first principal spread against its
    second: a limb of 11 mm and more, whose 4 cm window is hardly longer than its width), its
    principal axis leans, and the axis is the direction the window's surface normals are most nearly
    perpendicular to. A piece with no end touching kept wood is searched again with a three times
    wider contact distance (a junction the scan saw only from afar), and gets no cut if it still has
    none. A piece whose cut has another removed piece on its branch within 8 cm behind it (walking
    back along the cut's axis inside the branch's cylinder: any of its points before the axis enters
    other wood, or, once it has, as many in one slab of the walk as kept points, since a label gap
    is wood labelled kept on the branch's own axis) is a fragment beyond a label gap and gets no cut
    of its own. So is a piece the tree's wood reaches along another removed piece that has a cut:
    the root's shortest path to its cut's end (through the labelled wood's voxels of 1 cm) passes a
    voxel that is mostly that piece's within the 8 cm of path before it, as to a side shoot of a
    removed limb that a gap in the scan or the labels parts from it; the limb's cut removes it. So,
    too, is a piece whose cut lies within 8 cm of where a larger piece with a cut touches kept wood
    at an end farther than 4 cm from that cut: a removed limb resting on kept wood there, whose
    other parts the contact zone parts from it (its shoots crossing a kept lateral, seen or labelled
    only on either side). Two removed branches that come within the link of each other (they cross,
    or grow side by side) make one piece; linked only within the contact distance (3 spacings) they
    part, and a part's cut is a second branch's cut where the piece's own cut is also a part's (the
    finer link sees the same branch) and it lies farther than 4 cm from where its part parted from
    the rest of the piece (a gap along one branch parts it at the gap).
    Branches that touch closer than the contact distance stay one piece with one cut: the price of
    not cutting at every brush. A limb much thicker than the 2 cm end reach (radius 2.5
    cm) ends in a ring whose farthest points lie apart: its cut is found at one of them, on the
    limb's side rather than its axis. A skeleton built from sparse points often joins a thin shoot
    to its parent centimetres from where it grows, which would move the cut there; the skeleton
    vertex just past each cut is still reported.

Usage::

    cuts = define_cuts(skel, points, labels, method=CutMethod.REFINED)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from prune_data.errors import ReconstructionError
from prune_data.geometry import (
    ball_members, check_shape, distance_graph, median_spacing, radius_components, voxel_downsample,
)
from prune_data.treegraph import Skeleton

LOCAL_M = 0.04
"""Removed points within this of a piece's end (along the piece) give the cut's normal and radius."""
LINK_SPACINGS = 4.0
"""Removed points closer than this many point spacings belong to one removed piece."""
CONTACT_SPACINGS = 3.0
"""An end with removed points this close (in spacings) to a kept point touches the kept wood."""
MIN_PIECE_POINTS = 10
"""A removed piece needs twice as many points as a cylinder has parameters (axis direction 2,
axis position 2, radius 1) to give a cut's normal and radius; a smaller one is a speck."""
FRAGMENT_GAP_M = 0.08
"""How far behind a cut another removed piece on the same branch makes it a fragment: twice the
local window, longer than the label gaps inside removed branches of the real-geometry orchard.
It is also how near a cut a larger piece resting on kept wood makes it one."""
END_REACH_M = 0.02
"""A point is an end of its piece when no point within this goes farther along the piece: half
the local window, so a bump on a branch's surface is no end."""
END_M = 0.01
"""The points within this of an end (along the piece) are that end: two point spacings and more.
It is also the voxel of the root's paths (:class:`_RootPaths`), so that an end spans about one, and
so the resolution of their depths: a way in shorter by less than this is no other way."""
ELONGATED = 1.5
"""An end's window whose principal spread is less than this many times its second is too short
against its width for its principal axis to be the branch's (a full ring of radius r over the
4 cm window has a ratio of 4 cm / (r sqrt 6): 1.5 at 11 mm); its axis comes from its surface normals."""
NORMAL_NEIGHBOURS = 10
"""Points whose scatter gives each surface normal of an end's window (:func:`_normals_axis`)."""
OCCLUDED_CONTACT_SHARE = 3.0
"""A piece with no end touching kept wood is searched again with this many times the contact
distance (the junction was seen only from afar); a piece that still has none gets no cut."""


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
    """One cut per removed branch, where it meets the kept points: each connected piece's, and
    a second branch's inside a piece that two touching branches make (:func:`_second_branches`)."""
    removed = np.flatnonzero(labels == 1)
    kept = np.flatnonzero(labels == 0)
    if removed.size == 0 or kept.size == 0:
        return []
    scan = _Labelled.of(points, labels, removed, kept)
    pieces = _piece_cuts(scan, _components(scan, LINK_SPACINGS), LINK_SPACINGS, source)
    if not pieces.cuts:
        return []
    cuts = list(pieces.cuts.values())
    parts = _components(scan, CONTACT_SPACINGS)
    piece_of = _majority_piece(parts, pieces.comp, int(parts.max()) + 1)
    # a second branch needs a piece with a cut that the finer link parts into two pieces' worth
    large = piece_of[(np.bincount(parts) >= MIN_PIECE_POINTS) & (piece_of >= 0)]
    if not (np.bincount(large, minlength=int(pieces.comp.max()) + 1)[list(pieces.cuts)] >= 2).any():
        return cuts
    return cuts + _second_branches(points[removed], pieces, _piece_cuts(scan, parts, CONTACT_SPACINGS, source), piece_of)


@dataclass(frozen=True)
class _Labelled:
    """What every link's pass over a labelled cloud shares: ``points`` (N, 3), the indices of its
    ``removed`` points and of the ``used`` ones (either label), ``removed_used`` (the removed ones'
    indices into ``used``), a kd-tree of the used points, each removed point's distance to the
    nearest kept one (``gap``), and the removed points' median ``spacing`` (metres)."""

    points: np.ndarray
    removed: np.ndarray
    used: np.ndarray
    removed_used: np.ndarray
    used_tree: cKDTree
    gap: np.ndarray
    spacing: float

    @classmethod
    def of(cls, points: np.ndarray, labels: np.ndarray, removed: np.ndarray, kept: np.ndarray) -> "_Labelled":
        used = np.flatnonzero((labels == 0) | (labels == 1))
        gap, _ = cKDTree(points[kept]).query(points[removed], k=1, workers=-1)
        return cls(points, removed, used, np.searchsorted(used, removed), cKDTree(points[used]), gap,
                   median_spacing(points[removed]))

    def link(self, link_spacings: float) -> float:
        """The link of ``link_spacings`` point spacings, at least 1 cm (metres)."""
        return max(link_spacings * self.spacing, 0.01)


def _components(scan: _Labelled, link_spacings: float) -> np.ndarray:
    """Each removed point's piece at a link of ``link_spacings`` point spacings: (R,) int64."""
    link = scan.link(link_spacings)
    return radius_components(scan.points[scan.removed], link, voxel_m=link / 3.0)


@dataclass(frozen=True)
class _Pieces:
    """The removed points' pieces at one link: ``comp`` (R,) each removed point's piece, and the cut
    of each piece that has one (fragments left out)."""

    comp: np.ndarray
    cuts: dict[int, DefinedCut]


def _piece_cuts(scan: _Labelled, comp: np.ndarray, link_spacings: float, source: str) -> _Pieces:
    """The cut of each piece ``comp`` of the removed points, linked within ``link_spacings`` point
    spacings (:func:`_components`): see the module docstring."""
    points, removed, spacing, gap, used, removed_used = (scan.points, scan.removed, scan.spacing, scan.gap, scan.used,
                                                          scan.removed_used)
    link = scan.link(link_spacings)
    contact_m = max(CONTACT_SPACINGS * spacing, 0.005)
    size = np.bincount(comp)  # each piece's points
    # each used point's removed piece, -1 for kept points and for specks (too small to be a piece)
    comp_of = np.full(len(used), -1)
    comp_of[removed_used] = np.where(size[comp] >= MIN_PIECE_POINTS, comp, -1)
    if (comp_of < 0).all():
        return _Pieces(comp, {})  # specks only
    used_points = points[used]
    wood = _RootPaths(used_points, link, comp_of)
    candidates = {}  # piece -> (its cut, its cut end's points as indices of used), fragments left out
    has_cut = set()  # every piece that found a cut, fragments too: its branch's cut removes it
    brushes = []  # (piece, centre): touching ends of pieces with a cut, away from that cut
    for k in np.unique(comp):
        if size[k] < MIN_PIECE_POINTS:
            continue
        mine = np.flatnonzero(comp == k)
        ends = _piece_ends(points[removed[mine]], link, source)
        cut = None
        # a junction the scan saw only from afar leaves a gap: look wider before giving up
        for reach_m in (contact_m, OCCLUDED_CONTACT_SHARE * contact_m):
            touching = np.flatnonzero([(gap[mine][at_end] < reach_m).any() for _, at_end in ends])
            if touching.size == 0:
                continue
            entries = touching
            if touching.size > 1:
                entries = touching[wood.entries(wood.voxel[removed_used[mine]], [ends[e][1] for e in touching])]
            # a shoot's base is its thickest part; how much of an end touches is the scan's view of it
            cut, at_cut = ends[entries[np.argmax([ends[e][0].radius_m for e in entries])]]
            break
        if cut is None:
            continue
        has_cut.add(int(k))
        for _, at_end in (ends[e] for e in touching):
            centre = points[removed[mine][at_end]].mean(axis=0)
            if np.linalg.norm(centre - cut.position_m) > LOCAL_M:  # not the cut's own junction
                brushes.append((int(k), centre))
        if not _is_fragment(used_points, scan.used_tree, comp_of, k, cut, spacing):
            candidates[int(k)] = (cut, removed_used[mine][at_cut])
    # a piece the wood reaches along another removed piece is that piece's branch, if it has a cut;
    # so is one whose cut lies where a larger piece with a cut brushes kept wood
    return _Pieces(comp, {k: cut for k, (cut, end_points) in candidates.items()
                          if wood.piece_before(k, wood.voxel[end_points]) not in has_cut
                          and not any(size[other] > size[k] and np.linalg.norm(centre - cut.position_m) < FRAGMENT_GAP_M
                                      for other, centre in brushes)})


def _second_branches(removed_points: np.ndarray, pieces: _Pieces, parts: _Pieces, piece_of: np.ndarray) -> list[DefinedCut]:
    """The cuts of second removed branches inside the pieces: ``pieces`` linked within
    ``LINK_SPACINGS``, ``parts`` the same removed points (R, 3) linked within ``CONTACT_SPACINGS``,
    ``piece_of`` each part's piece (the one holding most of its points, -1 for none).

    Two removed branches that come within the link of each other (they cross, or grow side by side
    from one junction) make one piece, and the piece gets one cut; linked only within the contact
    distance, the distance at which a removed point touches kept wood, they part. A part's cut
    is a second branch's where its piece's own cut is a part's cut too (within ``LOCAL_M``: the
    finer link sees the same branch, not the piece fallen apart) and it lies farther than
    ``LOCAL_M`` from the part's point nearest the rest of its piece (it is not where the finer link
    parted one branch: a gap along a branch parts it end to end, at the gap)."""
    out = []
    for k, cut in pieces.cuts.items():
        mine = [p for p in parts.cuts if piece_of[p] == k]
        near = {p for p in mine if np.linalg.norm(parts.cuts[p].position_m - cut.position_m) <= LOCAL_M}
        if not near:
            continue  # the finer link does not see this piece's cut: its parts are not two branches
        for p in mine:
            if p in near:
                continue
            second = parts.cuts[p]
            part = removed_points[parts.comp == p]
            gap, _ = cKDTree(removed_points[(pieces.comp == k) & (parts.comp != p)]).query(part, k=1)
            if np.linalg.norm(part[np.argmin(gap)] - second.position_m) > LOCAL_M:  # not where it parted
                out.append(second)
    return out


class _RootPaths:
    """Shortest paths from the tree's root through its wood: the lowest voxel of the largest
    connected part (the skeleton's root rule), over voxels of ``END_M`` of the labelled points
    (N, 3), linked within ``link`` (the removed pieces' link) plus a voxel diagonal, so that what
    holds a piece together is connected here too. ``comp_of`` (N,) is each point's removed piece
    (-1 for kept points and specks); a voxel belongs to the piece that holds most of its points."""

    def __init__(self, points: np.ndarray, link: float, comp_of: np.ndarray):
        voxels, self.voxel = voxel_downsample(points, END_M)
        self.graph = distance_graph(voxels, link + np.sqrt(3.0) * END_M)
        _, part = connected_components(self.graph, directed=False)
        main = np.flatnonzero(part == np.argmax(np.bincount(part)))
        self.depth, self.pred = dijkstra(self.graph, directed=False, indices=int(main[np.argmin(voxels[main, 2])]),
                                         return_predecessors=True)
        self.piece = _majority_piece(self.voxel, comp_of, len(voxels))

    def piece_before(self, piece: int, end_voxel: np.ndarray) -> int:
        """The other removed piece the root's shortest path to a piece's end (the voxels
        ``end_voxel`` of its points) passes last, within ``FRAGMENT_GAP_M`` of path before it; -1
        where it passes none (the wood reaches the piece through kept wood)."""
        depth = self.depth[end_voxel]
        if not np.isfinite(depth).any():
            return -1
        v = int(end_voxel[np.argmin(depth)])
        start = self.depth[v]
        # scipy's predecessor of the root (and of what it cannot reach) is negative
        while v >= 0 and start - self.depth[v] < FRAGMENT_GAP_M:
            if self.piece[v] not in (-1, piece):
                return int(self.piece[v])
            v = int(self.pred[v])
        return -1

    def entries(self, piece_voxel: np.ndarray, ends: list[np.ndarray]) -> np.ndarray:
        """Which of a piece's ends (each a (P,) bool over the piece's points, whose voxels are
        ``piece_voxel``) the root's paths enter the piece by: indices into ``ends``.

        The end nearest the root is one. Another end is a tip of it when its shortest path from the
        root runs through the piece from that end (its depth is the nearest end's depth plus the
        distance between them within the piece's voxels); otherwise the wood reaches it from outside
        too, and it is an entry as well: by a way shorter by more than ``END_M``, since the depths
        run through voxels of that size and from an end's nearest voxel. Where the root reaches none
        of them, all are entries."""
        depth = np.array([self.depth[piece_voxel[at]].min() for at in ends])
        if not np.isfinite(depth).any():
            return np.arange(len(ends))
        first = int(np.argmin(depth))
        inside = np.unique(piece_voxel)
        within = self.graph[inside][:, inside]
        local = np.searchsorted(inside, piece_voxel)
        from_first = dijkstra(within, directed=False, indices=np.unique(local[ends[first]]), min_only=True)
        through = np.array([depth[first] + from_first[local[at]].min() for at in ends])
        return np.flatnonzero((np.arange(len(ends)) == first) | (depth < through - END_M))


def _majority_piece(voxel: np.ndarray, comp_of: np.ndarray, n_voxels: int) -> np.ndarray:
    """Each voxel's removed piece: the one holding more than half of its points, else -1.
    ``voxel`` and ``comp_of`` are (N,): each point's voxel and piece (-1 for none)."""
    out = np.full(n_voxels, -1)
    mine = comp_of >= 0
    if not mine.any():
        return out
    pairs, count = np.unique(np.column_stack([voxel[mine], comp_of[mine]]), axis=0, return_counts=True)
    major = 2 * count > np.bincount(voxel, minlength=n_voxels)[pairs[:, 0]]
    out[pairs[major, 0]] = pairs[major, 1]
    return out


def _piece_ends(piece: np.ndarray, link: float, source: str) -> list[tuple[DefinedCut, np.ndarray]]:
    """The ends of one removed piece (P, 3): for each, the cut it would be and which of the piece's
    points are that end ((P,) bool, within ``END_M`` of it along the piece).

    The paths along the piece run through its voxels, a third of an end's length (``END_M``) so
    that an end spans three: the work follows the piece's size, not the scan's density."""
    voxels, inverse = voxel_downsample(piece, END_M / 3.0)
    n = len(voxels)
    tree = cKDTree(voxels)
    # the piece was linked within ``link`` through voxels of a third of it, so its points lie
    # within 1.6 ``link`` of a neighbour; a voxel this graph cannot reach is no end
    graph = distance_graph(voxels, 1.6 * link)
    from_any = dijkstra(graph, directed=False, indices=0)
    first = int(np.argmax(np.where(np.isfinite(from_any), from_any, -1.0)))
    along = dijkstra(graph, directed=False, indices=first)
    along = np.where(np.isfinite(along), along, -1.0)
    # an end: no voxel near it goes farther from the first end (an end itself)
    owner, member = ball_members(tree, voxels, END_REACH_M)
    farthest = np.full(n, -1.0)
    np.maximum.at(farthest, owner, along[member])
    tips = np.union1d(np.flatnonzero((along >= farthest) & (along >= 0.0)), [first])
    groups = radius_components(voxels[tips], END_REACH_M)
    ends = []
    for g in np.unique(groups):
        end = tips[groups == g]
        from_end = dijkstra(graph, directed=False, indices=end, limit=LOCAL_M, min_only=True)[inverse]
        local = piece[from_end < LOCAL_M]
        if len(local) < 5:
            continue
        centre = local.mean(axis=0)
        _, spread, principal = np.linalg.svd(local - centre, full_matrices=False)
        axis = principal[0]
        if spread[0] < ELONGATED * spread[1] and len(local) > NORMAL_NEIGHBOURS:
            axis = _normals_axis(local)
        if axis @ (centre - voxels[end].mean(axis=0)) < 0:
            axis = -axis
        centred = local - centre
        offset = centred @ axis
        radius_m = max(float(np.median(np.linalg.norm(centred - np.outer(offset, axis), axis=1))), 0.001)
        # on the axis where the piece's points end
        ends.append((DefinedCut(centre + offset.min() * axis, axis, radius_m, -1, source), from_end < END_M))
    return ends


def _normals_axis(points: np.ndarray) -> np.ndarray:
    """The unit direction (3,) a surface's normals (P, 3 points; each normal from its
    ``NORMAL_NEIGHBOURS`` nearest points) are most nearly perpendicular to: a cylinder's axis."""
    _, near = cKDTree(points).query(points, k=NORMAL_NEIGHBOURS)
    patch = points[near] - points[near].mean(axis=1, keepdims=True)
    normals = np.linalg.eigh(np.einsum("pki,pkj->pij", patch, patch))[1][:, :, 0]
    return np.linalg.eigh(normals.T @ normals)[1][:, 0]


def _is_fragment(points, tree, comp_of, piece, cut, spacing) -> bool:
    """Whether another removed piece lies on this cut's branch just behind it: walking back along
    the cut's axis for ``FRAGMENT_GAP_M`` inside the branch's cylinder, removed points of another
    piece come before the axis enters other wood, or, once it has, fill a slab of the walk at least
    as much as the points of no piece do. Labels with a gap inside one removed branch split it in
    two, and the gap is wood labelled kept on the branch's own axis; the piece beyond the gap is a
    fragment and its boundary no cut. At a junction the axis runs on into the parent, where another
    removed branch shows at most a point or two of its surface beside the axis."""
    r = cut.radius_m
    step = max(spacing, 0.002)
    entered = False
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
        other = (comp_of[ids] >= 0) & (comp_of[ids] != piece)
        if other.any() and (not entered or other.sum() >= (comp_of[ids] < 0).sum()):
            return True
        radial = np.linalg.norm(v[slab] - np.outer(along[slab], cut.normal), axis=1)
        entered |= bool((radial < 0.5 * r).any())
    return False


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
