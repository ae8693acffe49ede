import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from prune_data.errors import ConfigError, RegistrationError
from prune_data.register import RegisterConfig, register
from prune_data.segment import SegmentConfig, segment_tree


def _tree_points(pair):
    b, a = pair.before_world, pair.after_world
    origin = np.floor(b.min(axis=0))
    out = []
    for pts in (b - origin, a - origin):
        out.append(pts[segment_tree(pts, origin, SegmentConfig(), seed=0).tree_mask])
    return out, origin


def _errors(T, T_true, at):
    rot = np.degrees(Rotation.from_matrix(T[:3, :3] @ T_true[:3, :3].T).magnitude())
    trans = np.linalg.norm((T[:3, :3] @ at + T[:3, 3]) - (T_true[:3, :3] @ at + T_true[:3, 3]))
    return rot, trans


@pytest.mark.parametrize("seed,engine", [(0, "open3d"), (3, "open3d"), (0, "small_gicp"), (3, "small_gicp")])
def test_recovers_rescan_misalignment(make_small_pair, seed, engine):
    pair = make_small_pair(seed)
    (before, after), origin = _tree_points(pair)
    result = register(before, after, RegisterConfig(icp=engine), seed=0)
    T_true = pair.T_before_after.copy()
    T_true[:3, 3] += T_true[:3, :3] @ origin - origin  # into the local frame
    rot, trans = _errors(result.T_before_after, T_true, before.mean(axis=0))
    assert rot < 0.5 and trans < 0.005
    assert result.fitness > 0.9 and result.rmse_m < 0.01
    assert not result.problems(RegisterConfig())


def test_is_deterministic_under_load(make_small_pair):
    """The labels are fixed by the config: the same registration with another process loading the
    cores (Open3D's own RANSAC shared its generator between threads and changed with their
    schedule), and the feature candidate the same pose for a seed."""
    import subprocess
    import sys

    from prune_data.register import _feature_candidate, _pcd

    (before, after), _ = _tree_points(make_small_pair(2))
    quiet = register(before, after, RegisterConfig(), seed=0)
    load = subprocess.Popen([sys.executable, "-c", "import numpy as np\nwhile True: np.linalg.svd(np.ones((300, 300)))"])
    try:
        loaded = [register(before, after, RegisterConfig(), seed=0) for _ in range(2)]
        src, tgt = _pcd(after, RegisterConfig().coarse_voxel_m), _pcd(before, RegisterConfig().coarse_voxel_m)
        poses = [_feature_candidate(src, tgt, RegisterConfig(), seed=0) for _ in range(3)]
    finally:
        load.kill()
        load.wait()
    for r in loaded:
        np.testing.assert_allclose(r.T_before_after, quiet.T_before_after, rtol=0, atol=1e-9)
        assert r.chosen == quiet.chosen
    assert poses[0] is not None
    for T in poses[1:]:
        np.testing.assert_array_equal(T, poses[0])


def test_non_overlapping_scans_are_refused(make_small_pair):
    (before, after), _ = _tree_points(make_small_pair(0))
    with pytest.raises(RegistrationError, match="do not overlap"):
        register(before, after + [5.0, 0.0, 0.0], RegisterConfig(), seed=0)


def test_different_trees_fail_the_quality_gate(make_small_pair):
    (before, _), _ = _tree_points(make_small_pair(0))
    (_, other), _ = _tree_points(make_small_pair(5))
    result = register(before, other, RegisterConfig(), seed=0)
    assert result.problems(RegisterConfig())


def test_an_unknown_icp_engine_lists_the_valid_ones():
    with pytest.raises(ConfigError, match="open3d, small_gicp"):
        RegisterConfig(icp="gicp")
