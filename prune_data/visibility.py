"""Visibility: what each scan position of a campaign saw along the direction of a point.

Takes query points (N, 3) and a :class:`RayScan`, the scan's points (M, 3) in the same frame with,
for each, the index of the position that measured it and the positions (S, 3); gives (N, S) uint8
:class:`Sight` codes. A terrestrial scan knows where each of its points was measured from (the
scan positions of a registered project, and ``point_source_id`` in the LAS records); that turns
the cloud into rays, as raycloudtools' transient detection uses it: a beam that returned from
beyond a point passed through where the point was, so whatever the point lay on is gone there,
while a beam that returned from in front of it says only that the point was hidden.

Only a position's own returns speak for it. A return another position measured beyond the point
says nothing about this position's beam, which may have stopped at something outside the file's
crop box; with every return counted alike, kept bark hidden behind a cropped-away neighbour reads
as seen through.

Usage::

    rays = RayScan(after_points, source_index, positions_m)
    codes = sight(before_points, rays, margin_m=0.008)
    seen_through = (codes == Sight.THROUGH).any(axis=1)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from prune_data.errors import ConfigError
from prune_data.geometry import check_shape, kdtree

BEAM_TOLERANCE = 0.75
"""A position's beams within this many of its angular steps (:func:`angular_step`) of a point's
direction speak for the point: a regular grid has a beam within 0.71 steps of any direction."""


class Sight(enum.IntEnum):
    """What one scan position's beams near a point's direction returned."""

    NONE = 0
    """No return: the beams went out of range, into the sky or outside the file's crop."""
    HIDDEN = 1
    """A return in front of the point: something stood between it and the scanner."""
    THROUGH = 2
    """Returns only beyond the point: the beams passed where it was."""
    SEEN = 3
    """A return at the point (within the margin), none in front."""


@dataclass(frozen=True)
class RayScan:
    """A scan as rays: ``points`` (M, 3) float64, ``source`` (M,) int64 index into ``positions_m`` (S, 3)
    of the position each point was measured from; one frame, metres."""

    points: np.ndarray
    source: np.ndarray
    positions_m: np.ndarray

    def __post_init__(self) -> None:
        check_shape(self.points, (None, 3), "ray scan points")
        check_shape(self.positions_m, (None, 3), "scan positions")
        check_shape(self.source, (self.points.shape[0],), "ray sources")
        if len(self.source) and (self.source.min() < 0 or self.source.max() >= len(self.positions_m)):
            raise ConfigError(f"ray sources must index the {len(self.positions_m)} scan positions, "
                              f"got {int(self.source.min())}..{int(self.source.max())}")


STEP_SAMPLE = 20_000
"""Beams whose neighbours give a position's angular step: its median settles long before all are used."""


def angular_step(beams: cKDTree, *, seed: int = 0) -> float:
    """A position's angular step (radians) from a kd-tree of its beams' unit directions: the median angle to
    the fourth nearest beam. On a scanner's azimuth-elevation grid the nearest two lie one azimuth
    step away, which shrinks with the cosine of the elevation, the next two one elevation step away:
    the larger step, so that every direction lies within 0.71 of it of some beam."""
    directions = beams.data
    if len(directions) < 5:
        return 0.0
    sample = directions
    if len(directions) > STEP_SAMPLE:
        sample = directions[np.random.default_rng(seed).choice(len(directions), STEP_SAMPLE, replace=False)]
    d, _ = beams.query(sample, k=5, workers=-1)
    return float(np.median(d[:, 4]))


def sight(query: np.ndarray, rays: RayScan, *, margin_m: float) -> np.ndarray:
    """Each scan position's view of each query point: (N, S) uint8 :class:`Sight` codes.

    The position's own beam nearest the point's direction speaks for it, if it lies within
    :data:`BEAM_TOLERANCE` of the position's angular step: a return closer than the point by more
    than ``margin_m`` hides it, one beyond it by more than ``margin_m`` passed through it, one nearer
    saw it. (Any beam of a wider cone would find the edge of whatever stands in front of a point
    beside its line of sight, and call it hidden.)
    ``margin_m`` should exceed the range noise: a return that close cannot be told from the point.
    """
    check_shape(query, (None, 3), "query points")
    out = np.full((query.shape[0], len(rays.positions_m)), Sight.NONE, dtype=np.uint8)
    if not len(query):
        return out
    for k, position in enumerate(rays.positions_m):
        own = rays.points[rays.source == k] - position
        own_range = np.linalg.norm(own, axis=1)
        own, own_range = own[own_range > 0], own_range[own_range > 0]
        if len(own) < 5:
            continue
        beams = kdtree(own / own_range[:, None])
        q = query - position
        q_range = np.maximum(np.linalg.norm(q, axis=1), 1e-9)
        gap, nearest = beams.query(q / q_range[:, None], k=1, distance_upper_bound=BEAM_TOLERANCE * angular_step(beams),
                                   workers=-1)
        has = np.isfinite(gap)
        ahead = own_range[nearest[has]] - q_range[has]
        out[has, k] = np.where(ahead < -margin_m, Sight.HIDDEN, np.where(ahead > margin_m, Sight.THROUGH, Sight.SEEN))
    return out


FOOTPRINT_SAMPLE = 100_000
"""About this many of a scan's points (at most twice as many), evenly strided, give its footprint's
hull: a hull of a subset lies inside the whole one, so a point it holds is inside the file."""


def in_footprint(query: np.ndarray, rays: RayScan) -> np.ndarray:
    """Whether each query point lies over the scan's footprint: inside the convex hull, in x and y, of
    the scan's points (a file cropped by a box in its own frame covers that box, ground included).
    (N,) bool. A position's beam that returns nothing within the file says the space before the
    file's edge was empty only for points the file reaches."""
    check_shape(query, (None, 3), "query points")
    xy = rays.points[:: max(1, len(rays.points) // FOOTPRINT_SAMPLE), :2]
    if len(query) == 0 or len(xy) < 3 or np.linalg.matrix_rank(xy - xy.mean(axis=0)) < 2:
        return np.zeros(len(query), dtype=bool)
    hull = ConvexHull(xy)
    return (query[:, :2] @ hull.equations[:, :2].T + hull.equations[:, 2] <= 0).all(axis=1)


__all__ = ["BEAM_TOLERANCE", "FOOTPRINT_SAMPLE", "RayScan", "Sight", "angular_step", "in_footprint", "sight"]
