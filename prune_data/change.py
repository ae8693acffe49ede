"""Change detection: which before points the pruner removed.

Takes the before tree points and the aligned after points, (N, 3) and (M, 3)
float64 in one frame, and gives per-point labels (1 removed, 0 kept) and the
distance of every before point to the after scan.

Three methods:

``radius`` (the paper's rule)
    A before point is removed when no after point lies within ``radius_m``.
``m3c2`` (the geosciences' change distance; needs the ``m3c2`` extra, py4dgeo)
    py4dgeo's M3C2 (Lague et al. 2013) with every before point a core point: normals from
    the before scan within ``m3c2_normal_m``, after points counted within a cylinder of
    radius ``m3c2_cylinder_m`` along the normal; a before point is removed when the
    cylinder holds no after point within ``radius_m`` either way, or the distance exceeds
    ``radius_m``. It measures along the surface normal instead of to the nearest point.
``region`` (default)
    Hysteresis on the same distances, over the tree's connectivity, then a boundary
    refinement:

    1. Seeds: points farther than ``seed_m`` (2.5 cm, half the paper's radius; ``None``
       means ``radius_m``) from the after scan, kept only where at least
       ``min_region_points`` of them cluster (linked within ``radius_m``), so isolated
       noise is no seed while the sparse tip of a removed branch is. A short shoot
       growing towards the leader lies within 5 cm of kept wood all along, so the
       paper's radius would give it no seed at all.
    2. Candidates: points farther than a weak threshold: ``weak_factor`` times the
       median distance (the scans' own noise-plus-spacing level), but at least
       ``weak_spacing`` times the before scan's median point spacing (closer than that,
       a removed point cannot be told from a kept one) and ``weak_min_m``; and farther
       than ``local_spacing`` times the after scan's own spacing at the nearest after
       point, so that surface the after scan saw only sparsely is not a candidate. A connected region of candidates (linked within
       ``connect_m``) that holds a seed is removed as a whole, so the parts of a
       removed branch that pass within 5 cm of a branch that stays are recovered.
       A region without a seed is removed too when it is a whole thin shoot: a removed
       shoot lying along kept wood stays within the seed distance all its length, but the
       before scan saw it from all round, as a thin round cylinder, while kept bark the after
       scan missed is a strip seen from one side. Its points' spread across (second
       principal axis, standard deviation) is at most ``shoot_spread_m``, three times less
       than along it, the third axis at least ``shoot_round`` of the second, and it holds
       twice ``min_region_points``. A region without a seed that is as thin and round but too
       short for that, with ``min_region_points``, is removed when it lies within two links
       (``connect_m``) of a removed region: the rest of a removed shoot beyond a stretch where it
       brushed kept wood and came within the weak threshold of the after scan (applied after the
       rays' verdicts below, to the regions they leave removed).
       Where the after scan carries its rays (its scan positions, and the position each point
       was measured from: :mod:`prune_data.visibility`), they add regions and take them away. A
       region without a seed, of ``min_region_points`` or more, is removed when more than
       ``through_share`` of its points lie where a beam of the after scan passed and returned
       from beyond: a shoot lying along kept wood, through which the after scan saw that wood.
       It is removed too when more than ``through_share`` of its points were left clear by most
       after positions (their beams there returned from beyond or not at all: a shoot with the
       sky or the file's edge behind it), unless it is flat (a strip of a pole or a wire the
       after scan's beams fell beside) or reaches outside the after file's footprint. A
       region with a seed is kept when at least ``hidden_share`` of its seeds were hidden from
       every after position that returned anything near their direction, and passed through by
       none: kept bark on the far side of a limb, more than 2.5 cm from what the after scan saw.
       The seeds are the region's evidence of removal, so that share is theirs: the weak points
       round them lie near what the after scan saw, and a few of them that one position's beams
       passed would otherwise outvote the occlusion that explains the seeds. Of the weak points it
       asks only as many to have been hidden from some position: a removed branch behind kept wood
       whose seeds were hidden also holds points that no position found anything in front of.
       (A removed branch that no after position could see is kept too; nothing in the scans
       tells the two apart.)
    3. Boundary: near the cut the after scan ends at the cut plane, so removed
       points there lie closer than the weak threshold to the stub. For points
       within ``boundary_m`` of a removed region, compare the centroid of the after
       scan and of the before scan within ``boundary_m`` (over voxel cells of a sixth
       of ``boundary_m``): kept surface has both
       centred alike, while past the cut the after points lie all on the stub's side.
       A shift of more than ``boundary_shift`` times ``boundary_m`` marks the point
       removed (a point on a straight cut plane sees a shift of about half the
       ball on a thin branch, a little less on a wide one). Repeated
       ``boundary_passes`` times.

Usage::

    distance_m = distances_to(before_tree, after_aligned)
    result = detect_changes(before_tree, distance_m, ChangeConfig())
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from prune_data.config import enum_value
from prune_data.errors import ConfigError
from prune_data.extras import require
from prune_data.geometry import (
    ball_members, check_shape, group_spreads, kdtree, median_spacing, radius_components, voxel_downsample,
)
from prune_data.visibility import RayScan, Sight, in_footprint, sight

DISTANCE_CAP_M = 1.0
BOUNDARY_CELLS = 6
"""Voxel cells per boundary radius for the boundary centroids (about 110 cells in a ball on a surface)."""


class ChangeMethod(str, enum.Enum):
    REGION = "region"
    RADIUS = "radius"
    M3C2 = "m3c2"


@dataclass(frozen=True)
class ChangeConfig:
    """Parameters of :func:`detect_changes` (metres).

    ``shoots`` turns the shoot rules of step 2 (a whole shoot, the rest of a shoot) on or off,
    ``rays`` the use of the after scan's rays where it carries them; ``through_share`` is the share
    of a region's points the rays must have passed through (or left clear), ``hidden_share`` that
    of its seeds they must have found hidden, to decide it (step 2).
    ``connect_m`` of ``None`` means five times the median spacing of the before points;
    ``boundary_m`` of ``None`` means twice the weak threshold; ``boundary_passes = 0``
    turns the boundary refinement off.
    """

    method: ChangeMethod = ChangeMethod.REGION
    radius_m: float = 0.05
    seed_m: float | None = 0.025
    weak_factor: float = 2.5
    weak_spacing: float = 1.5
    local_spacing: float = 2.0
    weak_min_m: float = 0.005
    connect_m: float | None = None
    min_region_points: int = 10
    shoots: bool = True
    shoot_spread_m: float = 0.008
    shoot_round: float = 0.65
    rays: bool = True
    through_share: float = 0.5
    hidden_share: float = 0.95
    boundary_m: float | None = None
    boundary_shift: float = 0.4
    boundary_passes: int = 3
    m3c2_normal_m: float = 0.02
    m3c2_cylinder_m: float = 0.01

    @property
    def uses_rays(self) -> bool:
        """Whether labelling takes the after scan's rays where it carries them: only the region
        method does, with ``rays`` on."""
        return self.rays and self.method is ChangeMethod.REGION

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", enum_value(ChangeMethod, self.method, "method"))
        if not self.radius_m > 0:
            raise ConfigError(f"radius_m must be positive, got {self.radius_m}")
        if not (self.weak_factor > 0 and self.weak_min_m > 0 and self.weak_spacing >= 0 and self.local_spacing >= 0):
            raise ConfigError("weak_factor and weak_min_m must be positive, weak_spacing and local_spacing >= 0")
        if self.connect_m is not None and not self.connect_m > 0:
            raise ConfigError(f"connect_m must be positive, got {self.connect_m}")
        if self.boundary_m is not None and not self.boundary_m > 0:
            raise ConfigError(f"boundary_m must be positive, got {self.boundary_m}")
        if self.min_region_points < 0 or self.boundary_passes < 0:
            raise ConfigError("min_region_points and boundary_passes must be >= 0")
        if not (self.shoot_spread_m > 0 and 0 < self.shoot_round <= 1):
            raise ConfigError("shoot_spread_m must be positive and shoot_round lie in (0, 1]")
        if not (0 <= self.through_share < 1 and 0 < self.hidden_share <= 1):
            raise ConfigError("through_share must lie in [0, 1) and hidden_share in (0, 1]")
        if not 0 < self.boundary_shift < 1:
            raise ConfigError(f"boundary_shift must lie in (0, 1), got {self.boundary_shift}")
        if not (self.m3c2_normal_m > 0 and self.m3c2_cylinder_m > 0):
            raise ConfigError("m3c2_normal_m and m3c2_cylinder_m must be positive")


@dataclass(frozen=True)
class ChangeResult:
    """Per-point outcome: ``removed`` (N,) bool and ``distance_m`` (N,) float64 capped at 1 m.

    ``weak_m``, ``connect_m`` and ``boundary_m`` are the thresholds the region method
    used (None for radius).
    """

    removed: np.ndarray
    distance_m: np.ndarray
    weak_m: float | None = None
    connect_m: float | None = None
    boundary_m: float | None = None


def distances_to(query: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Distance from each query point to its nearest reference point, capped at 1 m, (N,) float64."""
    check_shape(query, (None, 3), "query points")
    check_shape(reference, (None, 3), "reference points")
    if reference.shape[0] == 0:
        return np.full(query.shape[0], DISTANCE_CAP_M)
    dist, _ = kdtree(reference).query(query, k=1, distance_upper_bound=DISTANCE_CAP_M, workers=-1)
    return np.minimum(dist, DISTANCE_CAP_M)


def _valid_seeds(before: np.ndarray, seeds: np.ndarray, link_m: float, min_points: int) -> np.ndarray:
    """Seeds that belong to a cluster of at least ``min_points`` seeds linked within ``link_m``."""
    idx = np.flatnonzero(seeds)
    valid = np.zeros_like(seeds)
    if idx.size:
        comp = radius_components(before[idx], link_m, voxel_m=link_m / 3.0)
        valid[idx] = (np.bincount(comp) >= min_points)[comp]
    return valid


SHOOT_ELONGATION = 3.0
"""A whole shoot spreads at least this many times more along its axis than across it."""


SHOOT_REST_LINKS = 2.0
"""A shoot-shaped region this many links (``connect_m``) or less from a removed region is the rest of
its shoot: one link of wood within the weak threshold between them, where the shoot brushed kept wood."""


def _shoot_shapes(points: np.ndarray, comp: np.ndarray, n_comp: int, spread_m: float,
                  round_share: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The shoot tests of the components (labels ``comp`` of ``points``): (C,) each.

    From the principal spreads (standard deviations) s0 >= s1 >= s2 of a component's points:
    ``size``, its point count; ``thin_round``, s1 at most ``spread_m`` and s2 at least
    ``round_share`` of s1 (a cylinder seen from all round; a strip of bark is flat), of 3 points
    or more; ``elongated``, s0 at least ``SHOOT_ELONGATION`` times s1. A whole thin shoot is
    thin, round and elongated.
    """
    size, spreads = group_spreads(points, comp, n_comp)
    s2, s1, s0 = spreads.T
    return size, (size >= 3) & (s1 <= spread_m) & (s2 >= round_share * s1), s0 >= SHOOT_ELONGATION * s1


def _near_taken(points: np.ndarray, comp: np.ndarray, take: np.ndarray, asked: np.ndarray, reach_m: float) -> np.ndarray:
    """Which of the ``asked`` components (C,) bool hold a point within ``reach_m`` of a point of a
    ``take`` component: (C,) bool."""
    near = np.zeros_like(take)
    query = np.flatnonzero(asked[comp])
    if query.size and take.any():
        d, _ = kdtree(points[take[comp]]).query(points[query], k=1, distance_upper_bound=reach_m, workers=-1)
        near[comp[query[np.isfinite(d)]]] = True
    return near


FLAT = 0.25
"""A region whose thinnest principal spread is below this share of the middle one is a surface seen
from one side (a strip of a pole, a wire or bark): range noise is all its thickness."""


def _ray_verdicts(
    points: np.ndarray, seeds: np.ndarray, comp: np.ndarray, n_comp: int, rays: RayScan, margin_m: float,
    config: ChangeConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """What the after scan's rays say of each candidate region (labels ``comp`` of ``points``): (C,) bool each.

    ``gone``: it holds ``config.min_region_points`` and more than ``config.through_share`` of its
    points were passed through by a beam of some position (:data:`Sight.THROUGH`), or left clear
    by most positions: their beams there passed beyond the point or returned nothing within the
    file (THROUGH or NONE from more than half of the positions), where the region is not flat
    (:data:`FLAT`) and lies within the after file's footprint (:func:`in_footprint`; outside it,
    a beam's return may have been cropped away). ``hidden``: at least ``config.hidden_share`` of its
    seeds (``seeds``, (P,) bool) were hidden from every position that returned anything near their
    direction, and passed through by none, and as large a share of all its points was hidden from
    some position; False where it holds no seed. ``margin_m`` is the range within which a return
    is the point itself.
    """
    codes = sight(points, rays, margin_m=margin_m)
    size = np.bincount(comp, minlength=n_comp)

    def share(per_point: np.ndarray) -> np.ndarray:
        return np.bincount(comp, weights=per_point, minlength=n_comp) / np.maximum(size, 1)

    hidden = ((codes == Sight.HIDDEN) | (codes == Sight.NONE)).all(axis=1) & (codes == Sight.HIDDEN).any(axis=1)
    big = size >= config.min_region_points
    gone = big & (share((codes == Sight.THROUGH).any(axis=1)) > config.through_share)
    left_clear = 2 * ((codes == Sight.THROUGH) | (codes == Sight.NONE)).sum(axis=1) > codes.shape[1]
    clear = big & ~gone & (share(left_clear) > config.through_share)
    if clear.any():
        _, spreads = group_spreads(points, comp, n_comp)
        clear &= spreads[:, 0] >= FLAT * spreads[:, 1]
        clear[comp[~in_footprint(points, rays)]] = False
    n_seeds = np.bincount(comp, weights=seeds, minlength=n_comp)
    hidden_seeds = np.bincount(comp, weights=hidden & seeds, minlength=n_comp)
    behind = (codes == Sight.HIDDEN).any(axis=1)
    return gone | clear, ((n_seeds > 0) & (hidden_seeds >= config.hidden_share * n_seeds)
                          & (share(behind) >= config.hidden_share))


def _refine_boundary(
    before: np.ndarray, removed: np.ndarray, before_cells: cKDTree, after_cells: cKDTree, boundary_m: float, shift: float,
) -> np.ndarray:
    """Mark kept points beside removed regions whose after-scan neighbourhood is one-sided.

    The centroids are taken over voxel centres (``before_cells``, ``after_cells``), which
    bounds the work at any density and weighs the surface by area, not by point count.
    """
    out = removed.copy()
    rem = np.flatnonzero(removed)
    if rem.size == 0:
        return out
    kept = np.flatnonzero(~removed)
    d_band, _ = kdtree(before[rem]).query(before[kept], k=1, distance_upper_bound=boundary_m, workers=-1)
    band = kept[np.isfinite(d_band)]
    if band.size == 0:
        return out
    q = before[band]
    c_before = _ball_centroids(before_cells, q, boundary_m)
    c_after = _ball_centroids(after_cells, q, boundary_m)
    no_after = ~np.isfinite(c_after).all(axis=1)
    offset = np.linalg.norm(np.where(no_after[:, None], 0.0, c_after) - c_before, axis=1)
    out[band[no_after | (offset > shift * boundary_m)]] = True
    return out


def _ball_centroids(tree: cKDTree, query: np.ndarray, radius_m: float) -> np.ndarray:
    """Centroid of the tree's points within ``radius_m`` of each query point; NaN rows where there are none."""
    points = tree.data
    owner, member = ball_members(tree, query, radius_m)
    counts = np.bincount(owner, minlength=len(query))
    out = np.full((len(query), 3), np.nan)
    has = counts > 0
    if has.any():
        sums = np.column_stack([np.bincount(owner, weights=points[member, k], minlength=len(query)) for k in range(3)])
        out[has] = sums[has] / counts[has, None]
    return out


def detect_changes(
    before: np.ndarray, distance_m: np.ndarray, config: ChangeConfig, *, after: np.ndarray | None = None,
    rays: RayScan | None = None, seed: int = 0,
) -> ChangeResult:
    """Label each before point removed or kept; see the module docstring.

    Parameters
    ----------
    before : (N, 3) float64
        Before tree points, metres.
    distance_m : (N,) float64
        Their distances to the aligned after scan (:func:`distances_to`).
    after : (M, 3) float64, optional
        The aligned after scan; needed for the region method's boundary refinement.
    rays : RayScan, optional
        The after scan as rays, aligned like ``after`` (its points may be a subset of ``after``'s).
    """
    check_shape(before, (None, 3), "before points")
    check_shape(distance_m, (before.shape[0],), "change distances")
    if config.method is ChangeMethod.M3C2:
        if after is None:
            raise ConfigError("the m3c2 method needs the aligned after scan")
        return ChangeResult(removed=m3c2_removed(before, after, config), distance_m=distance_m)
    seeds = distance_m > config.radius_m
    if config.method is ChangeMethod.RADIUS or before.shape[0] < 2:
        return ChangeResult(removed=seeds, distance_m=distance_m)

    spacing_m = median_spacing(before, seed=seed)
    weak_m = float(min(max(config.weak_factor * np.median(distance_m), config.weak_spacing * spacing_m, config.weak_min_m), config.radius_m))
    connect_m = config.connect_m if config.connect_m is not None else 5.0 * spacing_m
    if config.seed_m is not None:
        seeds = distance_m > config.seed_m
    seeds = _valid_seeds(before, seeds, config.radius_m, config.min_region_points)
    weak = distance_m > weak_m
    if after is not None and config.local_spacing > 0 and weak.any():
        # where the after scan is sparse (grazing view, partial occlusion), kept surface lies
        # up to its local spacing away: compare with the spacing at the nearest after point
        after_tree = kdtree(after)
        w = np.flatnonzero(weak)
        _, nearest = after_tree.query(before[w], k=1, workers=-1)
        local, _ = after_tree.query(after[nearest], k=2, workers=-1)
        weak[w] = distance_m[w] > config.local_spacing * local[:, 1]
    candidates = np.flatnonzero(weak | seeds)
    removed = np.zeros(before.shape[0], dtype=bool)
    if candidates.size:
        comp = radius_components(before[candidates], connect_m)
        n_comp = int(comp.max()) + 1
        has_seed = np.bincount(comp, weights=seeds[candidates], minlength=n_comp) > 0
        take = has_seed.copy()
        if config.shoots:
            size, thin_round, elongated = _shoot_shapes(before[candidates], comp, n_comp, config.shoot_spread_m,
                                                        config.shoot_round)
            take |= thin_round & elongated & (size >= 2 * config.min_region_points)
        if rays is not None and config.rays:
            gone, hidden = _ray_verdicts(before[candidates], seeds[candidates], comp, n_comp, rays, weak_m, config)
            take |= gone
            take &= ~hidden  # a hidden region holds a seed (_ray_verdicts)
        if config.shoots:
            # seedless only: a seeded region that is not taken is one the rays found hidden
            rest = ~take & ~has_seed & thin_round & (size >= config.min_region_points)
            take |= _near_taken(before[candidates], comp, take, rest, SHOOT_REST_LINKS * connect_m)
        removed[candidates] = take[comp]
    boundary_m = config.boundary_m if config.boundary_m is not None else 2.0 * weak_m
    if after is not None and config.boundary_passes > 0 and removed.any():
        cell_m = boundary_m / BOUNDARY_CELLS
        before_cells = kdtree(voxel_downsample(before, cell_m)[0])
        lo, hi = before.min(axis=0) - boundary_m, before.max(axis=0) + boundary_m
        near = after[(after >= lo).all(axis=1) & (after <= hi).all(axis=1)]
        after_cells = kdtree(voxel_downsample(near, cell_m)[0] if len(near) else np.empty((0, 3)))
        for _ in range(config.boundary_passes):
            removed = _refine_boundary(before, removed, before_cells, after_cells, boundary_m, config.boundary_shift)
    return ChangeResult(removed=removed, distance_m=distance_m, weak_m=weak_m, connect_m=connect_m, boundary_m=boundary_m)


def m3c2_removed(before: np.ndarray, after: np.ndarray, config: ChangeConfig) -> np.ndarray:
    """The ``m3c2`` rule (module docstring): (N,) bool, removed where py4dgeo's M3C2 distance is
    undefined within ``radius_m`` or larger than it."""
    require("m3c2", "--method m3c2")
    import py4dgeo
    import logging

    # py4dgeo logs INFO to stdout and everything to a py4dgeo.log in the working folder, which
    # no command of ours may write into: keep its warnings on stderr only
    log = logging.getLogger("py4dgeo")
    log.setLevel(logging.WARNING)
    for handler in [h for h in log.handlers if isinstance(h, logging.FileHandler)]:
        log.removeHandler(handler)
        handler.close()
    if len(after) == 0:
        return np.ones(len(before), dtype=bool)
    # py4dgeo keeps its own kd-trees; both clouds stay in the before cloud's local frame (metres)
    m3c2 = py4dgeo.M3C2(epochs=(py4dgeo.Epoch(np.ascontiguousarray(before)), py4dgeo.Epoch(np.ascontiguousarray(after))),
                        corepoints=np.ascontiguousarray(before), normal_radii=(config.m3c2_normal_m,),
                        cyl_radius=config.m3c2_cylinder_m, max_distance=config.radius_m)
    distances, _ = m3c2.run()
    return ~(np.abs(distances) <= config.radius_m)
