"""Soft obstacles: which capsules are soft, and the force configurations push them with."""

import numpy as np

from prune_data.treegraph import Skeleton
from prune_eval.collision import CollisionChecker, World
from prune_eval.contact import ContactConfig
from prune_eval.robot import Q_READY_RAD, load_robot
from prune_eval.soft import SoftObstacles


def _twig_through_the_hand(radius_m: float) -> World:
    """A trunk 0.4 m beside the ready pose's TCP and a side branch from it through the TCP."""
    tcp = load_robot().tcp_pose(Q_READY_RAD)[0][:3, 3]
    junction = tcp + [0.0, 0.4, 0.0]
    xyz = np.array([junction - [0, 0, 1.0], junction, junction + [0, 0, 0.5], tcp + [0, 0.1, 0], tcp - [0, 0.1, 0]])
    skel = Skeleton(xyz, np.array([-1, 0, 1, 1, 3]), np.array([0.03, 0.03, 0.02, radius_m, radius_m]))
    return World.from_skeleton(skel, ground_z_m=float(xyz[0, 2]))


def test_thin_pliable_wood_is_soft_and_pushing_it_costs_force():
    world = _twig_through_the_hand(0.003)
    soft = SoftObstacles(world, np.eye(4), ContactConfig(), soft_diameter_m=0.012)
    assert soft.mask.tolist() == [False, False, True, True]  # the trunk and leader stay hard
    q_away = Q_READY_RAD + [1.2, 0, 0, 0, 0, 0, 0]
    force = soft.push_force_n(np.vstack([Q_READY_RAD, q_away]))
    assert force[0] > 0 and force[1] == 0
    # the planner's checker, blind to the soft twig, finds the ready pose free; the whole world does not
    full = CollisionChecker(world, np.eye(4))
    assert not full.valid(Q_READY_RAD[None])[0] and full.ignoring(soft.mask).valid(Q_READY_RAD[None])[0]
    factor = soft.cost_factor(np.array([0.0, 10.0, 25.0]))
    assert factor[0] == 1.0 and factor[1] == 1.5 and np.isinf(factor[2])
    # a stiffer wood pushes back harder by the same factor
    stiff = SoftObstacles(world, np.eye(4), ContactConfig(youngs_modulus_pa=5e9), soft_diameter_m=0.012)
    np.testing.assert_allclose(stiff.push_force_n(Q_READY_RAD[None])[0], 2 * force[0])


def test_thick_wood_is_never_soft():
    world = _twig_through_the_hand(0.008)  # 16 mm: pliable, but over the 12 mm of a soft shoot
    assert not SoftObstacles(world, np.eye(4), ContactConfig(), soft_diameter_m=0.012).mask.any()


def test_ignoring_composes():
    world = _twig_through_the_hand(0.003)
    checker = CollisionChecker(world, np.eye(4))
    a = np.array([False, False, True, False])
    b = np.array([False, False, False, True])
    both = checker.ignoring(a).ignoring(b)
    assert (both.kernel["caps"][2:, 6:] < 0).all() and (both.kernel["caps"][:2, 6:] > 0).all()
