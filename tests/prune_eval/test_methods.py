import numpy as np

from prune_eval.collision import CollisionChecker, World

from prune_eval.methods import METHODS
from prune_eval.methods.cost import Candidates, angle_diverse_order
from prune_eval.methods.pose_sampler import wider
from prune_eval.methods.precheck import approach_precheck, dry_run, exact_step_free, servo_dry_run
from prune_eval.poses import BasePoseConfig, base_poses, facing_theta, pose_generating
from prune_eval.robot import load_robot
from prune_eval.scene import Scene

from .conftest import approach_configuration
from .test_servo import CAPS, CUT, NORMAL


def _setup(caps):
    world = World(caps)
    lo, hi = World(CAPS).aabb_m
    T_world_base = base_poses(lo, hi, BasePoseConfig(shoulder_fractions=(0.5,)))[0]
    theta = facing_theta(CUT, NORMAL, T_world_base[:3, 3])
    T_a = pose_generating(CUT, NORMAL, 0.12, [theta])[0]
    T_c = pose_generating(CUT, NORMAL, 0.01, [theta])[0]
    return world, T_world_base, T_a, T_c


def test_approach_precheck_sees_an_obstacle_on_the_way():
    robot = load_robot()
    world, T_world_base, T_a, T_c = _setup(CAPS)
    checker = CollisionChecker(world, T_world_base)
    target = world.cut_branch(CUT)
    q_a = approach_configuration(checker, T_a)
    T_base_cut = np.linalg.inv(T_world_base) @ T_c
    assert approach_precheck(checker.ignoring(target).valid_motion, q_a, T_base_cut, robot)
    # a twig across the approach line, half way between the approach and the cut pose
    mid = (T_a[:3, 3] + T_c[:3, 3]) / 2
    across = np.cross(T_a[:3, 2], NORMAL)
    twig = np.array([[*(mid - 0.08 * across), *(mid + 0.08 * across), 0.006, 0.006]])
    blocked = World(np.vstack([CAPS, twig]))
    checker_b = CollisionChecker(blocked, T_world_base)
    assert checker_b.valid(q_a[None])[0]
    assert not approach_precheck(checker_b.ignoring(blocked.cut_branch(CUT)).valid_motion, q_a, T_base_cut, robot)
    # the same on PyBullet's exact geometry
    for w, clear in ((world, True), (blocked, False)):
        with Scene(w, T_world_base) as scene:
            free = exact_step_free(scene, set(np.flatnonzero(w.cut_branch(CUT)).tolist()), CUT)
            assert approach_precheck(free, q_a, T_base_cut, robot, 24) is clear


def test_ignoring_and_cropping():
    world, T_world_base, _, T_c = _setup(CAPS)
    checker = CollisionChecker(world, T_world_base)
    target = world.cut_branch(CUT)
    assert target.sum() == 1
    assert not checker.tool_free(T_c[None])[0] and checker.ignoring(target).tool_free(T_c[None])[0]
    blind = checker.ignoring(np.ones(len(CAPS), bool))
    q = load_robot().sample(300, np.random.default_rng(0))
    free_world = CollisionChecker(World(np.zeros((0, 8))), T_world_base)
    np.testing.assert_array_equal(blind.valid(q), free_world.valid(q))
    assert (checker.valid(q) <= blind.valid(q)).all()
    near = world.around(CUT, 0.3)
    assert len(near.capsules) == 3  # the far side branch ends 0.305 m from the cut
    assert len(world.around(np.array([10.0, 10, 10]), 0.5).capsules) == 0


def test_approach_precheck_sees_a_joint_limit_on_the_way():
    import dataclasses

    from prune_eval.ik.solvers import refine_dls

    robot = load_robot()
    world, T_world_base, T_a, T_c = _setup(CAPS)
    checker = CollisionChecker(world, T_world_base)

    def dls(q0, T_base, steps):
        q = np.asarray(q0, float)[None].copy()
        pos, _ = refine_dls(q, T_base[None], steps, 1e-2, robot.q_lower_rad, robot.q_upper_rad, robot.step_origin,
                            robot.step_joint)
        return q[0], pos[0]

    from prune_eval.ik.flow import load_flow
    from prune_eval.ik.solvers import FlowSolver

    # the seeded flow, not TRAC-IK, whose answer depends on the time it gets
    sols = FlowSolver(load_flow()).solve(np.linalg.inv(T_world_base) @ T_a, 64, seed=0).q_rad
    q_a = sols[checker.valid(sols)][0]
    T_base_cut = np.linalg.inv(T_world_base) @ T_c
    q_end, _ = dls(q_a, T_base_cut, 60)
    # every joint may move only a quarter of the way it has to go: the cut pose is out of reach
    step = 0.25 * (q_end - q_a)
    lower = np.where(step < 0, q_a + step, robot.q_lower_rad)
    upper = np.where(step > 0, q_a + step, robot.q_upper_rad)
    limited = dataclasses.replace(robot, q_lower_rad=lower, q_upper_rad=upper)
    target = world.cut_branch(CUT)
    assert approach_precheck(checker.ignoring(target).valid_motion, q_a, T_base_cut, robot)
    assert not approach_precheck(checker.ignoring(target).valid_motion, q_a, T_base_cut, limited)


def test_servo_dry_run_confirms_or_refuses_a_candidate():
    from prune_eval.ik.flow import load_flow
    from prune_eval.ik.solvers import FlowSolver
    from prune_eval.servo import ServoConfig

    robot = load_robot()
    world, T_world_base, T_a, T_c = _setup(CAPS)
    checker = CollisionChecker(world, T_world_base)
    sols = FlowSolver(load_flow()).solve(np.linalg.inv(T_world_base) @ T_a, 64, seed=0).q_rad
    q_a = sols[checker.valid(sols)][0]
    cands = Candidates(np.zeros(1), T_a[None], T_c[None], q_a[None], np.zeros(1, np.int64), np.ones(1), np.ones(1))
    target = set(np.flatnonzero(world.cut_branch(CUT)).tolist())
    config = METHODS["holistic-plus"]
    with Scene(world, T_world_base) as scene:
        free = exact_step_free(scene, target, CUT)
        args = (cands, 0, free, np.linalg.inv(T_world_base), robot, 24, config.executor.servo, 1)
        assert servo_dry_run(scene, target, CUT)(q_a, T_c)
        assert dry_run(*args) == [0]
        assert dry_run(*args, servo_dry_run(scene, target, CUT)) == [0]
        # servoing that may not take the time it needs to arrive refuses the same approach
        hurried = servo_dry_run(scene, target, CUT, ServoConfig(timeout_s=0.1))
        assert not hurried(q_a, T_c)
        assert dry_run(*args, hurried) == []


def test_angle_diverse_order_takes_every_angle_before_any_second_candidate():
    cost = np.array([1.0, 2.0, np.inf, 0.5, 3.0, 0.7, 4.0])
    theta = np.array([0, 0, 1, 0, 2, 0, 2])
    order = angle_diverse_order(cost, theta)
    # angle 0's cheapest (0.5), angle 2's cheapest (3.0); then angle 0's second (0.7), angle 2's
    # second (4.0); then the rest of angle 0; the colliding candidate never
    assert order.tolist() == [3, 4, 5, 6, 0, 1]


def test_widening_searches_the_angles_between_then_a_smaller_circle():
    config = METHODS["holistic-plus"]
    assert config.poses.widen
    thetas = np.linspace(-np.pi, np.pi, 4, endpoint=False)
    (between, r1, n1), (both, r2, n2), *tilted = list(wider(thetas, config.poses, NORMAL))
    assert np.allclose(n1, NORMAL) and np.allclose(n2, NORMAL) and len(tilted) == 4  # then the tilted circles
    np.testing.assert_allclose(between, thetas + np.pi / 4)
    assert r1 == config.poses.r_approach_m
    assert sorted(both.tolist()) == sorted(np.concatenate([thetas, between]).tolist())
    assert np.isclose(r2, config.poses.r_approach_m * 2 / 3) and r2 > config.poses.r_cut_m


def test_holistic_plus_plans_and_executes_a_cut_on_a_small_tree():
    from prune_eval.methods import Cut, Failure, Solvers, TreeModel, run_trial

    # a low twig gives the tree some depth, so that its box (and the base poses around it) is 3-D
    caps = np.vstack([CAPS, [[0, 0, 0.3, 0.15, 0, 0.45, 0.01, 0.008]]])
    tree = TreeModel("t", World(caps), [Cut(CUT, NORMAL, 0.01)], truth=World(caps))
    solvers = Solvers.load()
    planned = [r for r, _ in (run_trial(tree, b, 0, METHODS["holistic-plus"], solvers, seed=0) for b in range(8))
               if r.planning_success]
    assert planned
    # the model is the truth here, so an approach confirmed by servoing on the model succeeds
    for r in planned:
        assert r.valid_configs > 0 and r.overall_success and r.failure is Failure.NONE


def test_cached_checkers_and_scenes_follow_the_world_not_the_tree_id():
    """Two datasets (or versions) can hold a tree of the same id: one process must not serve
    one's checker or scene for the other."""
    from prune_eval.collision import World
    from prune_eval.methods.cache import checker_of, scene_of
    from tests.prune_eval.conftest import small_tree_capsules

    T = np.eye(4)
    T[:3, 3] = [0.0, -0.8, 0.0]
    a, b = World(small_tree_capsules(0)), World(small_tree_capsules(1))
    assert checker_of(a, T) is checker_of(World(small_tree_capsules(0)), T)  # same obstacles: shared
    assert checker_of(a, T) is not checker_of(b, T)
    T2 = T.copy()
    T2[0, 3] = 0.3
    assert checker_of(a, T) is not checker_of(a, T2)
    assert scene_of(a, T) is not scene_of(b, T)


def test_an_invalid_start_is_its_own_failure_not_a_timeout():
    """A branch through the arm at its ready pose: planning cannot start, which is not a timeout."""
    from prune_eval.methods import Cut, Failure, Solvers, TreeModel, run_trial
    from prune_eval.methods.executor import exec_failure
    from prune_eval.robot import Q_READY_RAD
    from prune_eval.servo import ExecStatus

    caps = np.vstack([CAPS, [[0, 0, 0.3, 0.15, 0, 0.45, 0.01, 0.008]]])
    base = 4
    free = TreeModel("t", World(caps), [Cut(CUT, NORMAL, 0.01)])  # the base poses face the tree's cuts
    T_world_base = free.bases()[base]
    elbow = load_robot().fk(Q_READY_RAD, T_world_base)[0][4, :3, 3]
    # a bar through the elbow, reaching back past where the base may move to (poses.clear_of_wood)
    behind = elbow - 1.0 * T_world_base[:3, 0]
    blocked = World(np.vstack([caps, [[*behind, *elbow, 0.05, 0.05]]]))
    tree = TreeModel("t", blocked, [Cut(CUT, NORMAL, 0.01)], truth=blocked)
    result, _ = run_trial(tree, base, 0, METHODS["holistic"], Solvers.load(), seed=0)
    assert result.reachable and result.valid_configs > 0
    assert result.failure is Failure.INVALID_START and not result.planning_success
    assert exec_failure(ExecStatus.MISSED_CUT) is Failure.MISSED_CUT  # not "not converged"


def test_the_seeds_of_poses_tries_and_widening_rounds_never_collide():
    from prune_eval.methods import sub_seed

    seeds = [sub_seed(7, 1000 + r) for r in range(3)]
    tries = [sub_seed(s, k, attempt) for s in [7, *seeds] for k in range(32) for attempt in (0, 1)]
    assert len(set(tries)) == len(tries)
    assert sub_seed(7, 3, 1) == sub_seed(7, 3, 1)  # and they are the same on every run


def test_the_in_hand_camera_sees_a_twig_the_model_lacks_and_the_robot_goes_another_way():
    """A twig across the approach corridor that only the true tree holds: without re-observation the
    approach hits it; with it, the camera at the approach pose sees it, the approach is refused on
    the model it joins, and another approach is planned for and executed."""
    from prune_eval.methods import Cut, Failure, Solvers, TreeModel, method_config, run_trial

    caps = np.vstack([CAPS, [[0, 0, 0.3, 0.15, 0, 0.45, 0.01, 0.008]]])
    solvers = Solvers.load()
    plus = METHODS["holistic-plus"]
    assert plus.executor.reobserve
    robot = load_robot()
    outcomes = []
    for base in (1, 5):
        clear = TreeModel("t", World(caps), [Cut(CUT, NORMAL, 0.01)], truth=World(caps))
        first, trace = run_trial(clear, base, 0, plus, solvers, seed=0)
        assert first.overall_success and first.reobserved_points == 0 and not first.replanned
        T_a = robot.tcp_pose(trace.q_chosen, clear.bases()[base])[0]
        mid = (T_a[:3, 3] + CUT) / 2
        twig = [[*(mid - 0.04 * T_a[:3, 0]), *(mid + 0.04 * T_a[:3, 0]), 0.006, 0.006]]
        hidden = TreeModel("t", World(caps), [Cut(CUT, NORMAL, 0.01)], truth=World(np.vstack([caps, twig])))
        blind, _ = run_trial(hidden, base, 0, method_config("holistic-plus", **{"executor.reobserve": False}), solvers, seed=0)
        seeing, seen = run_trial(hidden, base, 0, plus, solvers, seed=0)
        assert blind.failure is Failure.COLLISION
        assert seeing.reobserved_points > 0 and "in-hand camera" in seen.message
        outcomes.append(seeing.replanned and seeing.overall_success)
    assert any(outcomes)


def test_a_method_is_its_stages_and_runs_from_before_the_stages_read_back_as_they_ran():
    import json
    from dataclasses import replace
    from pathlib import Path

    import pytest

    from prune_eval.errors import PruneEvalError
    from prune_eval.methods import PAPER_METHODS, STAGES, method_config, method_from_dict
    from prune_eval.methods.ik_stage import IKConfig, IKMode
    from prune_eval.methods.precheck import PreCheckConfig, PreCheckMode
    from prune_eval.runner import _method_dict

    # config.json's "method" of every method as runs stored it when a method was one flat list of settings
    flat = json.loads((Path(__file__).parents[1] / "data" / "methods_before_stages.json").read_text())
    assert set(flat) == set(METHODS)
    for name, stored in flat.items():
        # a stored run reads back as it ran: holistic-plus solved IK with the flow then
        ran = replace(METHODS[name], ik=IKConfig()) if name == "holistic-plus" else METHODS[name]
        assert method_from_dict(stored) == ran, name
        assert method_from_dict(_method_dict(METHODS[name])) == METHODS[name]  # and today's layout round-trips
    assert STAGES == ("poses", "ik", "cost", "precheck", "planner", "executor", "contact")
    plus = METHODS["holistic-plus"]
    assert plus.precheck == PreCheckConfig(PreCheckMode.EXACT, servo=True) and plus.cost.leftovers
    assert plus.ik.mode is IKMode.ANALYTIC and all(METHODS[m].ik.mode is not IKMode.ANALYTIC for m in PAPER_METHODS)
    assert not METHODS["vamp-rrtc"].two_stage and METHODS["vamp-rrtc-pbs"].two_stage
    # overrides: a whole stage, or one setting as stage.setting
    mine = method_config("holistic", ik=IKConfig(IKMode.ANALYTIC), **{"planner.timeout_s": 5.0, "poses.n_theta": 8})
    assert (mine.ik.mode, mine.planner.timeout_s, mine.poses.n_theta) == (IKMode.ANALYTIC, 5.0, 8)
    assert mine.cost == METHODS["holistic"].cost
    assert method_config("holistic", **{"ik.mode": "analytic"}).ik.mode is IKMode.ANALYTIC  # as a run's JSON holds it
    with pytest.raises(PruneEvalError, match="ik.mode.*'ikflow', 'tracik' or 'analytic'"):
        method_config("holistic", **{"ik.mode": "newton"})
    with pytest.raises(PruneEvalError, match="planner.timeout_s"):
        method_config("holistic", timeout_s=5.0)  # the valid names are listed
    with pytest.raises(PruneEvalError, match="needs precheck.mode"):
        PreCheckConfig(servo=True)
    # each stage checks its settings where it is made, a stored config's too
    for setting, value, why in (("poses.r_approach_m", 0.005, "r_approach_m >= r_cut_m"), ("poses.n_theta", 0, "at least 1"),
                                ("ik.ik_set", 0, "at least 1"), ("planner.timeout_s", float("nan"), "positive"),
                                ("cost.soft_diameter_m", -0.01, "0 .none soft. or more"),
                                ("executor.speed_fraction", 1.5, r"\(0, 1\]")):
        with pytest.raises(PruneEvalError, match=why):
            method_config("holistic", **{setting: value})
    with pytest.raises(PruneEvalError, match="planner.fallback='three' does not fit"):
        method_config("holistic", **{"planner.fallback": "three"})  # --set planner.fallback=three
    # our planner's search: Kuffner and LaValle's by default, VAMP's on request; OMPL has only the first
    searching = method_config("holistic", **{"planner.search": "vamp"}).planner  # --set planner.search=vamp
    rrtc = searching.rrtc(seed=3)
    assert (rrtc.dynamic_domain, rrtc.balance, rrtc.connect_from_new, rrtc.seed) == (True, True, True, 3)
    plain = METHODS["holistic"].planner.rrtc(seed=3, timeout_s=2.0)
    assert not (plain.dynamic_domain or plain.balance or plain.connect_from_new) and plain.timeout_s == 2.0
    with pytest.raises(PruneEvalError, match="OMPL's RRTConnect searches as 'connect'"):
        method_config("ompl-rrtc", **{"planner.search": "vamp"})
    with pytest.raises(PruneEvalError, match="needs executor.two_stage"):
        method_config("vamp-rrtc", **{"executor.reobserve": True})
    with pytest.raises(PruneEvalError, match="method config: planner"):
        method_from_dict({**_method_dict(METHODS["holistic"]), "planner": {"name": "rrt-star"}})
