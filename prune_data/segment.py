"""Segmentation: which points of a scan belong to the tree.

Takes (N, 3) float64 local points (and their origin, for a world-frame crop box)
and gives a boolean tree mask plus the number of points each stage removed, in
this order: crop box, ground removal (RANSAC plane or height threshold),
Euclidean clustering keeping the largest cluster, local outlier removal and
trellis wires (straight level runs). A trellis wire is hit only in stretches (it
is a few millimetres thick), so a stretch the after scan missed would read as
removed wood. Wires are found among all the points above the ground, where they
are whole, and taken out last: the parts of a tree that occlusion left apart from
its crown hang on through them for the clustering, and the outlier stage judges
the points beside them among their own neighbours. Clustering comes before outlier
removal because sparse real scans hang together through isolated points: removing them first
splits off real branches (with a file-wide statistical rule first, the AdTree sample
tree7 lost 2,500 of its 15,130 points to clustering, 524 this way). The paper uses "Euclidean clustering and
axis-aligned bounding box"; the ground, outlier and wire stages make raw TLS rows
usable.

Usage::

    result = segment_tree(cloud.points_local, cloud.origin, SegmentConfig(), seed=0)
    tree_points = cloud.points_local[result.tree_mask]
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from prune_data.config import enum_value
from prune_data.errors import ConfigError
from prune_data.geometry import ball_members, check_shape, group_spreads, kdtree, radius_components, voxel_downsample


class GroundMethod(str, enum.Enum):
    RANSAC = "ransac"
    HEIGHT = "height"
    NONE = "none"


@dataclass(frozen=True)
class SegmentConfig:
    """Parameters of :func:`segment_tree` (metres, degrees).

    Attributes
    ----------
    crop_min_world, crop_max_world
        Optional axis-aligned box in the (transformed) world frame; points outside are not tree.
    ground
        ``ransac``: fit a near-horizontal plane to the lowest part of the scan and remove
        points closer than ``ground_distance_m`` to it or below it; a plane with wood below it is
        no ground (:data:`UNDER_GROUND_SHARE`: a file of tree points alone has none). ``height``:
        remove points lower than ``ground_height_m`` above the scan's 1st-percentile height.
        ``none``.
    ground_max_tilt_deg
        Largest angle between the ground plane's normal and +z.
    ground_min_share
        A plane holding fewer than this share of the (voxelized) points is not ground.
    wires
        Remove trellis wires: straight level runs covering ``wire_cover`` of a
        ``wire_window_m`` stretch (or of the cloud's length, where it is shorter, down to half a
        stretch: :func:`wire_window`) (:func:`wire_voxels`, on ``wire_voxel_m`` voxels, along
        the direction where level runs line up best, :func:`level_run_axis`), and of their
        points those on a thin line (:func:`thin_lines`) and on the wire's own line
        (:func:`on_wire_line`), not the wood trained along it.
    cluster_eps_m
        Euclidean clustering link distance; ``0`` turns clustering off.
    outlier_neighbors, outlier_ratio
        Local outlier removal (:func:`local_outliers`): drop points whose mean distance to
        their k neighbours exceeds ``outlier_ratio`` times the median of those neighbours' own
        mean distances; ``outlier_neighbors = 0`` turns it off.
    """

    crop_min_world: tuple[float, float, float] | None = None
    crop_max_world: tuple[float, float, float] | None = None
    ground: GroundMethod = GroundMethod.RANSAC
    ground_distance_m: float = 0.04
    ground_height_m: float = 0.10
    ground_max_tilt_deg: float = 15.0
    ground_min_share: float = 0.02
    ground_iterations: int = 500
    wires: bool = True
    wire_voxel_m: float = 0.02
    wire_window_m: float = 2.0
    wire_cover: float = 0.6
    cluster_eps_m: float = 0.25
    outlier_neighbors: int = 16
    outlier_ratio: float = 3.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "ground", enum_value(GroundMethod, self.ground, "ground"))
        if (self.crop_min_world is None) != (self.crop_max_world is None):
            raise ConfigError("crop box needs both a minimum and a maximum corner")
        if self.crop_min_world is not None:
            lo, hi = np.asarray(self.crop_min_world, float), np.asarray(self.crop_max_world, float)
            if lo.shape != (3,) or hi.shape != (3,) or not (lo < hi).all():
                raise ConfigError(f"crop box must be 3 minimum values below 3 maximum values, got {lo.tolist()} and {hi.tolist()}")
            object.__setattr__(self, "crop_min_world", tuple(float(v) for v in lo))
            object.__setattr__(self, "crop_max_world", tuple(float(v) for v in hi))
        if not 0 < self.wire_cover <= 1:
            raise ConfigError(f"wire_cover must lie in (0, 1], got {self.wire_cover}")
        if not self.outlier_ratio > 1:
            raise ConfigError(f"outlier_ratio must exceed 1, got {self.outlier_ratio}")
        for name in ("ground_distance_m", "ground_height_m", "wire_voxel_m", "wire_window_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if self.cluster_eps_m < 0 or self.outlier_neighbors < 0:
            raise ConfigError("cluster_eps_m and outlier_neighbors must be >= 0")


@dataclass(frozen=True)
class SegmentResult:
    """Tree mask and what each stage removed.

    ``removed`` maps stage name (crop, ground, cluster, outliers, wires) to the number of
    points that stage removed; ``ground_plane`` is (a, b, c, d) with a x + b y + c z + d = 0
    in the local frame and c > 0, or None.
    """

    tree_mask: np.ndarray
    removed: dict[str, int] = field(default_factory=dict)
    ground_plane: tuple[float, float, float, float] | None = None


UNDER_GROUND_SHARE = 0.25
"""A plane with more 5 cm cells lying below it (by more than the ground distance) than this share
of the cells on it runs through wood above the ground, not under it: a file of tree points alone
(as ``prune-data split`` writes them) has no ground, and its lowest limbs or a 2D wall's level
laterals are flat enough to pass for one. On the before and after scans of both standard
orchards, which hold ground, at most 0.002 cells lie below their ground for every one on it (22 of
14,616); through the per-tree files of the standard rows, split or cut by the true trees, which
hold none, 0.56 to 3.3. A quarter leaves a ground room to dip below its plane over a fifth of its
area."""


def fit_ground_plane(points: np.ndarray, config: SegmentConfig, rng: np.random.Generator) -> np.ndarray | None:
    """RANSAC for a near-horizontal plane in the lowest part of the cloud; (4,) plane or None
    (None too where the plane has wood below it: :data:`UNDER_GROUND_SHARE`)."""
    centers, _ = voxel_downsample(points, 0.05)
    z = centers[:, 2]
    z_lo = np.percentile(z, 1.0)
    span = max(float(np.percentile(z, 99.0) - z_lo), 1e-6)
    low = centers[z < z_lo + max(0.5, 0.25 * span)]
    need = max(50, int(config.ground_min_share * centers.shape[0]))
    if low.shape[0] < need:
        return None
    cos_tilt = np.cos(np.radians(config.ground_max_tilt_deg))
    best_plane, best_count = None, 0
    for _ in range(0, config.ground_iterations, 64):
        idx = rng.integers(0, low.shape[0], size=(64, 3))
        a, b, c = low[idx[:, 0]], low[idx[:, 1]], low[idx[:, 2]]
        normals = np.cross(b - a, c - a)
        norms = np.linalg.norm(normals, axis=1)
        ok = norms > 1e-9
        normals[ok] /= norms[ok, None]
        normals *= np.sign(normals[:, 2:3] + 1e-12)
        ok &= normals[:, 2] >= cos_tilt
        if not ok.any():
            continue
        normals, a = normals[ok], a[ok]
        d = -(normals * a).sum(axis=1)
        counts = (np.abs(low @ normals.T + d) < config.ground_distance_m).sum(axis=0)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best_plane = int(counts[k]), np.append(normals[k], d[k])
    if best_plane is None or best_count < need:
        return None
    inliers = low[np.abs(low @ best_plane[:3] + best_plane[3]) < config.ground_distance_m]
    centroid = inliers.mean(axis=0)
    normal = np.linalg.svd(inliers - centroid, full_matrices=False)[2][2]
    normal *= np.sign(normal[2])
    if normal[2] < cos_tilt:
        normal = best_plane[:3]
    plane = np.append(normal, -normal @ centroid)
    height = centers @ plane[:3] + plane[3]
    if (height < -config.ground_distance_m).sum() > UNDER_GROUND_SHARE * (np.abs(height) < config.ground_distance_m).sum():
        return None
    return plane


def local_outliers(points: np.ndarray, *, neighbors: int, ratio: float) -> np.ndarray:
    """Boolean mask of points far sparser than their own neighbourhood: (N,) bool.

    A point's spread is its mean distance to its ``neighbors`` nearest neighbours; it is an
    outlier when its spread exceeds ``ratio`` times the median spread of those neighbours. A
    terrestrial scan's spacing grows with range and falls with grazing view, so one threshold for
    the whole file (mean + 3 standard deviations, PCL's statistical filter) takes the sparse twigs
    far from the scanner for noise, while a stray return off a surface lies far from neighbours
    that lie close to theirs.
    """
    if points.shape[0] <= neighbors:
        return np.zeros(points.shape[0], dtype=bool)
    dist, idx = kdtree(points).query(points, k=neighbors + 1, workers=-1)
    spread = dist[:, 1:].mean(axis=1)
    return spread > ratio * np.median(spread[idx[:, 1:]], axis=1)


LEVEL_RUN_STEPS_DEG = (2.0, 0.25)
"""Steps of the direction sweep of :func:`level_run_axis`: the half turn at the first, then the
first step around its best at the second (a 3 m run drifts 1.3 cm across at half the second)."""


def level_run_axis(centroid: np.ndarray, voxel_m: float) -> np.ndarray | None:
    """The horizontal direction along which the cloud's level runs line up best: (2,) unit or None.

    A direction bins the voxel centroids by (across, height) in cells of two voxels and scores the
    voxels of its fullest cell: a straight level run (a trellis wire, a drip line) falls into one
    cell along its whole length, while a trunk spreads over the heights and wood at any other angle
    over the cells. The sweep covers the half turn every ``LEVEL_RUN_STEPS_DEG[0]``, then the
    neighbourhood of the best every ``LEVEL_RUN_STEPS_DEG[1]``; the direction returned is the
    principal axis of the best direction's fullest cell. None for fewer than two voxels.
    """
    check_shape(centroid, (None, 3), "voxel centroids")
    if len(centroid) < 2:
        return None
    xy = centroid[:, :2] - centroid[:, :2].min(axis=0)
    z = np.floor((centroid[:, 2] - centroid[:, 2].min()) / (2 * voxel_m)).astype(np.int64)
    n_z = int(z.max()) + 1

    def cells(a: float) -> np.ndarray:
        across = np.floor((xy @ np.array([-np.sin(a), np.cos(a)])) / (2 * voxel_m)).astype(np.int64)
        return (across - across.min()) * n_z + z

    def fullest(a: float) -> int:
        return int(np.bincount(cells(a)).max())

    coarse, fine = LEVEL_RUN_STEPS_DEG
    best = max(np.radians(np.arange(0.0, 180.0, coarse)), key=fullest)
    best = max(best + np.radians(np.arange(-coarse, coarse + fine / 2, fine)), key=fullest)
    # the sweep's cells are 4 cm wide, so neighbouring angles tie: the run's own direction is the
    # principal axis of the voxels in the fullest cell
    cell = cells(best)
    run = xy[cell == np.argmax(np.bincount(cell))]
    direction = np.array([np.cos(best), np.sin(best)])
    if len(run) >= 2:
        principal = np.linalg.svd(run - run.mean(axis=0), full_matrices=False)[2][0]
        direction = principal * np.sign(principal @ direction)
    return direction


def wire_voxels(centroid: np.ndarray, axis: np.ndarray, *, voxel_m: float, window_m: float, cover: float) -> np.ndarray:
    """Voxels on a trellis wire: straight, level runs along ``axis``, (M,) bool.

    In each ``window_m`` stretch along ``axis`` (a horizontal unit (2,) vector), voxels are binned by
    (across, height) in cells of two voxels (on four grids shifted by a voxel, so a wire on a cell
    border is found); a cell whose voxels cover ``cover`` of the stretch's length (the last stretch,
    up to twice as long, ends where the cloud does) is a wire, save where wood goes on above and
    below it (a trunk or a branch through the wire). A cloud shorter than ``cover`` of a stretch has
    no wire.
    """
    check_shape(centroid, (None, 3), "voxel centroids")
    check_shape(axis, (2,), "row axis")
    v = voxel_m
    wire = np.zeros(len(centroid), bool)
    if len(centroid) == 0:
        return wire
    along = centroid[:, :2] @ axis - float((centroid[:, :2] @ axis).min())
    across = centroid[:, :2] @ np.array([-axis[1], axis[0]])
    # stretches of window_m; the last one, up to twice as long, ends where the cloud does
    n_win = max(1, int(along.max() // window_m))
    win = np.minimum(np.floor(along / window_m).astype(np.int64), n_win - 1)
    step = np.floor((along - win * window_m) / v).astype(np.int64)
    steps = int(step.max()) + 1
    length = np.full(n_win, window_m)
    length[-1] = max(window_m, along.max() - (n_win - 1) * window_m)
    need = cover * length / v
    for shift_c in (0.0, v):
        for shift_z in (0.0, v):
            c = np.floor((across + shift_c) / (2 * v)).astype(np.int64)
            z = np.floor((centroid[:, 2] + shift_z) / (2 * v)).astype(np.int64)
            _, cell = np.unique(np.column_stack([win, c, z]), axis=0, return_inverse=True)
            cell = cell.reshape(-1)
            runs = np.unique(cell * steps + step)
            covered = np.bincount(runs // steps, minlength=int(cell.max()) + 1)
            wire |= covered[cell] >= need[win]
    if wire.any():
        # wood through a wire (a trunk, a branch crossing it) goes on above and below it: not wire.
        # Any voxel counts, marked or not: wood beside the wire is marked too within a cell's
        # height, while nothing of a wire lies that far above or below it.
        every = kdtree(centroid)
        idx = np.flatnonzero(wire)
        up = every.query(centroid[idx] + [0.0, 0.0, 2.5 * v], k=1, distance_upper_bound=1.5 * v)[0]
        down = every.query(centroid[idx] - [0.0, 0.0, 2.5 * v], k=1, distance_upper_bound=1.5 * v)[0]
        wire[idx[np.isfinite(up) & np.isfinite(down)]] = False
    return wire


def wire_window(centroid: np.ndarray, axis: np.ndarray, window_m: float) -> float:
    """The stretch (m) over which a wire must run: ``window_m``, or the cloud's length along ``axis``
    where that is shorter, down to half of ``window_m``. A per-tree file of a narrow tree (a spindle
    cropped to 1.7 m) is shorter than a 2 m stretch, and no run in it could cover ``cover`` of one;
    below half a stretch a wire's run is too short to tell from a level shoot."""
    along = centroid[:, :2] @ axis
    length = float(along.max() - along.min()) if len(along) else 0.0
    return min(window_m, max(length, 0.5 * window_m))


WIRE_SPREAD = 0.2
"""Largest spread across a wire's neighbourhood, in wire voxels: 4 mm at 2 cm, where a 3 mm wire with
scan noise spreads 1.5-2 mm and a branch's bark lying along the wire 5 mm and more."""


def thin_lines(points: np.ndarray, candidates: np.ndarray, *, radius_m: float, max_spread_m: float) -> np.ndarray:
    """Which ``candidates`` (indices into ``points``) lie on a thin line: (K,) bool.

    A point's neighbours within ``radius_m`` spread along one direction only: the second principal
    axis of their scatter is at most ``max_spread_m`` (standard deviation). A wire voxel also holds
    the bark of a branch trained along the wire; that surface spreads across, the wire does not.
    """
    check_shape(points, (None, 3), "points")
    if len(candidates) == 0:
        return np.zeros(0, dtype=bool)
    owner, member = ball_members(kdtree(points), points[candidates], radius_m)
    counts, spreads = group_spreads(points[member], owner, len(candidates))
    return (counts >= 3) & (spreads[:, 1] <= max_spread_m)


def on_wire_line(points: np.ndarray, axis: np.ndarray, *, voxel_m: float, window_m: float, cover: float) -> np.ndarray:
    """Which of a wire's thin points lie on its line: (K,) bool.

    In each ``window_m`` stretch along ``axis``, the points are linked in (across, height) within half a
    voxel: a wire is one such group along the whole stretch, with the wood trained along it beside it
    for part of the way. A group's line is its densest spot in (across, height) (bins of a tenth of a
    voxel); a point within 0.4 voxel of it (8 mm at 2 cm: the wire's radius and the scans' noise) is
    on it, where the points on the line cover half of ``cover`` of the stretch in voxel steps (a wire
    the scan hit in stretches still does; a shoot beside it, its own group, does not).
    """
    check_shape(points, (None, 3), "points")
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    along = points[:, :2] @ axis
    across = points[:, :2] @ np.array([-axis[1], axis[0]])
    window = np.floor((along - along.min()) / window_m).astype(np.int64)
    plane = np.column_stack([across, points[:, 2], window * 10.0 * window_m])  # stretches kept apart
    group = radius_components(plane, 0.5 * voxel_m)
    fine = 0.1 * voxel_m
    spot = np.column_stack([group, np.floor(across / fine), np.floor(points[:, 2] / fine)]).astype(np.int64)
    bins, count = np.unique(spot, axis=0, return_counts=True)
    # each group's densest spot: its first bin once sorted by group, then count downwards
    order = np.lexsort((-count, bins[:, 0]))
    first = order[np.r_[True, bins[order, 0][1:] != bins[order, 0][:-1]]]
    centre = np.zeros((int(group.max()) + 1, 2))
    centre[bins[first, 0]] = (bins[first, 1:] + 0.5) * fine
    on = np.hypot(across - centre[group, 0], points[:, 2] - centre[group, 1]) <= 0.4 * voxel_m
    steps = np.unique(np.column_stack([group[on], np.floor(along[on] / voxel_m).astype(np.int64)]), axis=0)
    covered = np.bincount(steps[:, 0], minlength=len(centre)) * voxel_m
    return on & (covered[group] >= 0.5 * cover * window_m)


def segment_tree(points_local: np.ndarray, origin: np.ndarray, config: SegmentConfig, *, seed: int) -> SegmentResult:
    """Run crop, ground removal, clustering, outlier removal and wire removal; see :class:`SegmentConfig`."""
    check_shape(points_local, (None, 3), "points")
    rng = np.random.default_rng(seed)
    keep = np.ones(points_local.shape[0], dtype=bool)
    removed: dict[str, int] = {}

    if config.crop_min_world is not None:
        points_world = points_local + origin
        inside = (points_world >= config.crop_min_world).all(axis=1) & (points_world <= config.crop_max_world).all(axis=1)
        removed["crop"] = int((keep & ~inside).sum())
        keep &= inside

    plane = None
    if config.ground is not GroundMethod.NONE and keep.any():
        idx = np.flatnonzero(keep)
        pts = points_local[idx]
        if config.ground is GroundMethod.RANSAC:
            plane = fit_ground_plane(pts, config, rng)
            ground = np.zeros(len(idx), dtype=bool) if plane is None else pts @ plane[:3] + plane[3] < config.ground_distance_m
        else:
            ground = pts[:, 2] < np.percentile(pts[:, 2], 1.0) + config.ground_height_m
        removed["ground"] = int(ground.sum())
        keep[idx[ground]] = False

    wire = np.zeros(points_local.shape[0], dtype=bool)
    if config.wires and keep.any():
        # found among all the points above the ground, where the wires are whole, and taken out last
        idx = np.flatnonzero(keep)
        centroid, voxel = voxel_downsample(points_local[idx], config.wire_voxel_m)
        axis = level_run_axis(centroid, config.wire_voxel_m)
        if axis is not None:
            window_m = wire_window(centroid, axis, config.wire_window_m)
            in_wire = np.flatnonzero(wire_voxels(centroid, axis, voxel_m=config.wire_voxel_m, window_m=window_m,
                                                 cover=config.wire_cover)[voxel])
            thin = in_wire[thin_lines(points_local[idx], in_wire, radius_m=config.wire_voxel_m,
                                      max_spread_m=WIRE_SPREAD * config.wire_voxel_m)]
            wire[idx[thin[on_wire_line(points_local[idx[thin]], axis, voxel_m=config.wire_voxel_m,
                                       window_m=window_m, cover=config.wire_cover)]]] = True

    if config.cluster_eps_m > 0 and keep.any():
        idx = np.flatnonzero(keep)
        labels = radius_components(points_local[idx], config.cluster_eps_m, voxel_m=config.cluster_eps_m / 3.0)
        largest = np.argmax(np.bincount(labels))
        other = labels != largest
        removed["cluster"] = int(other.sum())
        keep[idx[other]] = False

    if config.outlier_neighbors > 0 and keep.any():
        idx = np.flatnonzero(keep)
        out = local_outliers(points_local[idx], neighbors=config.outlier_neighbors, ratio=config.outlier_ratio)
        removed["outliers"] = int(out.sum())
        keep[idx[out]] = False

    if config.wires:
        removed["wires"] = int((keep & wire).sum())
        keep &= ~wire

    return SegmentResult(
        tree_mask=keep,
        removed=removed,
        ground_plane=None if plane is None else tuple(float(v) for v in plane),
    )
