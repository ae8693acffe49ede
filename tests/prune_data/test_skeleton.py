import numpy as np
import pytest
from scipy.spatial import cKDTree

from prune_data.errors import ReconstructionError
from prune_data.skeleton import ReconstructConfig, cylinder_distance, reconstruct
from prune_data.synth.mesh import sample_surface, skeleton_mesh
from prune_data.synth.tree import VARIETIES, make_tree


def _surface_points(skel, rng, n=60000):
    """Points on the tree's cylinder mesh, area-weighted, with 1 mm noise."""
    pts, _ = sample_surface(skeleton_mesh(skel), n, rng)
    return pts + rng.normal(0, 0.001, (n, 3))


def test_reconstruction_follows_a_true_tree():
    rng = np.random.default_rng(1)
    truth = make_tree(rng, "spindle", VARIETIES["elshof"])
    pts = _surface_points(truth, rng)
    result = reconstruct(pts)
    skel = result.skeleton
    assert result.dropped_points == 0
    near, _ = cKDTree(skel.xyz_m).query(truth.xyz_m)
    assert (near < 0.03).mean() > 0.85
    assert np.median(np.abs(cylinder_distance(skel, pts))) < 0.005
    assert abs(skel.radius_m[1] - truth.radius_m[0]) / truth.radius_m[0] < 0.3
    assert len(result.leftover_points) < 0.05 * len(pts)


def test_too_few_points():
    with pytest.raises(ReconstructionError, match="too few"):
        reconstruct(np.zeros((5, 3)))


def test_bad_config():
    from prune_data.errors import ConfigError

    with pytest.raises(ConfigError):
        ReconstructConfig(step_m=0)


def test_a_disconnected_cloud_keeps_the_largest_part_and_says_so(tmp_path):
    from typer.testing import CliRunner

    from prune_data.cli import app

    rng = np.random.default_rng(2)
    pts = _surface_points(make_tree(rng, "spindle", VARIETIES["elshof"]), rng, n=30000)
    blob = rng.normal(0, 0.02, (500, 3)) + pts.mean(axis=0) + [3.0, 0.0, 0.0]
    result = reconstruct(np.vstack([pts, blob]))
    assert result.dropped_points == len(blob)
    assert np.abs(result.skeleton.xyz_m[:, 0] - pts[:, 0].mean()).max() < 1.5
    path = tmp_path / "two.xyz"
    np.savetxt(path, np.vstack([pts, blob]), fmt="%.4f")
    r = CliRunner().invoke(app, ["model", str(path), "-o", str(tmp_path / "m")])
    assert r.exit_code == 0, r.output
    assert "500 points lay apart from the tree" in r.output
