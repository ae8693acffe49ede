"""Segmentation: which points of a scan belong to the tree.

Takes (N, 3) float64 local points (and their origin, for a world-frame crop box)
and gives a boolean tree mask plus the number of points each stage removed, in
this order: crop box, ground removal (RANSAC plane or height threshold),
Euclidean clustering keeping the largest cluster, and statistical outlier
removal. Clustering comes before outlier removal because sparse real scans hang
together through isolated points: removing them first splits off real branches
(the AdTree sample tree7 loses 2,500 of its 15,130 points to clustering that
way, 524 this way). The paper uses "Euclidean clustering and axis-aligned
bounding box"; the ground and outlier stages make raw TLS rows usable.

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
from prune_data.geometry import check_shape, kdtree, radius_components, voxel_downsample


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
        points closer than ``ground_distance_m`` to it or below it. ``height``: remove points
        lower than ``ground_height_m`` above the scan's 1st-percentile height. ``none``.
    ground_max_tilt_deg
        Largest angle between the ground plane's normal and +z.
    ground_min_share
        A plane holding fewer than this share of the (voxelized) points is not ground.
    cluster_eps_m
        Euclidean clustering link distance; ``0`` turns clustering off.
    outlier_neighbors, outlier_std_ratio
        Statistical outlier removal: drop points whose mean distance to their k
        neighbours exceeds mean + ratio * std; ``outlier_neighbors = 0`` turns it off.
    """

    crop_min_world: tuple[float, float, float] | None = None
    crop_max_world: tuple[float, float, float] | None = None
    ground: GroundMethod = GroundMethod.RANSAC
    ground_distance_m: float = 0.04
    ground_height_m: float = 0.10
    ground_max_tilt_deg: float = 15.0
    ground_min_share: float = 0.02
    ground_iterations: int = 500
    cluster_eps_m: float = 0.25
    outlier_neighbors: int = 16
    outlier_std_ratio: float = 3.0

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
        for name in ("ground_distance_m", "ground_height_m", "outlier_std_ratio"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if self.cluster_eps_m < 0 or self.outlier_neighbors < 0:
            raise ConfigError("cluster_eps_m and outlier_neighbors must be >= 0")


@dataclass(frozen=True)
class SegmentResult:
    """Tree mask and what each stage removed.

    ``removed`` maps stage name (crop, ground, cluster, outliers) to the number of
    points that stage removed; ``ground_plane`` is (a, b, c, d) with a x + b y + c z + d = 0
    in the local frame and c > 0, or None.
    """

    tree_mask: np.ndarray
    removed: dict[str, int] = field(default_factory=dict)
    ground_plane: tuple[float, float, float, float] | None = None


def fit_ground_plane(points: np.ndarray, config: SegmentConfig, rng: np.random.Generator) -> np.ndarray | None:
    """RANSAC for a near-horizontal plane in the lowest part of the cloud; (4,) plane or None."""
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
    return np.append(normal, -normal @ centroid)


def statistical_outliers(points: np.ndarray, *, neighbors: int, std_ratio: float) -> np.ndarray:
    """Boolean mask of points whose mean distance to ``neighbors`` neighbours is unusually large."""
    if points.shape[0] <= neighbors:
        return np.zeros(points.shape[0], dtype=bool)
    dist, _ = kdtree(points).query(points, k=neighbors + 1, workers=-1)
    mean = dist[:, 1:].mean(axis=1)
    return mean > mean.mean() + std_ratio * mean.std()


def segment_tree(points_local: np.ndarray, origin: np.ndarray, config: SegmentConfig, *, seed: int) -> SegmentResult:
    """Run crop, ground removal, clustering and outlier removal; see :class:`SegmentConfig`."""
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

    if config.cluster_eps_m > 0 and keep.any():
        idx = np.flatnonzero(keep)
        labels = radius_components(points_local[idx], config.cluster_eps_m, voxel_m=config.cluster_eps_m / 3.0)
        largest = np.argmax(np.bincount(labels))
        other = labels != largest
        removed["cluster"] = int(other.sum())
        keep[idx[other]] = False

    if config.outlier_neighbors > 0 and keep.any():
        idx = np.flatnonzero(keep)
        out = statistical_outliers(points_local[idx], neighbors=config.outlier_neighbors, std_ratio=config.outlier_std_ratio)
        removed["outliers"] = int(out.sum())
        keep[idx[out]] = False

    return SegmentResult(
        tree_mask=keep,
        removed=removed,
        ground_plane=None if plane is None else tuple(float(v) for v in plane),
    )
