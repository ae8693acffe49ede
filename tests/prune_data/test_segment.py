import dataclasses

import numpy as np
import pytest

from prune_data.errors import ConfigError
from prune_data.segment import GroundMethod, SegmentConfig, segment_tree, wire_window
from prune_data.synth.pairs import LABEL_CLUTTER
from tests.prune_data.test_change import _cylinder


def test_segmentation_separates_tree_from_ground_and_pole(make_small_pair):
    pair = make_small_pair(0, pole_distance_m=1.5)
    pts = pair.before_world - pair.before_world.min(axis=0)
    result = segment_tree(pts, np.zeros(3), SegmentConfig(), seed=0)
    clutter = pair.labels_before == LABEL_CLUTTER
    assert not (result.tree_mask & clutter).any()
    # the tree loses only its base (within the ground band) and a few outliers
    assert (result.tree_mask[~clutter]).mean() > 0.97
    assert set(result.removed) == {"ground", "cluster", "outliers", "wires"}
    assert sum(result.removed.values()) == int((~result.tree_mask).sum())
    assert result.ground_plane is not None and result.ground_plane[2] > 0.99


def test_crop_box_in_world_frame(make_small_pair):
    pair = make_small_pair(1)
    origin = np.floor(pair.before_world.min(axis=0))
    pts = pair.before_world - origin
    cfg = SegmentConfig(crop_min_world=(-0.3, -0.3, 0.5), crop_max_world=(0.3, 0.3, 1.0), ground=GroundMethod.NONE, cluster_eps_m=0)
    result = segment_tree(pts, origin, cfg, seed=0)
    kept = pair.before_world[result.tree_mask]
    assert kept.size and (kept >= [-0.3, -0.3, 0.5]).all() and (kept <= [0.3, 0.3, 1.0]).all()
    assert result.removed["crop"] > 0


def test_vertical_wall_is_not_taken_for_ground():
    rng = np.random.default_rng(0)
    wall = np.column_stack([rng.uniform(0, 2, 20000), rng.normal(0, 0.005, 20000), rng.uniform(0, 2, 20000)])
    result = segment_tree(wall, np.zeros(3), SegmentConfig(cluster_eps_m=0, outlier_neighbors=0), seed=0)
    assert result.removed["ground"] < 0.05 * len(wall)


def test_a_file_of_tree_points_alone_loses_no_wood_to_a_ground():
    # a 2D wall's trunk with level laterals and nothing under it, as `prune-data split` writes a
    # tree: the laterals' layer is flat and full enough for a ground plane, but wood lies below it
    rng = np.random.default_rng(0)
    parts = [_cylinder(rng, (0, 0, 0), (0, 0, 1.6), 0.05, 12000)]
    for height in (0.45, 0.9, 1.35):
        for direction in (-1, 1):
            parts.append(_cylinder(rng, (0, 0, height), (0.8 * direction, 0, height), 0.02, 3000))
    tree = np.concatenate(parts) + rng.normal(0, 0.002, (12000 + 6 * 3000, 3))
    result = segment_tree(tree, np.zeros(3), SegmentConfig(), seed=0)
    assert result.ground_plane is None
    assert result.removed["ground"] == 0
    assert result.tree_mask.mean() > 0.99


def test_height_ground_method():
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(-1, 1, (5000, 2)), rng.normal(0, 0.01, 5000)])
    trunk = np.column_stack([rng.normal(0, 0.02, (2000, 2)), rng.uniform(0.2, 2.0, 2000)])
    pts = np.concatenate([ground, trunk])
    cfg = SegmentConfig(ground=GroundMethod.HEIGHT, ground_height_m=0.1, cluster_eps_m=0, outlier_neighbors=0)
    result = segment_tree(pts - pts.min(axis=0), np.zeros(3), cfg, seed=0)
    assert result.tree_mask[5000:].all() and not result.tree_mask[:5000].any()


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"crop_min_world": (0, 0, 0)}, "both"),
        ({"crop_min_world": (1, 0, 0), "crop_max_world": (0, 1, 1)}, "below"),
        ({"ground_distance_m": -1}, "positive"),
        ({"outlier_ratio": 1.0}, "outlier_ratio must exceed 1"),
        ({"ground": "sky"}, "ground must be one of ransac, height, none, got 'sky'"),
    ],
)
def test_bad_segment_config(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        SegmentConfig(**kwargs)


def test_outlier_stage_keeps_a_sparse_twig_and_drops_strays_off_the_bark():
    """A twig reaching away from the scanner is sampled ever sparser, from 3 mm to 2 cm apart, beside a
    trunk sampled millimetres apart: a threshold for the whole file (mean + 3 std of the spreads)
    dropped 54 of its 60 points; strays 6-10 cm off the bark are far from neighbours that lie close to
    theirs, and go."""
    rng = np.random.default_rng(0)
    trunk = _cylinder(rng, [0, 0, 0.5], [0, 0, 1.5], 0.05, 20000)
    t = np.cumsum(np.geomspace(0.003, 0.02, 60))
    twig = np.column_stack([0.05 + t, np.zeros_like(t), 1.2 + 0.5 * t]) + rng.normal(0, 0.002, (t.size, 3))
    angle = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    off = 0.05 + np.linspace(0.06, 0.10, 6)
    strays = np.column_stack([off * np.cos(angle), off * np.sin(angle), np.linspace(0.6, 1.4, 6)])
    pts = np.concatenate([trunk, twig, strays])
    result = segment_tree(pts, np.zeros(3), SegmentConfig(ground=GroundMethod.NONE, wires=False), seed=0)
    mask = result.tree_mask
    assert mask[len(trunk):len(trunk) + len(twig)].all()
    assert not mask[-len(strays):].any()
    assert mask[:len(trunk)].mean() > 0.999


def test_default_clustering_keeps_fragments_of_a_sparse_tree():
    """Occlusion leaves gaps in real scans: a branch 15 cm from the rest is still tree."""
    rng = np.random.default_rng(0)
    trunk = np.column_stack([rng.normal(0, 0.02, (3000, 2)), rng.uniform(0, 2, 3000)])
    fragment = np.column_stack([rng.uniform(0.17, 0.6, 500), rng.normal(0, 0.01, 500), rng.normal(1.5, 0.01, 500)])
    far_pole = np.column_stack([rng.normal(1.5, 0.02, (1000, 2)), rng.uniform(0, 2, 1000)])
    pts = np.concatenate([trunk, fragment, far_pole])
    result = segment_tree(pts - pts.min(axis=0), np.zeros(3), SegmentConfig(ground=GroundMethod.NONE, outlier_neighbors=0), seed=0)
    assert result.tree_mask[:3500].all() and not result.tree_mask[3500:].any()


def _wire(rng, start, yaw_rad, length_m, step_m=0.004):
    """Points of a level trellis wire (1.5 mm radius, 1 mm noise) from ``start`` along ``yaw_rad``."""
    t = np.arange(0.0, length_m, step_m)
    axis = np.array([np.cos(yaw_rad), np.sin(yaw_rad), 0.0])
    ring = rng.normal(0.0, 1.0, (len(t), 3))
    ring -= np.outer(ring @ axis, axis)
    ring *= 0.0015 / np.linalg.norm(ring, axis=1, keepdims=True)
    return np.asarray(start) + np.outer(t, axis) + ring + rng.normal(0.0, 0.001, (len(t), 3))


@pytest.mark.parametrize("yaw_deg", [0.0, 33.0, 121.0])
def test_trellis_wires_are_not_tree_but_wood_through_them_is(yaw_deg):
    rng = np.random.default_rng(int(yaw_deg))
    yaw = np.radians(yaw_deg)
    across = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    trunk = _cylinder(rng, [0, 0, 0.0], [0, 0, 2.4], 0.04, 30000)
    # a lateral crossing the middle wire from below to above, one level along the row 5 cm beside the
    # lowest (thick wood: its surface spreads over the cells a wire falls into), and a thin shoot
    # trained along the top wire 2 cm above it (in the wire's cells, as thin as a wire)
    along = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    laterals = np.concatenate([
        _cylinder(rng, [0, 0, 1.2], 0.6 * along + [0, 0, 2.0], 0.012, 6000),
        _cylinder(rng, [0, 0, 1.0], -0.9 * along + 0.05 * across + [0, 0, 1.0], 0.015, 6000),
        _cylinder(rng, 0.3 * along + 0.07 * across + [0, 0, 2.22], 0.6 * along + 0.07 * across + [0, 0, 2.22], 0.002, 600),
    ])
    start = -1.6 * along
    wires = np.concatenate([_wire(rng, start + 0.07 * across + [0, 0, z], yaw, 3.2) for z in (0.9, 1.6, 2.2)])
    pts = np.concatenate([trunk, laterals, wires]) + [5.0, 5.0, 0.0]
    is_wire = np.r_[np.zeros(len(trunk) + len(laterals), bool), np.ones(len(wires), bool)]
    # the wire stage alone: a sparse line would also fall to the outlier stage beside dense bark
    config = SegmentConfig(ground=GroundMethod.NONE, outlier_neighbors=0)
    result = segment_tree(pts, np.zeros(3), config, seed=0)
    assert result.tree_mask[is_wire].mean() < 0.05  # within 2 cm of wood a wire's neighbourhood is no thin line
    assert result.tree_mask[~is_wire].mean() > 0.995
    assert result.removed["wires"] == int((~result.tree_mask).sum())
    without = segment_tree(pts, np.zeros(3), dataclasses.replace(config, wires=False), seed=0)
    assert without.tree_mask.all()


def test_the_wires_of_a_file_shorter_than_a_stretch_are_found():
    # a narrow tree's file: 1.4 m along the row, its wires hit in stretches (a quarter of each missed);
    # no run can cover 60 % of a 2 m stretch, so the stretch is the file's length
    rng = np.random.default_rng(3)
    trunk = _cylinder(rng, [0, 0, 0.0], [0, 0, 2.4], 0.04, 30000)
    lateral = _cylinder(rng, [0, 0, 1.2], [0.5, 0, 1.9], 0.012, 6000)
    wires = np.concatenate([_wire(rng, [-0.7, 0.07, z], 0.0, 1.4) for z in (0.9, 1.6, 2.2)])
    wires = wires[(np.floor((wires[:, 0] + 0.7) / 0.1) % 4) != 1]
    pts = np.concatenate([trunk, lateral, wires]) + [5.0, 5.0, 0.0]
    is_wire = np.r_[np.zeros(len(trunk) + len(lateral), bool), np.ones(len(wires), bool)]
    result = segment_tree(pts, np.zeros(3), SegmentConfig(ground=GroundMethod.NONE, outlier_neighbors=0), seed=0)
    assert result.tree_mask[is_wire].mean() < 0.05
    assert result.tree_mask[~is_wire].mean() > 0.995


def test_the_wire_stretch_shrinks_to_the_cloud_down_to_half_its_length():
    x = np.array([1.0, 0.0])
    line = lambda length: np.column_stack([np.linspace(0, length, 50), np.zeros(50), np.zeros(50)])
    assert wire_window(line(5.0), x, 2.0) == 2.0
    assert wire_window(line(1.6), x, 2.0) == pytest.approx(1.6)
    assert wire_window(line(0.4), x, 2.0) == 1.0


def test_a_cloud_without_wires_loses_nothing_to_the_wire_stage(make_small_pair):
    pair = make_small_pair(2)
    pts = pair.before_world - pair.before_world.min(axis=0)
    result = segment_tree(pts, np.zeros(3), SegmentConfig(), seed=0)
    assert result.removed["wires"] == 0
