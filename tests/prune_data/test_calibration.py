"""Architecture statistics: known answers on hand-built skeletons."""

import numpy as np
import pytest

from prune_data.synth.calibration import summarise, tree_statistics
from prune_data.treegraph import Skeleton


def _tree(droop_m: float) -> Skeleton:
    # a 1.5 m leader up z (2 cm thick), two 0.4 m laterals (1 cm thick) along x from z 0.5 and 0.75;
    # the upper one's outer half drops by ``droop_m``
    xyz = [[0, 0, 0], [0, 0, 0.25], [0, 0, 0.5], [0, 0, 0.75], [0, 0, 1.5],
           [0.2, 0, 0.5], [0.4, 0, 0.5], [0.2, 0, 0.75], [0.4, 0, 0.75 - droop_m]]
    parent = [-1, 0, 1, 2, 3, 2, 5, 3, 7]
    radius = [0.02] * 5 + [0.005] * 4
    return Skeleton(np.array(xyz, float), np.array(parent), np.array(radius))


def test_counts_angles_and_density():
    stats = tree_statistics(_tree(0.0))
    assert stats["laterals_per_m"] == pytest.approx(2 / 1.5)
    assert stats["lateral_base_diameter_m"] == pytest.approx([0.01, 0.01])
    # laterals leave the vertical leader at a right angle
    assert stats["branching_angle_deg"] == pytest.approx([90.0, 90.0], abs=1e-6)
    assert stats["tips_per_m"] == pytest.approx(3 / 2.3)
    assert stats["touching_share"] == 0.0


def test_a_lateral_drooping_onto_another_touches_it():
    # the upper lateral's tip drops to 2 mm above the lower one's surface
    skel = _tree(0.238)
    assert tree_statistics(skel)["touching_share"] == pytest.approx(1.0)


def test_summary_pools_lists_and_takes_medians():
    out = summarise([tree_statistics(_tree(0.0)), tree_statistics(_tree(0.238))])
    assert out["laterals_per_m"] == pytest.approx(2 / 1.5)
    assert out["lateral_base_diameter_m"]["median"] == pytest.approx(0.01)
    assert out["touching_share"] == pytest.approx(0.5)
