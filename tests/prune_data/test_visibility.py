import numpy as np
import pytest

from prune_data.errors import ConfigError
from prune_data.geometry import kdtree
from prune_data.visibility import RayScan, Sight, angular_step, in_footprint, sight


def _grid(az_deg, el_deg, step_deg):
    az, el = np.meshgrid(np.radians(np.arange(*az_deg, step_deg)), np.radians(np.arange(*el_deg, step_deg)), indexing="ij")
    return np.column_stack([(np.cos(el) * np.cos(az)).ravel(), (np.cos(el) * np.sin(az)).ravel(), np.sin(el).ravel()])


def _wall_scan(position, step_deg=0.2):
    """Beams of a regular grid from ``position`` towards +x, all returning from a wall 3 m away (x = 3)."""
    d = _grid((-10, 10), (-10, 10), step_deg)
    return position + d * (3.0 / d[:, 0])[:, None]


def test_a_beam_that_returned_from_beyond_passed_through_the_point():
    wall = _wall_scan(np.zeros(3))
    rays = RayScan(wall, np.zeros(len(wall), dtype=np.int64), np.zeros((1, 3)))
    query = np.array([
        [2.0, 0.01, 0.02],   # in front of the wall: the beams went on to the wall
        [4.0, 0.0, 0.1],     # behind the wall: hidden
        [3.0, 0.2, -0.1],    # on the wall: seen
        [2.0, 2.0, 0.0],     # 45 degrees off: outside the scan
    ])
    codes = sight(query, rays, margin_m=0.01)
    assert codes[:, 0].tolist() == [Sight.THROUGH, Sight.HIDDEN, Sight.SEEN, Sight.NONE]


def test_only_a_positions_own_beams_speak_for_it():
    # position 1 stands beside the first and scans the same wall; its returns behind the query point
    # lie near position 0's line of sight too, but position 0 never looked that way
    wall_1 = _wall_scan(np.array([0.0, 0.5, 0.0]))
    wall_0 = _wall_scan(np.zeros(3))
    wall_0 = wall_0[wall_0[:, 1] < -0.3]
    points = np.concatenate([wall_0, wall_1])
    source = np.r_[np.zeros(len(wall_0), dtype=np.int64), np.ones(len(wall_1), dtype=np.int64)]
    rays = RayScan(points, source, np.array([[0.0, 0, 0], [0.0, 0.5, 0]]))
    codes = sight(np.array([[2.0, 0.3, 0.0]]), rays, margin_m=0.01)
    assert codes.tolist() == [[Sight.NONE, Sight.THROUGH]]


def test_the_angular_step_is_the_grids_larger_step():
    # at 40 degrees elevation the azimuth step shrinks to 0.77 of the elevation step; every direction
    # must lie within the tolerance of a beam, so the step is the elevation step
    d = _grid((0, 10), (35, 45), 0.1)
    assert angular_step(kdtree(d)) == pytest.approx(np.radians(0.1), rel=0.02)


def test_a_ray_scan_names_its_positions():
    with pytest.raises(ConfigError, match="2 scan positions"):
        RayScan(np.zeros((3, 3)), np.array([0, 1, 2]), np.zeros((2, 3)))


def test_the_footprint_is_the_hull_of_the_scans_points_in_x_and_y():
    floor = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 1, 0], [0.0, 1, 0]])
    rays = RayScan(floor, np.zeros(4, dtype=np.int64), np.zeros((1, 3)))
    query = np.array([[0.5, 0.5, 3.0], [1.2, 0.5, 0.0], [0.99, 0.01, -1.0]])
    assert in_footprint(query, rays).tolist() == [True, False, True]
    # a scan along one line covers no area
    line = RayScan(floor[:2], np.zeros(2, dtype=np.int64), np.zeros((1, 3)))
    assert not in_footprint(query, line).any()
