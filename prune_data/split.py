"""Row splitting behind ``prune-data split``: whole-row scans in, one folder per tree out.

Takes a row scan before pruning (LAS/LAZ, COPC included, of any size) and optionally the same
row after pruning; gives ``OUT/<tree_id>/before.laz`` (and ``after.laz``, moved into the before
scan's frame), a ``meta.json`` per tree and ``split.json`` (config, trunks, the row's
``T_before_after``, counts, timings), ready for ``prune-data dataset build``. Where a row scan has
a ``.scanners.json`` sidecar, each tree gets it too (the after scan's moved with its points), so
that labelling can use the after scan's rays.

Every pass streams the file in chunks of ``chunk_points``; what stays in memory is the ground
grid and the 2 cm voxels of the points above the ground (a centroid and a count each), about
40 bytes per occupied voxel, and the voxel graph of one block of the row at a time.

Stages:

1. **Ground**: the lowest point of each ``ground_cell_m`` cell, a 3x3 median against low
   outliers, empty cells from their nearest filled one. Points less than ``ground_height_m``
   above it are ground and go to no tree.
2. **Voxels** of the points above the ground.
3. **Trunks**: voxel columns that fill at least ``trunk_fill`` of the trunk slice
   (``trunk_slice_m`` above the ground), clustered in plan view. Only stems standing on the
   ground qualify: a drip line or a low lateral crosses the slice but fills one layer.
4. **Ownership** along the wood: each voxel goes to the trunk nearest along the graph of
   voxels closer than ``link_m`` (multi-source Dijkstra), so an interlocking branch goes to the
   tree it grows from, not to the nearest trunk. A voxel no trunk reaches (a fragment behind
   an occlusion gap) joins the owner of the nearest reached voxel within ``attach_m``, else no
   tree. The row is cut into ``block_m`` blocks, each solved with a margin of twice
   ``reach_m`` (a crown's horizontal reach from its trunk) so that the competitors of its
   voxels and their paths are in the graph.
5. **Wires and posts**: trellis wires (straight level runs along the row) are out of the
   graph, so that they carry no wood from tree to tree. A candidate whose wood (on a coarse
   grid) stays within ``post_reach_m`` of its axis is a post or a stake, not a tree: ownership
   is solved again without it, its column out of the graph. Wood touching a wire or a post
   rejoins its neighbour's tree.
6. **After**: registered onto the before row once, for the whole row (voxel centroids,
   :func:`prune_data.register.register`), then owned from the same trunks: the same tree ids
   in both campaigns.
7. **Write**: a last pass sends each point to its voxel's owner with all its dimensions,
   plus ``source_index``, its index in the row file.

Two trunks closer than the trunk link form one candidate: the split reports which (``merged``
in ``split.json`` and on the command line) and never invents a boundary between them.

A block (a folder of rows, ``<row>/before.*`` and ``<row>/after.*``, the ``synth --rows``
layout) is split row by row in parallel (:func:`split_block`): ``OUT/<row>/`` as above, tree
ids ``<row>_<prefix>NNN``, so that ``prune-data dataset build OUT`` takes the whole block.

Usage::

    summary = split_rows(Path("row_before.laz"), Path("row_after.laz"), Path("trees/"), SplitConfig())
    summaries = split_block(Path("rows/"), Path("split/"), SplitConfig(), workers=2)
"""

from __future__ import annotations

import dataclasses
import json
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prune_data import __version__
from prune_data.config import config_to_dict, file_sha256
from prune_data.errors import ConfigError, InputError, PruneDataError, RegistrationError, SplitError
from prune_data.frames import transform_points
from prune_data.io import SCANNERS_SUFFIX, read_scanners, scanners_path, write_scanners
from prune_data.outputs import Kind, staged_dir
from prune_data.segment import wire_voxels
from prune_data.workers import Executor, WorkerDiedError, ordered_map

SOURCE_INDEX = "source_index"
"""Extra dimension of a split file: the point's index in the row file it came from."""
TOOL = f"prune-data split {__version__}"

Progress = Callable[[str, int, int], None]
"""``progress(stage, done, total)``: points streamed so far in the stage's pass."""


@dataclass(frozen=True)
class SplitConfig:
    """Parameters of :func:`split_rows` (metres).

    Attributes
    ----------
    chunk_points
        Points read per chunk of every streamed pass.
    ground_cell_m, ground_height_m
        Ground grid cell, and the height above it below which a point is ground.
    voxel_m, link_m
        Voxel size of the wood graph and the largest gap it links across.
    trunk_slice_m, trunk_fill, trunk_link_m, trunk_min_columns, trunk_max_radius_m
        A trunk: voxel columns filling ``trunk_fill`` of the layers of ``trunk_slice_m``
        above the ground, joined in plan view across ``trunk_link_m``, at least
        ``trunk_min_columns`` of them, no farther than ``trunk_max_radius_m`` from their centre.
    reach_m
        The farthest a crown reaches from its trunk in plan view: a voxel farther from every
        trunk goes to none.
    attach_m
        A voxel no trunk reaches joins the nearest reached voxel's tree within this distance.
    block_m
        Side of the blocks ownership is solved in (each with a margin of ``2 * reach_m``).
    post_reach_m, post_far_share
        A candidate with less than ``post_far_share`` of its wood farther than ``post_reach_m``
        from its axis (wires out of the graph) is a post or a stake, not a tree.
    wire_window_m, wire_cover
        Wire finding: a straight level run covering ``wire_cover`` of a ``wire_window_m``
        stretch of the row.
    prefix
        Tree ids are ``prefix000``, ``prefix001``, ... along the row; checked to make valid ids.
    """

    chunk_points: int = 2_000_000
    ground_cell_m: float = 0.5
    ground_height_m: float = 0.12
    voxel_m: float = 0.02
    link_m: float = 0.05
    trunk_slice_m: tuple[float, float] = (0.15, 0.6)
    trunk_fill: float = 0.6
    trunk_link_m: float = 0.05
    trunk_min_columns: int = 3
    trunk_max_radius_m: float = 0.25
    reach_m: float = 2.0
    attach_m: float = 0.3
    block_m: float = 12.0
    post_reach_m: float = 0.3
    post_far_share: float = 0.08
    wire_window_m: float = 2.0
    wire_cover: float = 0.6
    prefix: str = "t"

    def __post_init__(self) -> None:
        for name in ("ground_cell_m", "voxel_m", "link_m", "trunk_link_m", "trunk_max_radius_m", "reach_m", "block_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if self.chunk_points < 1000:
            raise ConfigError(f"chunk_points must be at least 1000, got {self.chunk_points}")
        if not 0 <= self.trunk_slice_m[0] < self.trunk_slice_m[1]:
            raise ConfigError(f"trunk_slice_m must be (low, high) with 0 <= low < high, got {self.trunk_slice_m}")
        if not self.link_m > self.voxel_m:
            raise ConfigError(f"link_m ({self.link_m}) must exceed voxel_m ({self.voxel_m}) for voxels to link")
        if not (0 < self.trunk_fill <= 1 and 0 <= self.post_far_share < 1 and 0 < self.wire_cover <= 1):
            raise ConfigError("trunk_fill and wire_cover must lie in (0, 1], post_far_share in [0, 1)")
        from prune_data.dataset import check_tree_id

        check_tree_id(f"{self.prefix}000")  # the ids the split will write


@dataclass
class _Scan:
    """One row file as the passes see it: its path, point count, voxel grid and ground."""

    path: Path
    n_points: int
    lo: np.ndarray  # (3,) voxel grid corner, before-row local frame of this file
    dims: np.ndarray  # (3,) voxel grid size
    ground: _Ground | None = None
    keys: np.ndarray | None = None  # (V,) sorted voxel keys above the ground
    centroid: np.ndarray | None = None  # (V, 3) voxel centroids, local frame of this file


@dataclass
class _Ground:
    lo_xy: np.ndarray
    cell_m: float
    z: np.ndarray  # (nx, ny)

    def at(self, xy: np.ndarray) -> np.ndarray:
        ij = np.floor((xy - self.lo_xy) / self.cell_m).astype(np.int64)
        ij[:, 0] = np.clip(ij[:, 0], 0, self.z.shape[0] - 1)
        ij[:, 1] = np.clip(ij[:, 1], 0, self.z.shape[1] - 1)
        return self.z[ij[:, 0], ij[:, 1]]


@dataclass(frozen=True)
class Trunk:
    """A stem the split found: its id, plan-view centre (local frame), radius and base height.

    ``stems`` holds the plan-view centres of the separate stems it joined (two trunks closer
    than the trunk link), empty for one stem.
    """

    tree_id: str
    xy: np.ndarray
    radius_m: float
    ground_z: float
    seeds: np.ndarray = field(repr=False)  # (S, 3) centroids of its trunk-slice voxels
    stems: tuple[np.ndarray, ...] = ()


@dataclass
class SplitSummary:
    """What :func:`split_rows` did; ``as_dict`` is ``split.json``."""

    trees: list[dict]
    posts: list[dict]
    merged: list[str]
    counts: dict[str, int]
    T_before_after: list[list[float]] | None
    registration: dict | None
    seconds: dict[str, float]
    config: dict

    def as_dict(self) -> dict:
        return {"tool": TOOL, "config": self.config, "trees": self.trees, "posts": self.posts, "merged": self.merged,
                "counts": self.counts, "T_before_after": self.T_before_after, "registration": self.registration,
                "seconds": self.seconds}


def _open(path: Path):
    """The laspy reader of ``path``, with the problems of a row file as one line each."""
    import laspy

    if not path.is_file():
        raise InputError(path, "does not exist" if not path.exists() else "is not a file")
    if path.suffix.lower() not in (".las", ".laz"):
        raise InputError(path, f"a row scan must be LAS or LAZ (COPC included), got {path.suffix!r}")
    try:
        reader = laspy.open(path)
    except Exception as exc:  # laspy raises many types on bad bytes
        raise InputError(path, f"is not a readable LAS/LAZ file ({type(exc).__name__}: {exc})") from exc
    if int(reader.header.point_count) == 0:
        reader.close()
        raise InputError(path, "contains no points")
    return reader


def _check_copc(path: Path) -> None:
    """Read a COPC file's whole octree hierarchy; a broken page is one line naming the file."""
    import laspy

    size = path.stat().st_size
    try:
        with laspy.CopcReader.open(str(path)) as copc:
            nodes = laspy.copc.load_octree_for_query(copc.source, copc.copc_info, copc.root_page,
                                                     query_bounds=None, level_range=None)
            first = int(copc.header.offset_to_point_data)
            header_count = int(copc.header.point_count)
    except Exception as exc:  # noqa: BLE001 - a broken hierarchy raises whatever its bytes cause
        raise InputError(path, f"COPC hierarchy is broken ({type(exc).__name__}: {exc})") from exc
    for node in nodes:
        if node.point_count > 0 and not (first <= node.offset and node.offset + node.byte_size <= size):
            raise InputError(path, f"COPC hierarchy is broken: node {node.key} points at bytes {node.offset:,}-"
                                   f"{node.offset + node.byte_size:,}, outside the file's point data")
    total = sum(int(n.point_count) for n in nodes)
    if total != header_count:
        raise InputError(path, f"COPC hierarchy is broken: its nodes hold {total:,} points, the header says {header_count:,}")


def _chunks(path: Path, chunk_points: int) -> Iterator[tuple[int, object]]:
    """(index of the chunk's first point, laspy point record) over the whole file."""
    reader = _open(path)
    start = 0
    try:
        for pts in reader.chunk_iterator(chunk_points):
            yield start, pts
            start += len(pts)
    except PruneDataError:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged chunk anywhere in a long file
        raise InputError(path, f"truncated or corrupt after point {start:,} ({type(exc).__name__}: {exc})") from exc
    finally:
        reader.close()
    if start != int(reader.header.point_count):
        raise InputError(path, f"truncated: header says {int(reader.header.point_count):,} points, file holds {start:,}")


def _xyz(pts, origin: np.ndarray) -> np.ndarray:
    return np.column_stack([np.asarray(pts.x) - origin[0], np.asarray(pts.y) - origin[1], np.asarray(pts.z) - origin[2]])


def _header_box(path: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """The file's header box (mins, maxs) and point count, once its COPC hierarchy (if any) is checked."""
    reader = _open(path)
    try:
        h = reader.header
        lo, hi, n = np.asarray(h.mins, float), np.asarray(h.maxs, float), int(h.point_count)
        copc = any(v.user_id == "copc" and v.record_id == 1 for v in h.vlrs)
    finally:
        reader.close()
    if copc:
        _check_copc(path)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (hi >= lo).all()):
        raise InputError(path, f"header bounds are not a box (mins {lo.tolist()}, maxs {hi.tolist()})")
    return lo, hi, n


def _ground_pass(scan: _Scan, origin: np.ndarray, config: SplitConfig, lo_xy: np.ndarray, size_xy: np.ndarray,
                 progress: Progress | None) -> _Ground:
    from scipy import ndimage

    cell = config.ground_cell_m
    shape = np.maximum(np.ceil(size_xy / cell).astype(np.int64) + 1, 1)
    zmin = np.full(int(shape[0] * shape[1]), np.inf)
    for start, pts in _chunks(scan.path, config.chunk_points):
        p = _xyz(pts, origin)
        _check_finite(p, scan.path, start)
        ij = np.floor((p[:, :2] - lo_xy) / cell).astype(np.int64)
        ij = np.clip(ij, 0, shape - 1)
        np.minimum.at(zmin, ij[:, 0] * shape[1] + ij[:, 1], p[:, 2])
        if progress:
            progress("ground", start + len(p), scan.n_points)
    z = zmin.reshape(shape)
    filled = np.isfinite(z)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a 3x3 window of empty cells has no median: filled below
        med = ndimage.generic_filter(np.where(filled, z, np.nan), np.nanmedian, size=3, mode="nearest")
    med = np.where(np.isfinite(med), med, z)
    good = np.isfinite(med)
    _, (ii, jj) = ndimage.distance_transform_edt(~good, return_indices=True)
    return _Ground(lo_xy, cell, med[ii, jj])


def _check_finite(p: np.ndarray, path: Path, start: int) -> None:
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        raise InputError(path, f"contains {int(bad.sum())} points with NaN or infinite coordinates "
                               f"(the first at index {start + int(np.argmax(bad)):,})")


def _voxel_keys(p: np.ndarray, scan: _Scan, voxel_m: float) -> np.ndarray:
    c = np.floor((p - scan.lo) / voxel_m).astype(np.int64)
    c = np.clip(c, 0, scan.dims - 1)
    return (c[:, 0] * scan.dims[1] + c[:, 1]) * scan.dims[2] + c[:, 2]


def _above_ground(p: np.ndarray, ground: _Ground, config: SplitConfig) -> np.ndarray:
    return p[:, 2] - ground.at(p[:, :2]) >= config.ground_height_m


def _reduce(keys: np.ndarray, sums: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One entry per voxel key (sorted): the coordinate sums and point counts added up."""
    uniq, inv = np.unique(keys, return_inverse=True)
    inv = inv.reshape(-1)
    sums = np.column_stack([np.bincount(inv, weights=sums[:, k], minlength=len(uniq)) for k in range(3)])
    return uniq, sums, np.bincount(inv, weights=counts, minlength=len(uniq)).astype(np.int64)


def _voxel_pass(scan: _Scan, origin: np.ndarray, config: SplitConfig, progress: Progress | None) -> None:
    """Centroid of every voxel above the ground. Each chunk is reduced on its own; the chunks are
    merged when they hold more entries than the merged voxels, so a voxel costs O(1) amortised."""
    merged = (np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0, np.int64))
    pending: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for start, pts in _chunks(scan.path, config.chunk_points):
        p = _xyz(pts, origin)
        p = p[_above_ground(p, scan.ground, config)]
        pending.append(_reduce(_voxel_keys(p, scan, config.voxel_m), p, np.ones(len(p), np.int64)))
        if sum(len(k) for k, _, _ in pending) > max(len(merged[0]), config.chunk_points):
            merged = _reduce(*(np.concatenate(parts) for parts in zip(merged, *pending)))
            pending = []
        if progress:
            progress("voxels", start + len(pts), scan.n_points)
    keys, sums, counts = _reduce(*(np.concatenate(parts) for parts in zip(merged, *pending)))
    scan.keys = keys
    scan.centroid = sums / np.maximum(counts, 1)[:, None]


def _trunks(scan: _Scan, config: SplitConfig) -> list[Trunk]:
    """Trunk candidates, sorted along the row's main axis (ids are given once the posts are out)."""
    from prune_data.geometry import radius_components

    c = scan.centroid
    h = c[:, 2] - scan.ground.at(c[:, :2])
    lo_s, hi_s = config.trunk_slice_m
    in_slice = (h >= lo_s) & (h < hi_s)
    v = config.voxel_m
    cell = np.floor(c[in_slice] / v).astype(np.int64)
    col_keys, col_of = np.unique(cell[:, 0] * (1 << 31) + cell[:, 1], return_inverse=True)
    col_of = col_of.reshape(-1)
    layers = np.zeros(len(col_keys), np.int64)
    np.add.at(layers, col_of, 1)
    # distinct layers per column (a voxel key is unique, so one voxel per layer and column)
    n_layers = int(np.ceil((hi_s - lo_s) / v))
    full = layers >= config.trunk_fill * n_layers
    if not full.any():
        return []
    col_xy = np.column_stack([np.bincount(col_of, weights=c[in_slice][:, k])[full] / layers[full] for k in range(2)])
    comp = radius_components(col_xy, config.trunk_link_m)
    slice_idx = np.flatnonzero(in_slice)
    candidates = []
    for k in np.unique(comp):
        xy = col_xy[comp == k]
        if len(xy) < config.trunk_min_columns:
            continue
        centre = xy.mean(axis=0)
        radius = float(np.linalg.norm(xy - centre, axis=1).max()) + 0.5 * v
        if radius > config.trunk_max_radius_m:
            continue
        sub = radius_components(xy, 1.5 * v)
        big = [xy[sub == s].mean(axis=0) for s in np.unique(sub) if (sub == s).sum() >= config.trunk_min_columns]
        near = np.linalg.norm(c[slice_idx, :2] - centre, axis=1) <= radius + v
        seeds = c[slice_idx[near]]
        candidates.append((centre, radius, seeds, big))
    if not candidates:
        return []
    centres = np.array([cand[0] for cand in candidates])
    order = np.argsort(centres @ _main_axis(centres))
    return [Trunk("", centre, radius, float(scan.ground.at(centre[None])[0]), seeds, tuple(big) if len(big) > 1 else ())
            for centre, radius, seeds, big in (candidates[i] for i in order)]


def _merge_notes(trees: list[Trunk], config: SplitConfig) -> list[str]:
    """One line per tree that joined several stems: which, and why."""
    return [f"{t.tree_id}: trunks at {' and '.join(f'({p[0]:.2f}, {p[1]:.2f})' for p in t.stems)} (local metres) "
            f"stand closer than the trunk link {config.trunk_link_m} m and were kept as one tree"
            for t in trees if t.stems]


def _main_axis(xy: np.ndarray) -> np.ndarray:
    if len(xy) < 2:
        return np.array([1.0, 0.0])
    d = xy - xy.mean(axis=0)
    _, _, vt = np.linalg.svd(d, full_matrices=False)
    a = vt[0]
    return a if a[np.argmax(np.abs(a))] > 0 else -a


def _owners_in_graph(points: np.ndarray, seed_of: np.ndarray, config: SplitConfig, link_m: float) -> np.ndarray:
    """Owner per point (-1 none): the seed group nearest along the graph linking points within ``link_m``.

    ``seed_of`` is (N,) int, the seed group of a seed point and -1 elsewhere. Where two trees'
    branches touch, a branch going on past the contact goes to the tree whose wood reaches the
    contact first: the limit of ownership by distance along the wood.
    """
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    from prune_data.geometry import distance_graph

    n = len(points)
    owner = np.full(n, -1, np.int64)
    seeds = np.flatnonzero(seed_of >= 0)
    if n == 0 or len(seeds) == 0:
        return owner
    graph = distance_graph(points, link_m)
    graph.data += 1e-9  # two points at one place stay linked: a zero weight is no edge
    dist, _, source = dijkstra(graph, directed=False, indices=seeds, min_only=True, return_predecessors=True)
    reached = np.isfinite(dist)
    owner[reached] = seed_of[source[reached]]
    lost = ~reached
    if lost.any() and reached.any():
        d, j = cKDTree(points[reached]).query(points[lost], k=1, distance_upper_bound=config.attach_m)
        ok = np.isfinite(d)
        owner[np.flatnonzero(lost)[ok]] = owner[np.flatnonzero(reached)[j[ok]]]
    return owner


def _own(points: np.ndarray, trunks: list[Trunk], config: SplitConfig, *, voxel_m: float, link_m: float,
         blocked: np.ndarray | None = None, exclude: list[Trunk] = ()) -> np.ndarray:
    """Owner (trunk index, -1 none) of every point (M, 3), solved block by block.

    The points within ``voxel_m`` of a trunk's seeds are its seeds. ``blocked`` points (wires) and the columns of ``exclude`` (posts) are out of the
    graph, so that they carry no wood from tree to tree; afterwards each joins the owner of the
    nearest owned point within ``link_m`` (wood touching a wire), one step, not chained.
    """
    from scipy.spatial import cKDTree

    owner = np.full(len(points), -1, np.int64)
    if not trunks or len(points) == 0:
        return owner
    centres = np.array([t.xy for t in trunks])
    d_plan = cKDTree(centres).query(points[:, :2], k=1)[0]
    reachable = d_plan <= config.reach_m
    out = np.zeros(len(points), bool) if blocked is None else blocked.copy()
    for post in exclude:
        out |= np.linalg.norm(points[:, :2] - post.xy, axis=1) <= post.radius_m + voxel_m
    active = reachable & ~out
    lo = points[:, :2].min(axis=0)
    block = np.floor((points[:, :2] - lo) / config.block_m).astype(np.int64)
    margin = 2.0 * config.reach_m
    for b in np.unique(block[active], axis=0):
        b_lo = lo + b * config.block_m
        b_hi = b_lo + config.block_m
        core = active & (block == b).all(axis=1)
        ctx = active & (points[:, :2] >= b_lo - margin).all(axis=1) & (points[:, :2] < b_hi + margin).all(axis=1)
        idx = np.flatnonzero(ctx)
        sub = points[idx]
        seed_of = np.full(len(idx), -1, np.int64)
        near_tree = cKDTree(sub)
        for k, t in enumerate(trunks):
            if not ((t.xy >= b_lo - margin).all() and (t.xy < b_hi + margin).all()):
                continue
            for hits in near_tree.query_ball_point(t.seeds, r=voxel_m):
                seed_of[hits] = k
        own = _owners_in_graph(sub, seed_of, config, link_m)
        pick = core[idx]
        owner[idx[pick]] = own[pick]
    rejoin = np.flatnonzero(out & reachable)
    owned = np.flatnonzero(owner >= 0)
    if len(rejoin) and len(owned):
        d, j = cKDTree(points[owned]).query(points[rejoin], k=1, distance_upper_bound=link_m)
        ok = np.isfinite(d)
        owner[rejoin[ok]] = owner[owned[j[ok]]]
    return owner


def _find_posts(scan: _Scan, trunks: list[Trunk], wire: np.ndarray, config: SplitConfig) -> tuple[list[Trunk], list[Trunk]]:
    """Trees and posts, by ownership on a coarse grid: a post's wood stays by its axis, a crown spreads."""
    from prune_data.geometry import voxel_downsample

    coarse = 2.0 * config.voxel_m
    pts, _ = voxel_downsample(scan.centroid[~wire], coarse)
    owner = _own(pts, trunks, config, voxel_m=coarse, link_m=2.0 * config.link_m)
    trees, posts = [], []
    for k, t in enumerate(trunks):
        mine = pts[owner == k, :2]
        spread = float((np.linalg.norm(mine - t.xy, axis=1) > config.post_reach_m).mean()) if len(mine) else 0.0
        (trees if spread >= config.post_far_share else posts).append(t)
    return trees, posts


def _named(trees: list[Trunk], prefix: str) -> list[Trunk]:
    return [dataclasses.replace(t, tree_id=f"{prefix}{k:03d}") for k, t in enumerate(trees)]


def _prepare(path: Path, box: tuple[np.ndarray, np.ndarray, int], origin: np.ndarray, config: SplitConfig,
             progress: Progress | None) -> _Scan:
    """The ground and voxel passes over one file, whose header box is ``box``."""
    lo, hi, n = box
    lo_local = lo - origin - config.voxel_m
    size = hi - lo + 2 * config.voxel_m
    dims = np.maximum(np.ceil(size / config.voxel_m).astype(np.int64) + 1, 1)
    if float(np.prod(dims.astype(float))) >= 2.0 ** 62:
        raise InputError(path, f"spans {size.round(1).tolist()} m: too large a box for {config.voxel_m} m voxels")
    scan = _Scan(path=path, n_points=n, lo=lo_local, dims=dims)
    scan.ground = _ground_pass(scan, origin, config, lo_local[:2], size[:2], progress)
    _voxel_pass(scan, origin, config, progress)
    return scan


def _check_overlap(before: Path, box_b, after: Path, box_a, max_offset_m: float) -> None:
    (lo_b, hi_b, _), (lo_a, hi_a, _) = box_b, box_a
    gap = np.maximum(np.maximum(lo_a[:2] - hi_b[:2], lo_b[:2] - hi_a[:2]), 0.0)
    if (gap > max_offset_m).any():
        raise SplitError(after, f"does not overlap the before row {before}: their plan-view boxes are "
                                f"{float(np.linalg.norm(gap)):.1f} m apart (more than the {max_offset_m} m a re-scan may move)")


def _register_rows(before: _Scan, after: _Scan, seed: int) -> tuple[np.ndarray, dict]:
    from prune_data.geometry import voxel_downsample
    from prune_data.register import RegisterConfig, register

    b, _ = voxel_downsample(before.centroid, 0.04)
    a, _ = voxel_downsample(after.centroid, 0.04)
    try:
        result = register(b, a, RegisterConfig(), seed=seed)
    except RegistrationError as exc:
        raise SplitError(after.path, f"cannot be registered onto the before row ({exc})") from exc
    info = {"fitness": result.fitness, "rmse_m": result.rmse_m, "chosen": result.chosen}
    if result.fitness < 0.5:
        raise SplitError(after.path, f"does not match the before row: after registration only {result.fitness:.0%} of its "
                                     "wood lies on the before row's (are they the same row?)")
    return result.T_before_after, info


def _write_pass(scan: _Scan, owner: np.ndarray, trunks: list[Trunk], origin: np.ndarray, stage: Path, name: str,
                config: SplitConfig, T: np.ndarray | None, progress: Progress | None) -> np.ndarray:
    """Stream ``scan`` again and write each tree's points to ``stage/<tree_id>/<name>``; returns points per tree."""
    import laspy

    counts = np.zeros(len(trunks), np.int64)
    writers: dict[int, object] = {}
    reader = _open(scan.path)
    src_header = reader.header
    reader.close()
    try:
        for start, pts in _chunks(scan.path, config.chunk_points):
            p = _xyz(pts, origin)
            above = np.flatnonzero(_above_ground(p, scan.ground, config))
            keys = _voxel_keys(p[above], scan, config.voxel_m)
            pos = np.clip(np.searchsorted(scan.keys, keys), 0, len(scan.keys) - 1)
            who = np.where(scan.keys[pos] == keys, owner[pos], -1)
            for k in np.unique(who[who >= 0]):
                sel = above[who == k]
                if k not in writers:
                    header = laspy.LasHeader(point_format=src_header.point_format.id, version=src_header.version)
                    for dim in src_header.point_format.extra_dimensions:
                        header.add_extra_dim(laspy.ExtraBytesParams(name=dim.name, type=dim.dtype))
                    header.add_extra_dim(laspy.ExtraBytesParams(name=SOURCE_INDEX, type=np.uint64))
                    header.scales, header.offsets = src_header.scales, src_header.offsets
                    folder = stage / trunks[k].tree_id
                    folder.mkdir(exist_ok=True)
                    writers[k] = laspy.open(folder / name, mode="w", header=header)
                w = writers[k]
                rec = laspy.ScaleAwarePointRecord.zeros(len(sel), header=w.header)
                part = pts[sel]
                for dim in src_header.point_format.dimension_names:
                    rec[dim] = part[dim]
                if T is not None:
                    moved = transform_points(p[sel], T) + origin
                    rec.x, rec.y, rec.z = moved[:, 0], moved[:, 1], moved[:, 2]
                rec[SOURCE_INDEX] = (start + sel).astype(np.uint64)
                w.write_points(rec)
                counts[k] += len(sel)
            if progress:
                progress(f"writing {name}", start + len(pts), scan.n_points)
    finally:
        for w in writers.values():
            w.close()
    return counts


def split_rows(before: Path, after: Path | None, out_dir: Path, config: SplitConfig, *, overwrite: bool = False,
               seed: int = 0, progress: Progress | None = None) -> SplitSummary:
    """Split a row scan (and its after-pruning scan) into per-tree files in ``out_dir``. See the module docstring.

    ``out_dir`` is written as a staged folder (:func:`prune_data.outputs.staged_dir`): it appears
    whole or not at all, and ``overwrite`` replaces only an earlier split.
    """
    before = Path(before)
    after = Path(after) if after is not None else None
    inputs = [before] + ([after] if after else [])
    # read before any work, so that a bad sidecar stops the split at once
    scan_positions = {name: read_scanners(scanners_path(scan)) for scan, name in ((before, "before"), (after, "after"))
                      if scan is not None and scanners_path(scan).is_file()}
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    with staged_dir(out_dir, Kind.SPLIT, overwrite=overwrite, inputs=inputs) as stage:
        box_b = _header_box(before)
        box_a = _header_box(after) if after is not None else None
        if after is not None:
            _check_overlap(before, box_b, after, box_a, 1.0)
        origin = np.floor(box_b[0])
        scan_b = _prepare(before, box_b, origin, config, progress)
        seconds["read_before"] = time.perf_counter() - t0
        candidates = _trunks(scan_b, config)
        if not candidates:
            raise SplitError(before, "no trunk found: no column of points stands "
                                     f"{config.trunk_slice_m[0]}-{config.trunk_slice_m[1]} m above the ground "
                                     "(is it a scan of a tree row, with the ground in it?)")
        axis = _main_axis(np.array([t.xy for t in candidates]))
        wire_b = wire_voxels(scan_b.centroid, axis, voxel_m=config.voxel_m, window_m=config.wire_window_m, cover=config.wire_cover)
        trees, posts = _find_posts(scan_b, candidates, wire_b, config)
        if not trees:
            raise SplitError(before, f"no tree found: the {len(posts)} stems standing on the ground carry no crown "
                                     f"(less than {config.post_far_share:.0%} of their wood farther than "
                                     f"{config.post_reach_m} m from the stem: posts or stakes)")
        trees = _named(trees, config.prefix)
        t1 = time.perf_counter()
        owner_b = _own(scan_b.centroid, trees, config, voxel_m=config.voxel_m, link_m=config.link_m, blocked=wire_b,
                       exclude=posts)
        seconds["own_before"] = time.perf_counter() - t1
        T = None
        registration = None
        owner_a = scan_a = None
        if after is not None:
            t1 = time.perf_counter()
            scan_a = _prepare(after, box_a, origin, config, progress)
            T, registration = _register_rows(scan_b, scan_a, seed)
            moved = transform_points(scan_a.centroid, T)
            owner_a = _own(moved, trees, config, voxel_m=config.voxel_m, link_m=config.link_m,
                           blocked=wire_voxels(moved, axis, voxel_m=config.voxel_m, window_m=config.wire_window_m,
                                                   cover=config.wire_cover), exclude=posts)
            seconds["after"] = time.perf_counter() - t1
            if "after" in scan_positions:
                # the after scan's positions move with its points
                scan_positions["after"] = transform_points(scan_positions["after"] - origin, T) + origin
        t1 = time.perf_counter()
        n_b = _write_pass(scan_b, owner_b, trees, origin, stage, "before.laz", config, None, progress)
        n_a = (_write_pass(scan_a, owner_a, trees, origin, stage, "after.laz", config, T, progress)
               if scan_a is not None else np.zeros(len(trees), np.int64))
        seconds["write"] = time.perf_counter() - t1
        T_world = None
        if T is not None:
            S = np.eye(4)
            S[:3, 3] = origin
            T_world = (S @ T @ np.linalg.inv(S)).tolist()
        shas = {p.name: file_sha256(p) for p in inputs}
        tree_rows = []
        for k, t in enumerate(trees):
            row = {"tree_id": t.tree_id, "position_world": [float(t.xy[0] + origin[0]), float(t.xy[1] + origin[1]),
                                                            float(t.ground_z + origin[2])],
                   "trunk_radius_m": t.radius_m, "points_before": int(n_b[k]), "points_after": int(n_a[k])}
            tree_rows.append(row)
            folder = stage / t.tree_id
            folder.mkdir(exist_ok=True)
            meta = {"tree_id": t.tree_id, "source": "split row scan", "row": before.stem,
                    "position_world": row["position_world"], "trunk_radius_m": t.radius_m,
                    "split_from": {p.name: shas[p.name] for p in inputs}}
            if T_world is not None:
                meta["after_moved_by"] = T_world
            (folder / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
            for name, positions in scan_positions.items():
                write_scanners(folder / f"{name}{SCANNERS_SUFFIX}", positions)
        counts = {"points_before": scan_b.n_points, "points_after": scan_a.n_points if scan_a else 0,
                  "assigned_before": int(n_b.sum()), "assigned_after": int(n_a.sum()),
                  "voxels_before": int(len(scan_b.keys)), "voxels_unowned_before": int((owner_b < 0).sum())}
        seconds["total"] = time.perf_counter() - t0
        summary = SplitSummary(
            trees=tree_rows,
            posts=[{"position_world": [float(p.xy[0] + origin[0]), float(p.xy[1] + origin[1])], "radius_m": p.radius_m}
                   for p in posts],
            merged=_merge_notes(trees, config), counts=counts, T_before_after=T_world, registration=registration, seconds=seconds,
            config=config_to_dict(config))
        (stage / "split.json").write_text(json.dumps(summary.as_dict(), indent=1) + "\n")
    return summary


ROW_SUFFIXES = (".las", ".laz")


def _row_scan(folder: Path, stem: str) -> Path | None:
    hits = [p for p in sorted(folder.iterdir()) if p.is_file() and p.name.lower().startswith(stem + ".")
            and p.suffix.lower() in ROW_SUFFIXES]
    return hits[0] if hits else None


def find_rows(rows_dir: Path) -> list[tuple[str, Path, Path | None]]:
    """(row name, before scan, after scan or None) of every sub-folder of ``rows_dir`` holding a
    ``before.las``/``.laz`` (``before.copc.laz`` included), in name order."""
    rows_dir = Path(rows_dir)
    if not rows_dir.is_dir():
        raise InputError(rows_dir, "is not a folder")
    rows = []
    for folder in sorted(p for p in rows_dir.iterdir() if p.is_dir() and not p.name.startswith(".")):
        before = _row_scan(folder, "before")
        if before is not None:
            rows.append((folder.name, before, _row_scan(folder, "after")))
    if not rows:
        raise InputError(rows_dir, "holds no <row>/before.las or <row>/before.laz (the prune-data synth --rows layout)")
    return rows


def _split_one(before: Path, after: Path | None, out_dir: Path, config: SplitConfig, seed: int) -> SplitSummary | str:
    """One row of a block (runs in a worker); a refusal comes back as its message."""
    try:
        return split_rows(before, after, out_dir, config, seed=seed)
    except PruneDataError as exc:
        return str(exc)


def split_block(rows_dir: Path, out_dir: Path, config: SplitConfig, *, overwrite: bool = False, seed: int = 0,
                workers: int = 1, executor: Executor | str = Executor.LOCAL, ray_address: str | None = None,
                progress: Callable[[str], None] | None = None) -> dict[str, SplitSummary]:
    """Split every row of ``rows_dir`` (see :func:`find_rows`) into ``out_dir/<row>/``, ``workers`` rows at once.

    Each row is split by :func:`split_rows` with the tree-id prefix ``<row>_<config.prefix>``.
    ``out_dir`` is one staged folder: the whole block appears, or (a row refused, a worker
    killed) nothing does. ``progress(row)`` is called as each row is done. Returns the rows'
    summaries by row name. Memory: ``workers`` rows' voxels at a time.
    """
    rows_dir, out_dir = Path(rows_dir), Path(out_dir)
    rows = find_rows(rows_dir)
    # each row's config, checked (its tree ids) before any work
    configs = [dataclasses.replace(config, prefix=f"{name}_{config.prefix}") for name, _, _ in rows]
    inputs = [rows_dir] + [p for _, b, a in rows for p in (b, a) if p is not None]
    summaries: dict[str, SplitSummary] = {}
    with staged_dir(out_dir, Kind.SPLIT_BLOCK, overwrite=overwrite, inputs=inputs,
                    extra={"rows": [name for name, _, _ in rows]}) as stage:
        jobs = [(b, a, stage / name, c, seed) for (name, b, a), c in zip(rows, configs)]
        try:
            for (name, _, _), result in zip(rows, ordered_map(_split_one, jobs, workers=workers, executor=executor,
                                                                   ray_address=ray_address)):
                if isinstance(result, str):
                    raise SplitError(out_dir, f"row {name} refused, nothing written: {result}")
                summaries[name] = result
                if progress:
                    progress(name)
        except WorkerDiedError as exc:
            raise SplitError(out_dir, f"{exc}; nothing written (fewer --workers hold less memory)") from exc
    return summaries

