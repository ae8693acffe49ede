import numpy as np
import pytest

from prune_eval.collision import CollisionChecker, World

from prune_eval.plan.rrtc import RRTCConfig, plan_rrtc
from prune_eval.plan.smooth import time_parameterize
from prune_eval.poses import BasePoseConfig, base_poses, facing_theta, pose_generating
from prune_eval.robot import Q_READY_RAD, QDD_MAX_RAD_S2, load_robot
from prune_eval.scene import Obstacle, Scene
from prune_eval.servo import ExecStatus, ServoConfig, cut_in_jaw, execute, pbs_velocity, pose_error

from .conftest import approach_configuration

# a trunk, a branch towards the robot with the cut on it, and a branch to the side
CAPS = np.array([[0, 0, 0, 0, 0, 0.8, 0.05, 0.04], [0, 0, 0.8, 0, 0, 1.6, 0.04, 0.02],
                 [0, 0, 0.8, 0, -0.4, 0.9, 0.015, 0.008], [0, 0, 1.1, 0.4, 0, 1.3, 0.015, 0.008]])
CUT = np.array([0.0, -0.2, 0.85])
NORMAL = np.array([0.0, -0.4, 0.1]) / np.linalg.norm([0.0, -0.4, 0.1])


@pytest.fixture(scope="module")
def setup():
    world = World(CAPS)
    lo, hi = world.aabb_m
    # the robot 0.35 m off the crown, where the failures below were laid out
    T_world_base = base_poses(lo, hi, BasePoseConfig(shoulder_fractions=(0.5,), standoff_m=0.35))[0]
    theta = facing_theta(CUT, NORMAL, T_world_base[:3, 3])
    T_a = pose_generating(CUT, NORMAL, 0.12, [theta])[0]
    T_c = pose_generating(CUT, NORMAL, 0.01, [theta])[0]
    checker = CollisionChecker(world, T_world_base)
    q_a = approach_configuration(checker, T_a)
    target = set(np.flatnonzero(world.cut_branch(CUT)).tolist())
    return world, T_world_base, checker, q_a, T_a, T_c, target


def test_plan_and_execute_one_cut_end_to_end(setup):
    world, T_world_base, checker, q_a, _, T_c, target = setup
    robot = load_robot()
    plan = plan_rrtc(checker, Q_READY_RAD, q_a[None], config=RRTCConfig(seed=0))
    assert plan.solved
    traj = time_parameterize(plan.path_rad, robot.qd_max_rad_s, QDD_MAX_RAD_S2, speed_fraction=0.5)
    with Scene(world, T_world_base) as scene:
        res = execute(scene, traj, T_c, CUT, target_capsules=target)
    assert res.status is ExecStatus.SUCCESS, res.contact
    assert res.cut_in_jaw and res.final_position_error_m < 0.002
    assert 0 < res.approach_start < len(res.t_s)
    assert 0 < res.converge_time_s < ServoConfig().timeout_s
    assert (np.abs(res.qd_rad_s) <= robot.qd_max_rad_s + 1e-9).all()


def test_contact_with_the_target_is_allowed_only_near_the_cut(setup):
    _, T_world_base, _, q_a, _, T_c, _ = setup
    thick = CAPS.copy()
    thick[2, 6:] = 0.02  # a branch wider than the 3 cm jaw: the blade and anvil touch it
    world = World(thick)
    target = set(np.flatnonzero(world.cut_branch(CUT)).tolist())
    with Scene(world, T_world_base) as scene:
        allowed = execute(scene, None, T_c, CUT, q_start=q_a, target_capsules=target)
        assert allowed.status is ExecStatus.SUCCESS, allowed.contact
        scene.set_q(allowed.q_rad[-1])
        assert any(c.frame == "pruner" and c.index in target for c in scene.contacts())
        refused = execute(scene, None, T_c, CUT, q_start=q_a, target_capsules=set())
        assert refused.status is ExecStatus.COLLISION
        assert refused.contact.obstacle is Obstacle.TREE and refused.contact.frame == "pruner"
        far = execute(scene, None, T_c, CUT, q_start=q_a, target_capsules=target,
                      config=ServoConfig(allowed_radius_m=0.001))
        assert far.status is ExecStatus.COLLISION


def test_failures_are_classified(setup):
    world, T_world_base, _, q_a, _, T_c, target = setup
    robot = load_robot()
    with Scene(world, T_world_base) as scene:
        slow = execute(scene, None, T_c, CUT, q_start=q_a, target_capsules=target,
                       config=ServoConfig(timeout_s=0.05))
        assert slow.status is ExecStatus.NOT_CONVERGED
        fast = execute(scene, None, T_c, CUT, q_start=q_a, target_capsules=target,
                       config=ServoConfig(k_t=400.0, k_r=400.0, max_speed_m_s=50.0, max_angular_rad_s=100.0))
        assert fast.status is ExecStatus.VELOCITY_LIMIT
        q_edge = q_a.copy()
        q_edge[0] = robot.q_upper_rad[0] + 0.01
        assert execute(scene, None, T_c, CUT, q_start=q_edge).status is ExecStatus.JOINT_LIMIT


def test_pbs_law_and_jaw_test():
    robot = load_robot()
    T = robot.tcp_pose(Q_READY_RAD)[0]
    target = T.copy()
    target[:3, 3] += [0.05, 0, 0]
    e = pose_error(T, target)
    np.testing.assert_allclose(e, [0.05, 0, 0, 0, 0, 0], atol=1e-12)
    J = robot.jacobian(Q_READY_RAD)[0]
    qd = pbs_velocity(J, e, ServoConfig(k_t=1.0, max_speed_m_s=1.0))
    np.testing.assert_allclose(J @ qd, [0.05, 0, 0, 0, 0, 0], atol=1e-4)
    capped = pbs_velocity(J, e * 100, ServoConfig(max_speed_m_s=0.1))
    assert np.linalg.norm((J @ capped)[:3]) == pytest.approx(0.1, rel=5e-3)
    assert cut_in_jaw(T, T[:3, 3])
    assert not cut_in_jaw(T, T[:3, 3] + 0.03 * T[:3, 1])


def test_a_twig_between_two_samples_is_a_collision():
    """A 4 mm twig that the TCP passes through between two samples of the moving stage, touching
    neither: the swept motion is checked, so it is a collision, not a success."""
    from prune_eval.plan.smooth import Trajectory

    robot = load_robot()
    T_world_base = np.eye(4)
    q0 = Q_READY_RAD.copy()
    q1 = q0 + np.array([0.4, 0, 0, 0, 0, 0, 0])  # one joint: the TCP sweeps sideways about 12 cm
    p0, pm, p1 = (robot.tcp_pose(q, T_world_base)[0][:3, 3] for q in (q0, (q0 + q1) / 2, q1))
    assert np.linalg.norm(p1 - p0) > 0.1
    twig = np.array([[*(pm - [0, 0, 0.01]), *(pm + [0, 0, 0.01]), 0.002, 0.002]])  # 2 cm of twig, at mid-sweep
    traj = Trajectory(np.array([0.0, 0.02]), np.array([q0, q1]), np.zeros((2, 7)))
    with Scene(World(twig, ground_z_m=-1.0), T_world_base) as scene:
        for q in (q0, q1):
            scene.set_q(q)
            assert not scene.contacts()  # neither sample touches it
        res = execute(scene, traj, None, None)
    assert res.status is ExecStatus.COLLISION and res.contact is not None
    assert 0.0 < res.t_s[-1] < 0.02  # the robot is shown where it hit, between the samples
