import numpy as np
import pytest
from scipy.spatial import cKDTree

from prune_data.errors import InputError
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
    with pytest.raises(InputError, match="too few"):
        reconstruct(np.zeros((5, 3)))


def test_bad_config():
    from prune_data.errors import ConfigError

    with pytest.raises(ConfigError):
        ReconstructConfig(step_m=0)
