"""The contact rule: branch stiffness from the skeleton, and what the robot may push."""

import numpy as np
import pytest

from prune_data.treegraph import Skeleton
from prune_eval.bending import NO_BRANCH
from prune_eval.collision import World
from prune_eval.contact import ContactConfig, ContactRule, TouchedPart
from prune_eval.errors import PruneEvalError
from prune_eval.plan.smooth import Trajectory
from prune_eval.robot import Q_READY_RAD, load_robot
from prune_eval.scene import Scene
from prune_eval.servo import ExecStatus, execute

E_PA = 2.5e9


def _lateral(radius_tip_m: float, radius_base_m: float | None = None) -> Skeleton:
    """A 1 m trunk with a straight 0.5 m lateral from its top along +x, in two edges: ``radius_base_m``
    over the first (a side branch's first edge has its own radius, ``Skeleton.edge_radii``), then
    tapering to ``radius_tip_m``."""
    rb = radius_tip_m if radius_base_m is None else radius_base_m
    xyz = np.array([[0, 0, 0], [0, 0, 1.0], [0, 0, 1.6], [0.25, 0, 1.0], [0.5, 0, 1.0]])
    return Skeleton(xyz, np.array([-1, 0, 1, 1, 3]), np.array([0.04, 0.04, 0.03, rb, radius_tip_m]))


def test_a_uniform_branch_has_the_cantilever_stiffness():
    skel = _lateral(0.005)
    world = World.from_skeleton(skel)
    b = world.bending
    lateral = [k for k in range(len(b.branch)) if b.order[b.branch[k]] == 1]
    assert len(lateral) == 2 and (b.order[b.branch[[0, 1]]] == 0).all()
    for lever in (0.1, 0.3, 0.45):
        point = np.array([lever, 0.0, 1.0])
        k_cap = lateral[0] if lever <= 0.25 else lateral[1]
        assert b.lever_m(k_cap, point, world.capsules) == pytest.approx(lever)
        inertia = np.pi * 0.005 ** 4 / 4
        expected = 3 * E_PA * inertia / lever ** 3
        assert b.stiffness_n_m(k_cap, point, world.capsules, youngs_modulus_pa=E_PA) == pytest.approx(expected, rel=1e-3)


def test_a_tapered_branch_lies_between_its_tip_and_base_cylinders():
    point = np.array([0.5, 0.0, 1.0])
    stiff = {}
    for name, skel in (("tip", _lateral(0.003)), ("taper", _lateral(0.003, 0.008)), ("base", _lateral(0.008))):
        world = World.from_skeleton(skel)
        k_cap = int(np.argmin(np.linalg.norm(world.capsules[:, :3] - point, axis=1)))
        stiff[name] = world.bending.stiffness_n_m(k_cap, point, world.capsules, youngs_modulus_pa=E_PA)
    assert stiff["tip"] < stiff["taper"] < stiff["base"]


def test_the_bending_table_follows_the_world():
    world = World.from_skeleton(_lateral(0.005))
    assert World(world.capsules).bending.branch.tolist() == [NO_BRANCH] * 4  # no structure: all rigid
    sub = world.around(np.array([0.4, 0, 1.0]), 0.05)
    assert len(sub.bending.branch) == len(sub.capsules) == 1 and sub.bending.order[sub.bending.branch[0]] == 1
    joined = world.joined(sub)
    assert joined.bending.branch.tolist() == [0, 0, 1, 1, 3]  # the second world's branches come after
    pts = world.with_points(np.zeros((2, 3)))
    assert pts.bending.branch[-2:].tolist() == [NO_BRANCH, NO_BRANCH]
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 0.0]
    moved = world.transformed(T)
    point = np.array([0.3, 0, 1.0])
    assert moved.bending.stiffness_n_m(2, point + T[:3, 3], moved.capsules, youngs_modulus_pa=E_PA) == pytest.approx(
        world.bending.stiffness_n_m(2, point, world.capsules, youngs_modulus_pa=E_PA))
    assert World.from_skeleton(_lateral(0.005)).digest == world.digest != World(world.capsules).digest
    with pytest.raises(Exception, match="bending table"):
        World(world.capsules[:3], bending=world.bending)


def _sweep_through_a_twig(radius_m: float):
    """A world whose one side branch (radius ``radius_m``, junction 35 cm away on a trunk) lies across
    the TCP's path, and a one-second trajectory that sweeps the TCP through it."""
    robot = load_robot()
    q0 = Q_READY_RAD.copy()
    q1 = q0 + np.array([0.4, 0, 0, 0, 0, 0, 0])
    p0, pm, p1 = (robot.tcp_pose(q)[0][:3, 3] for q in (q0, (q0 + q1) / 2, q1))
    across = np.cross((p1 - p0) / np.linalg.norm(p1 - p0), [0, 0, 1.0])
    across /= np.linalg.norm(across)
    junction = pm + 0.35 * across
    xyz = np.array([junction - [0, 0, 1.0], junction, junction + [0, 0, 0.6], junction - 0.2 * across,
                    pm - 0.05 * across])
    skel = Skeleton(xyz, np.array([-1, 0, 1, 1, 3]), np.array([0.04, 0.04, 0.03, radius_m, radius_m]))
    world = World.from_skeleton(skel, ground_z_m=float(xyz[0, 2]))
    n = 50
    s = np.linspace(0, 1, n)[:, None]
    traj = Trajectory(np.linspace(0, 1.0, n), q0 + s * (q1 - q0), np.tile(q1 - q0, (n, 1)))
    return world, traj


def test_the_wrench_rule_lets_the_robot_push_a_pliable_twig():
    world, traj = _sweep_through_a_twig(0.002)
    with Scene(world, np.eye(4)) as scene:
        rigid = execute(scene, traj, None, None, contact=ContactConfig(rule=ContactRule.RIGID))
        wrench = execute(scene, traj, None, None, contact=ContactConfig())
        touchy = execute(scene, traj, None, None, contact=ContactConfig(force_threshold_n=0.005))
    assert rigid.status is ExecStatus.COLLISION and rigid.contact_part is TouchedPart.PLIABLE
    assert wrench.status is ExecStatus.SUCCESS and wrench.t_s[-1] == pytest.approx(1.0)
    # the push is the robot's travel into the twig, well past the penetration of one check
    (touch,) = wrench.touches
    assert touch.part is TouchedPart.PLIABLE and touch.push_m > 0.01
    assert wrench.max_contact_force_n == pytest.approx(touch.force_n)
    assert 0 < wrench.max_contact_force_n < ContactConfig().force_threshold_n
    assert wrench.force_n.max() > 0 and len(wrench.force_n) == len(wrench.t_s)
    assert touchy.status is ExecStatus.COLLISION and touchy.contact_part is TouchedPart.PLIABLE
    assert touchy.contact_force_n > 0.005
    assert touchy.t_s[-1] < wrench.t_s[-1]


def test_rigid_wood_stops_the_robot_under_the_wrench_rule():
    world, traj = _sweep_through_a_twig(0.016)  # 32 mm at its junction: over the 30 mm of rigid wood
    with Scene(world, np.eye(4)) as scene:
        res = execute(scene, traj, None, None, contact=ContactConfig())
    assert res.status is ExecStatus.COLLISION and res.contact_part is TouchedPart.RIGID_WOOD
    assert np.isnan(res.contact_force_n)


def test_contact_config_names_the_rules():
    assert ContactConfig(rule="rigid").rule is ContactRule.RIGID
    with pytest.raises(PruneEvalError, match="wrench, rigid"):
        ContactConfig(rule="soft")
    with pytest.raises(PruneEvalError, match="force_threshold_n"):
        ContactConfig(force_threshold_n=0.0)


def test_a_run_from_before_the_contact_rule_resumes_rigid():
    from prune_eval.methods import method_config, method_from_dict
    from prune_eval.runner import _method_dict

    stored = _method_dict(method_config("holistic"))
    assert stored["contact"]["rule"] == "wrench"
    assert method_from_dict(stored).contact.rule is ContactRule.WRENCH
    del stored["contact"]
    assert method_from_dict(stored).contact.rule is ContactRule.RIGID


def _frames(offset_m) -> np.ndarray:
    """Every robot frame at the identity, moved by ``offset_m``."""
    frames = np.tile(np.eye(4), (11, 1, 1))
    frames[:, :3, 3] = offset_m
    return frames


def test_a_push_follows_its_branch_across_capsules_and_counts_once():
    from prune_eval.contact import ContactTracker
    from prune_eval.scene import Contact, Obstacle

    world = World.from_skeleton(_lateral(0.005))     # lateral capsules 2 (0-0.25 m) and 3 (0.25-0.5 m)
    tracker = ContactTracker(world, ContactConfig())
    down = (0.0, 0.0, 1.0)                             # the normal from the branch towards the robot
    first = Contact("panda_link7", Obstacle.TREE, 2, -0.001, (0.24, 0.0, 1.005), down)
    assert tracker.judge([first], _frames([0, 0, 0])) is None
    one = tracker.force_n
    # 1 cm further down, sliding onto the next capsule: the push goes on, it does not start over
    slid = Contact("panda_link7", Obstacle.TREE, 3, -0.001, (0.26, 0.0, 0.995), down)
    tracker.judge([slid], _frames([0.02, 0, -0.01]))
    push = next(t for t in tracker.touches.values() if t.index == 3).push_m
    assert push == pytest.approx(0.011)
    # at the shared vertex both capsules report the touch: the branch counts once
    both = [Contact("panda_link7", Obstacle.TREE, 2, -0.001, (0.25, 0.0, 0.995), down),
            Contact("panda_link7", Obstacle.TREE, 3, -0.001, (0.25, 0.0, 0.995), down)]
    tracker.judge(both, _frames([0.01, 0, -0.01]))
    k = world.bending.stiffness_n_m(2, np.array([0.25, 0, 1.0]), world.capsules, youngs_modulus_pa=E_PA)
    assert tracker.force_n == pytest.approx(k * 0.011, rel=1e-6) and tracker.force_n > one


def test_a_push_stays_while_the_robot_is_past_the_branch_and_ends_when_it_comes_back():
    from prune_eval.contact import ContactTracker
    from prune_eval.scene import Contact, Obstacle

    world = World.from_skeleton(_lateral(0.005))
    tracker = ContactTracker(world, ContactConfig())
    touch = Contact("pruner", Obstacle.TREE, 3, -0.002, (0.4, 0.0, 1.005), (0.0, 0.0, 1.0))
    tracker.judge([touch], _frames([0, 0, 0]))
    # 5 cm on downwards, the static branch no longer overlaps the pruner: it is bent 5.2 cm
    tracker.judge([], _frames([0, 0, -0.05]))
    k = world.bending.stiffness_n_m(3, np.array([0.4, 0, 1.0]), world.capsules, youngs_modulus_pa=E_PA)
    assert tracker.force_n == pytest.approx(k * 0.052, rel=1e-3)
    tracker.judge([], _frames([0, 0, 0.01]))          # back out above it: the branch springs back
    assert tracker.force_n == 0.0 and not tracker._pushes
    tracker.judge([touch], _frames([0, 0, 0]))
    tracker.judge([], _frames([0.2, 0, -0.01]))       # slid off the tip (0.5 m): released
    assert tracker.force_n == 0.0
    tracker.judge([touch], _frames([0, 0, 0]))
    tracker.judge([], _frames([-0.45, 0, -0.01]))     # back over the junction: the parent's, released
    assert tracker.force_n == 0.0 and np.isfinite(tracker.max_force_n)


def test_a_shoot_the_jaw_goes_through_is_bent_the_whole_way():
    world, traj = _sweep_through_a_twig(0.006)  # a 12 mm shoot across the TCP's 12 cm sweep
    with Scene(world, np.eye(4)) as scene:
        res = execute(scene, traj, None, None, contact=ContactConfig())
    # it is pushed by the rest of the sweep past the first touch, not by the jaw's thickness (1 cm)
    (touch,) = res.touches
    assert touch.push_m > 0.05 and res.max_contact_force_n == pytest.approx(touch.force_n)
    with Scene(world, np.eye(4)) as scene:
        stiff = execute(scene, traj, None, None, contact=ContactConfig(youngs_modulus_pa=5e9))
    assert stiff.status is ExecStatus.COLLISION and stiff.contact_part is TouchedPart.PLIABLE
    assert stiff.contact_force_n > ContactConfig().force_threshold_n


def test_a_resume_compares_the_stored_method_as_it_ran_and_the_base_pose_layout():
    import json
    from pathlib import Path

    from prune_eval.runner import RunConfig, _base_poses_dict, _differences

    # a run config.json from before the stages, the contact rule, the tilt, soft shoots and re-observation
    old = json.loads((Path(__file__).parents[1] / "data" / "methods_before_stages.json").read_text())["holistic"]
    for key in ("contact", "tilt_deg", "soft_diameter_m", "reobserve"):
        del old[key]
    config = RunConfig(method="holistic", dataset="trees.lance", contact="rigid")
    assert _differences({"method": old, "base_poses": _base_poses_dict()}, config) == []
    (layout,) = _differences({"method": old}, config)  # no recorded layout: the one-aisle poses
    assert "base poses differ" in layout


def test_a_branch_stays_bent_where_nothing_touches_the_robot():
    """The pruner passes a 4 mm shoot and goes on with nothing else touching it: the shoot's push
    is still counted at those samples (execute gives the tracker the frames while it holds a push)."""
    world, traj = _sweep_through_a_twig(0.002)
    with Scene(world, np.eye(4)) as scene:
        res = execute(scene, traj, None, None, contact=ContactConfig())
        touching = []
        for q in res.q_rad:
            scene.set_q(q)
            touching.append(bool(scene.contacts()))
    touching = np.array(touching)
    last_touch = int(np.flatnonzero(touching).max())
    after = res.force_n[last_touch + 1:]
    assert len(after) and (after > 0).any()  # bent, though nothing overlaps the robot any more
