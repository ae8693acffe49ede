import numpy as np
import pytest

from prune_eval.errors import PruneEvalError
from prune_eval.poses import BasePoseConfig, base_poses, circle_axes, facing_theta, pose_generating
from prune_eval.robot import SHOULDER_HEIGHT_M

THETAS = np.linspace(-np.pi, np.pi, 12, endpoint=False)


@pytest.mark.parametrize("v_c", [[0.3, -0.5, 0.8], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -2.0], [1e-13, 0, 1]])
def test_poses_are_rotations_pointing_at_the_cut(v_c):
    t_c = np.array([0.2, 0.4, 1.1])
    T = pose_generating(t_c, np.array(v_c), 0.15, THETAS)
    assert T.shape == (12, 4, 4)
    R = T[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.tile(np.eye(3), (12, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # the approach axis z reaches the cut after the radius; x is the cut normal
    np.testing.assert_allclose(T[:, :3, 3] + 0.15 * R[:, :, 2], np.tile(t_c, (12, 1)), atol=1e-12)
    v = np.array(v_c) / np.linalg.norm(v_c)
    np.testing.assert_allclose(R[:, :, 0], np.tile(v, (12, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(T[:, :3, 3] - t_c, axis=1), 0.15, atol=1e-12)
    # different angles give different positions on the circle
    assert len(np.unique(np.round(T[:, :3, 3], 9), axis=0)) == 12


def test_circle_axes_follow_the_paper():
    v = np.array([0.3, -0.5, 0.8])
    v1, v2 = circle_axes(v)
    np.testing.assert_allclose(v1, np.array([-0.5, -0.3, 0]) / np.linalg.norm([-0.5, -0.3, 0]))
    p2 = np.array([0.3 * 0.8, -0.5 * 0.8, -0.09 - 0.25])
    np.testing.assert_allclose(v2, p2 / np.linalg.norm(p2))
    assert abs(v1 @ v2) < 1e-12 and abs(v1 @ v) < 1e-12 and abs(v2 @ v) < 1e-12


def test_facing_theta_points_at_the_base():
    t_c, v_c = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.2])
    base = np.array([0.0, -1.0, 0.4])
    theta = facing_theta(t_c, v_c, base)
    best = pose_generating(t_c, v_c, 0.1, [theta])[0, :3, 3]
    others = pose_generating(t_c, v_c, 0.1, THETAS)[:, :3, 3]
    assert np.linalg.norm(best - base) <= np.linalg.norm(others - base, axis=1).min() + 1e-12


def test_bad_cuts_are_refused():
    with pytest.raises(PruneEvalError, match="normal"):
        pose_generating(np.zeros(3), np.zeros(3), 0.1, THETAS)
    with pytest.raises(PruneEvalError, match="position"):
        pose_generating(np.array([np.nan, 0, 0]), np.ones(3), 0.1, THETAS)
    with pytest.raises(PruneEvalError, match="radius"):
        pose_generating(np.zeros(3), np.ones(3), 0.0, THETAS)


def test_eight_base_poses_face_the_tree_from_both_aisles():
    lo, hi = np.array([-0.5, -0.3, 0.0]), np.array([1.5, 0.4, 3.0])
    T = base_poses(lo, hi)
    assert T.shape == (8, 4, 4)
    np.testing.assert_allclose(T[:4, 1, 3], lo[1] - BasePoseConfig().standoff_m)
    np.testing.assert_allclose(T[4:, 1, 3], hi[1] + BasePoseConfig().standoff_m)
    # the middle of each half of the crown, along the row and in height
    np.testing.assert_allclose(T[:4, 0, 3], [0.0, 0.0, 1.0, 1.0])
    np.testing.assert_allclose(T[:4, 2, 3] + SHOULDER_HEIGHT_M, [0.75, 2.25, 0.75, 2.25])
    np.testing.assert_allclose(T[:4, :3, 0], np.tile([0, 1, 0], (4, 1)), atol=1e-12)  # base x looks at the row
    np.testing.assert_allclose(T[4:, :3, 0], np.tile([0, -1, 0], (4, 1)), atol=1e-12)
    assert np.allclose([np.linalg.det(t[:3, :3]) for t in T], 1.0)


def test_base_never_goes_below_the_ground_and_can_face_x():
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([0.5, 1.0, 1.0])
    T = base_poses(lo, hi, BasePoseConfig(standoff_m=0.5, shoulder_fractions=(0.1, 0.9), sides=(-1,)))
    assert T.shape == (4, 4, 4)
    assert (T[:, 2, 3] >= 0).all() and T[0, 2, 3] == 0
    np.testing.assert_allclose(T[:, 0, 3], -0.5)
    with pytest.raises(PruneEvalError, match="sides"):
        base_poses(lo, hi, BasePoseConfig(sides=(0,)))
    with pytest.raises(PruneEvalError, match="row_axis"):
        base_poses(lo, hi, BasePoseConfig(row_axis="z"))
    with pytest.raises(PruneEvalError, match="min < max"):
        base_poses(hi, lo)


def test_one_long_branch_does_not_push_the_bases_away():
    from prune_eval.collision import World
    from prune_eval.methods import Cut, TreeModel

    rng = np.random.default_rng(0)
    start = np.column_stack([rng.uniform(0, 1.0, 30), rng.uniform(0, 0.5, 30), rng.uniform(0.5, 2.0, 30)])
    caps = np.column_stack([start, start + [0.05, 0.0, 0.1], np.full((30, 2), 0.01)])
    long_branch = [[0.5, 0.25, 1.0, 0.5, -1.2, 1.2, 0.01, 0.01]]
    cuts = [Cut(np.array([0.5, 0.25, 1.2]), np.array([0, 0, 1.0]), 0.01),
            Cut(np.array([0.5, -1.0, 1.17]), np.array([0, -1.0, 0]), 0.01)]  # a cut on the long branch too
    tree = TreeModel("t", World(np.vstack([caps, long_branch])), cuts)
    lo, hi = tree.crown_box()
    assert lo[1] > -0.1 and tree.extent_aabb()[0][1] < -1.1  # the box is the crown's; the extent has the branch
    laid_out = BasePoseConfig(back_max_m=0.0)  # the layout, before a pose steps back from the wood
    assert tree.bases(laid_out)[0, 1, 3] == pytest.approx(lo[1] - BasePoseConfig().standoff_m)


def test_a_base_pose_steps_back_until_the_ready_pose_is_clear_of_the_wood():
    from prune_eval.collision import CollisionChecker, World
    from prune_eval.methods import Cut, TreeModel
    from prune_eval.robot import Q_READY_RAD, load_robot
    from prune_eval.spheres import load_spheres

    rng = np.random.default_rng(0)
    start = np.column_stack([rng.uniform(0, 1.0, 30), rng.uniform(0, 0.5, 30), rng.uniform(0.5, 2.0, 30)])
    caps = np.column_stack([start, start + [0.05, 0.0, 0.1], np.full((30, 2), 0.01)])
    cuts = [Cut(np.array([0.5, 0.25, 1.2]), np.array([0, 0, 1.0]), 0.01)]
    config = BasePoseConfig()
    laid_out = BasePoseConfig(back_max_m=0.0)
    crown = TreeModel("t", World(caps), cuts)
    before = crown.bases(laid_out)
    stays = np.linalg.norm(crown.bases()[:, :3, 3] - before[:, :3, 3], axis=1) == 0
    # where the ready pose is clear, the base stays; where it is not, the checker says so too
    for T, kept in zip(before, stays):
        assert CollisionChecker(World(caps), T).valid(Q_READY_RAD[None])[0] or not kept
    assert stays.any() and not stays.all()
    k = int(np.flatnonzero(stays)[0])
    # a vertical shoot through the elbow of base k's ready pose
    elbow = load_robot().fk(Q_READY_RAD, before[k])[0][4, :3, 3]
    shoot = [[*(elbow - [0, 0, 0.3]), *(elbow + [0, 0, 0.3]), 0.01, 0.01]]
    tree = TreeModel("t", World(np.vstack([caps, shoot])), cuts)
    after = tree.bases()
    np.testing.assert_allclose(tree.bases(laid_out), before)  # the shoot leaves the crown box as it was
    moved = np.linalg.norm(after[:, :3, 3] - before[:, :3, 3], axis=1)
    np.testing.assert_allclose(np.delete(after, k, axis=0), np.delete(crown.bases(), k, axis=0))
    assert moved[k] > 0
    # straight back, by whole steps, to the first pose whose ready pose is clear
    np.testing.assert_allclose(after[k, :3, 3], before[k, :3, 3] - moved[k] * before[k, :3, 0])
    assert moved[k] / config.back_step_m == pytest.approx(round(moved[k] / config.back_step_m))
    assert moved[k] <= config.back_max_m + 1e-9
    assert not CollisionChecker(tree.planning, before[k]).valid(Q_READY_RAD[None])[0]
    assert CollisionChecker(tree.planning, after[k]).valid(Q_READY_RAD[None])[0]
    spheres = load_spheres()

    def clearance_m(T):
        centres = spheres.world(load_robot().fk(Q_READY_RAD, T)[0])
        return (tree.planning.distances_m(centres) - spheres.radius_m).min()

    one_step_less = after[k].copy()
    one_step_less[:3, 3] += config.back_step_m * before[k, :3, 0]
    assert clearance_m(after[k]) >= config.ready_clearance_m > clearance_m(one_step_less)


def test_tilted_circles_lie_the_tilt_out_of_the_normal_plane():
    from prune_eval.methods import method_config
    from prune_eval.methods.pose_sampler import wider
    from prune_eval.poses import tilted_normals

    v_c = np.array([0.3, -0.5, 0.8])
    tilt = np.radians(15)
    normals = tilted_normals(v_c, tilt)
    assert normals.shape == (4, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    np.testing.assert_allclose(normals @ (v_c / np.linalg.norm(v_c)), np.cos(tilt))
    assert len({tuple(np.round(n, 9)) for n in normals}) == 4
    # a cut pose on a tilted circle still holds the cut 1 cm in front of the jaw, tilted by 15 degrees
    T = pose_generating(np.zeros(3), normals[0], 0.01, THETAS)
    np.testing.assert_allclose(np.linalg.norm(T[:, :3, 3], axis=1), 0.01)
    np.testing.assert_allclose(np.degrees(np.arccos(T[:, :3, 0] @ (v_c / np.linalg.norm(v_c)))), 15.0)
    thetas = np.linspace(-np.pi, np.pi, 16, endpoint=False)
    plus = list(wider(thetas, method_config("holistic-plus").poses, v_c))
    assert len(plus) == 6 and all(np.allclose(n, v_c) for _, _, n in plus[:2])
    assert list(wider(thetas, method_config("holistic-plus", **{"poses.tilt_deg": 0.0}).poses, v_c))[-1][1] < plus[0][1]
