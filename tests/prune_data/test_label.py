import dataclasses
import json

import laspy
import numpy as np
import pytest

from prune_data.change import ChangeConfig, ChangeMethod
from prune_data.config import config_from_dict, config_to_dict, load_config
from prune_data.errors import InputError, NotOwnedError, OutputExistsError, RegistrationError
from prune_data.label import LabelConfig, default_output, label_files, label_pair, sidecar_path
from prune_data.synth.pairs import load_truth
from tests.conftest import cloud_of, f1_removed


def test_label_pair_beats_the_radius_rule(make_small_pair):
    pair = make_small_pair(0)
    before, after = cloud_of(pair.before_world), cloud_of(pair.after_world)
    region = label_pair(before, after, LabelConfig())
    radius = label_pair(before, after, LabelConfig(change=ChangeConfig(method=ChangeMethod.RADIUS)))
    f1_region = f1_removed(region.labels, pair.labels_before)
    f1_radius = f1_removed(radius.labels, pair.labels_before)
    assert f1_region > f1_radius
    assert f1_region > 0.9
    assert region.registration_ok
    np.testing.assert_allclose(region.T_before_after, pair.T_before_after, atol=5e-3)
    assert set(np.unique(region.labels)) <= {0, 1, 255}


def test_georeferenced_pair(make_small_pair):
    pair = make_small_pair(1, origin_world=(431234.0, 612345.0, 12.0))
    result = label_pair(cloud_of(pair.before_world), cloud_of(pair.after_world), LabelConfig())
    assert f1_removed(result.labels, pair.labels_before) > 0.9
    # T_before_after is in the files' (georeferenced) frame
    c = pair.before_world.mean(axis=0)
    T, T_true = result.T_before_after, pair.T_before_after
    assert np.linalg.norm((T[:3, :3] @ c + T[:3, 3]) - (T_true[:3, :3] @ c + T_true[:3, 3])) < 0.005


def test_label_files_writes_laz_and_sidecar(pair_files):
    paths = pair_files(2)
    result, out = label_files(paths["before"], paths["after"], None, LabelConfig())
    assert out == default_output(paths["before"]) == paths["before"].with_name("before.labels.laz")
    las = laspy.read(out)
    src = laspy.read(paths["before"])
    np.testing.assert_array_equal(las.prune_label, result.labels)
    np.testing.assert_allclose(las.xyz, src.xyz)
    np.testing.assert_allclose(las.header.offsets, src.header.offsets)
    np.testing.assert_allclose(las.header.scales, src.header.scales)
    assert las.change_distance.max() <= 1.0
    side = json.loads(sidecar_path(out).read_text())
    assert np.asarray(side["T_before_after"]).shape == (4, 4)
    assert side["registration"]["ok"] and side["registration"]["fitness"] > 0.9
    assert side["counts"]["removed"] == int((result.labels == 1).sum())
    assert side["inputs"]["before"]["sha256"] and "total" in side["timings_s"]
    assert load_config(LabelConfig, sidecar_path(out)) == LabelConfig()
    truth, _ = load_truth(paths["truth"])
    assert f1_removed(las.prune_label, truth) > 0.9


def test_existing_output_is_kept_without_overwrite(pair_files):
    paths = pair_files(3)
    out = paths["before"].parent / "o.laz"
    out.write_bytes(b"precious")
    # a file of the user's is never replaced, and the error does not suggest --overwrite for it
    for overwrite in (False, True):
        with pytest.raises(NotOwnedError, match="not a labelled cloud this toolchain wrote; choose another output"):
            label_files(paths["before"], paths["after"], out, LabelConfig(), overwrite=overwrite)
    assert out.read_bytes() == b"precious"
    mine = paths["before"].parent / "mine.laz"
    label_files(paths["before"], paths["after"], mine, LabelConfig())
    with pytest.raises(OutputExistsError):
        label_files(paths["before"], paths["after"], mine, LabelConfig())
    label_files(paths["before"], paths["after"], mine, LabelConfig(), overwrite=True)
    assert laspy.read(mine).header.point_count > 0


def test_poor_alignment_stops_unless_forced(pair_files, tmp_path):
    a = pair_files(0, name="a")
    b = pair_files(6, name="b")  # a different tree as "after"
    out = tmp_path / "wrong.laz"
    with pytest.raises(RegistrationError, match="poor"):
        label_files(a["before"], b["after"], out, LabelConfig())
    assert not out.exists() and not sidecar_path(out).exists()
    result, _ = label_files(a["before"], b["after"], out, LabelConfig(force=True))
    assert not result.registration_ok
    assert json.loads(sidecar_path(out).read_text())["registration"]["problems"]


def test_non_overlapping_scans(pair_files, tmp_path):
    from prune_data.io import read_cloud, write_points

    paths = pair_files(0)
    far = tmp_path / "far.laz"
    write_points(far, read_cloud(paths["after"]).points_world + [20.0, 0, 0])
    with pytest.raises(RegistrationError, match="do not overlap"):
        label_files(paths["before"], far, tmp_path / "x.laz", LabelConfig())
    assert not (tmp_path / "x.laz").exists()


def test_segmentation_that_leaves_nothing(pair_files, tmp_path):
    from dataclasses import replace

    paths = pair_files(0)
    cfg = LabelConfig()
    cfg = replace(cfg, segment=replace(cfg.segment, crop_min_world=(50.0, 50, 50), crop_max_world=(51.0, 51, 51)))
    with pytest.raises(InputError, match="segmentation left 0 tree points"):
        label_files(paths["before"], paths["after"], tmp_path / "x.laz", cfg)


def test_transform_moves_both_scans(pair_files, tmp_path):
    paths = pair_files(4)
    T = np.eye(4)
    T[:3, 3] = [10.0, -5.0, 1.0]
    (tmp_path / "T.json").write_text(json.dumps(T.tolist()))
    plain, out1 = label_files(paths["before"], paths["after"], tmp_path / "p.laz", LabelConfig())
    moved, out2 = label_files(paths["before"], paths["after"], tmp_path / "m.laz", LabelConfig(), transform=tmp_path / "T.json")
    np.testing.assert_allclose(laspy.read(out2).xyz, laspy.read(out1).xyz + T[:3, 3], atol=2e-4)
    assert (moved.labels == plain.labels).mean() > 0.995


def test_config_round_trip_and_errors():
    cfg = LabelConfig(change=ChangeConfig(method=ChangeMethod.RADIUS, radius_m=0.03), seed=4)
    assert config_from_dict(LabelConfig, json.loads(json.dumps(config_to_dict(cfg)))) == cfg
    from prune_data.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown key.*radius_mm.*valid keys"):
        config_from_dict(LabelConfig, {"change": {"radius_mm": 3}})


def test_labels_are_reproducible(make_small_pair):
    pair = make_small_pair(5)
    a = label_pair(cloud_of(pair.before_world), cloud_of(pair.after_world), LabelConfig())
    b = label_pair(cloud_of(pair.before_world), cloud_of(pair.after_world), LabelConfig())
    np.testing.assert_array_equal(a.labels, b.labels)


def test_a_wire_stretch_the_after_scan_missed_is_not_removed_wood(make_small_pair):
    """A trellis wire is hit in stretches; one the after scan missed once read as removed wood."""
    from tests.prune_data.test_segment import _wire

    pair = make_small_pair(0, pole_distance_m=1.5)
    rng = np.random.default_rng(5)
    tree = pair.before_world[pair.labels_before != 255]
    centre = np.r_[np.median(tree[:, :2], axis=0), np.percentile(tree[:, 2], 60)]
    yaw = 0.4
    along = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    wire_b = _wire(rng, centre - 1.5 * along, yaw, 3.0)
    wire_a = _wire(rng, centre - 1.5 * along, yaw, 3.0)
    t_a = (wire_a - centre) @ along
    wire_a = wire_a[(t_a < 0.2) | (t_a > 0.6)]  # 40 cm the after scan did not hit
    T_after_before = np.linalg.inv(pair.T_before_after)
    wire_a = wire_a @ T_after_before[:3, :3].T + T_after_before[:3, 3]
    before = cloud_of(np.concatenate([pair.before_world, wire_b]))
    after = cloud_of(np.concatenate([pair.after_world, wire_a]))
    on_wire = np.r_[np.zeros(len(pair.before_world), bool), np.ones(len(wire_b), bool)]
    for wires, removed_on_wire in ((False, True), (True, False)):
        config = LabelConfig(segment=dataclasses.replace(LabelConfig().segment, wires=wires))
        result = label_pair(before, after, config)
        assert (result.labels[on_wire] == 1).any() == removed_on_wire
    # and, wires removed, the tree is labelled as well as ever
    assert f1_removed(result.labels[~on_wire], pair.labels_before) > 0.9


def _give_rays(after_path, positions_m, source_id=1):
    """Mark every point of the after file as measured from scan position ``source_id`` - 1 and write its sidecar."""
    from prune_data.io import write_scanners

    las = laspy.read(after_path)
    las.point_source_id = np.full(len(las.points), source_id, dtype=np.uint16)
    las.write(after_path)
    write_scanners(after_path.with_name(after_path.stem + ".scanners.json"), positions_m)


def test_the_after_scans_positions_reach_change_detection(pair_files):
    paths = pair_files(5)
    plain, out = label_files(paths["before"], paths["after"], None, LabelConfig())
    assert plain.rays_positions == 0
    after = laspy.read(paths["after"])
    centre = np.asarray(after.xyz).mean(axis=0)
    _give_rays(paths["after"], [centre + [0.0, -4.0, 0.0]])
    result, out = label_files(paths["before"], paths["after"], None, LabelConfig(), overwrite=True)
    assert result.rays_positions == 1
    assert json.loads(sidecar_path(out).read_text())["change"]["after_scan_positions"] == 1
    off, _ = label_files(paths["before"], paths["after"], None,
                         LabelConfig(change=ChangeConfig(rays=False)), overwrite=True)
    np.testing.assert_array_equal(off.labels, plain.labels)
