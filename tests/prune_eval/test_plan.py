import pickle

import numpy as np
import pytest

from prune_eval.collision import CollisionChecker, World
from prune_eval.errors import PruneEvalError
from prune_eval.plan.ompl_rrtc import plan_ompl_rrtc
from prune_eval.plan.result import PlanStatus
from prune_eval.plan.rrtc import RRTCConfig, plan_rrtc
from prune_eval.plan.smooth import shortcut, time_parameterize
from prune_eval.poses import base_poses, clear_of_wood
from prune_eval.robot import Q_READY_RAD, QDD_MAX_RAD_S2, load_robot

from .conftest import small_tree_capsules


@pytest.fixture(scope="module")
def problem():
    """A start, goals behind obstacles that a straight motion hits, and the checker."""
    world = World(small_tree_capsules(seed=1, n_branches=20))
    lo, hi = world.aabb_m
    checker = CollisionChecker(world, clear_of_wood(base_poses(lo, hi), world)[2])  # where the evaluator stands
    robot = load_robot()
    q = robot.sample(4000, np.random.default_rng(3))
    ok = q[checker.valid(q)]
    blocked = [g for g in ok if not checker.valid_motion(Q_READY_RAD, g)]
    assert len(blocked) >= 4
    return checker, np.array(blocked[:4])


@pytest.mark.parametrize("planner", [plan_rrtc, plan_ompl_rrtc])
def test_planners_find_collision_free_paths(problem, planner):
    checker, goals = problem
    for k, goal in enumerate(goals):
        res = planner(checker, Q_READY_RAD, goal[None], config=RRTCConfig(timeout_s=10.0, seed=k))
        assert res.status is PlanStatus.SOLVED, k
        assert res.iterations > 0
        np.testing.assert_allclose(res.path_rad[0], Q_READY_RAD)
        np.testing.assert_allclose(res.path_rad[-1], goal)
        for a, b in zip(res.path_rad[:-1], res.path_rad[1:]):
            assert checker.valid_motion(a, b)
        assert res.path_length_rad <= np.linalg.norm(np.diff(res.raw_path_rad, axis=0), axis=1).sum() + 1e-9


SEARCHES = {"dynamic domain": {"dynamic_domain": True}, "balance": {"balance": True},
            "connect from new": {"connect_from_new": True},
            "as VAMP": {"dynamic_domain": True, "balance": True, "connect_from_new": True}}


@pytest.mark.parametrize("search", SEARCHES.values(), ids=SEARCHES.keys())
def test_every_search_setting_gives_valid_paths_to_the_reached_goal(problem, search):
    checker, goals = problem
    for k in range(3):
        res = plan_rrtc(checker, Q_READY_RAD, goals, config=RRTCConfig(timeout_s=10.0, seed=k, **search))
        assert res.status is PlanStatus.SOLVED and res.iterations > 0, k
        for path in (res.raw_path_rad, res.path_rad):  # the raw path is the two trees' halves joined
            np.testing.assert_allclose(path[0], Q_READY_RAD)
            np.testing.assert_allclose(path[-1], goals[res.goal_index])
            if search.get("connect_from_new"):  # Kuffner's connect repeats the meeting node (docs/planning.md)
                assert np.linalg.norm(np.diff(path, axis=0), axis=1).min() > 0, "a node repeated where the trees met"
            assert all(checker.valid_motion(a, b) for a, b in zip(path[:-1], path[1:]))


def test_a_checker_switched_to_another_build_plans_with_its_settings(problem):
    """Each build has its own SearchSettings type; a plan takes the checker's build's."""
    from prune_eval.native import cpu_builds, load_build

    checker, goals = problem
    other = CollisionChecker(checker.world, checker.T_world_base)
    other.use_build(load_build(cpu_builds()[-1]))  # the baseline build, unless the CPU runs no better one
    for search in ({}, SEARCHES["as VAMP"]):
        mine = plan_rrtc(checker, Q_READY_RAD, goals[:1], config=RRTCConfig(seed=5, **search))
        theirs = plan_rrtc(other, Q_READY_RAD, goals[:1], config=RRTCConfig(seed=5, **search))
        assert theirs.solved and theirs.iterations == mine.iterations
        np.testing.assert_array_equal(theirs.raw_path_rad, mine.raw_path_rad)


def test_every_compiled_search_setting_is_a_config_field():
    """RRTCConfig.search_settings copies the fields the compiled type has: none may lack one."""
    from dataclasses import fields

    from prune_eval.collision import LIB

    compiled = {n for n in dir(LIB.SearchSettings()) if not n.startswith("_")} - {"states_per_rad"}
    assert compiled and compiled <= {f.name for f in fields(RRTCConfig)}


def _step(checker, search, goals, iterations, start=Q_READY_RAD):
    """Run the compiled search one iteration at a time; yield (counts before, the tree whose turn it
    was, counts after, the trees' radii)."""
    settings = RRTCConfig(**search).search_settings(checker.states_per_rad, checker.build)
    run = checker.core.search(np.asarray(start, np.float64), np.asarray(goals, np.float64), settings, 4, 4096)
    for _ in range(iterations):
        before, turn = run.counts, run.turn
        solved = run.run(1)
        yield before, turn, run.counts, [run.radius(0), run.radius(1)]
        if solved:
            return


def test_balancing_lets_the_smaller_tree_extend_again(problem):
    checker, goals = problem
    many_goals = np.repeat(goals[:1], 6, axis=0)  # a goal tree six times the start tree's size
    for search, balanced in (({"connect_from_new": True}, False), ({"connect_from_new": True, "balance": True}, True)):
        again = 0
        for before, turn, after, _ in _step(checker, search, many_goals, 300):
            grew = np.flatnonzero(after[:2] > before[:2])
            assert len(grew) <= 1, "with connect_from_new only the extending tree grows"
            expected = 1 - turn if balanced and before[turn] >= 2 * before[1 - turn] else turn
            if len(grew):
                assert grew[0] == expected, (before, turn, after)
            again += expected != turn
        assert (again > 0) == balanced


def test_kuffner_connect_grows_the_other_tree(problem):
    checker, goals = problem
    both = [np.all(after[:2] > before[:2]) for before, _, after, _ in _step(checker, {}, goals[:1], 300)]
    assert any(both)


@pytest.fixture(scope="module")
def cage():
    """A problem every planner must search long on: 14 balls of 0.2 m around the base (the
    arrangement of VAMP's sphere-cage example), a start among them and a goal across."""
    centres = np.array([[0.55, 0, 0.25], [0.35, 0.35, 0.25], [0, 0.55, 0.25], [-0.55, 0, 0.25], [-0.35, -0.35, 0.25],
                        [0, -0.55, 0.25], [0.35, -0.35, 0.25], [0.35, 0.35, 0.8], [0, 0.55, 0.8], [-0.35, 0.35, 0.8],
                        [-0.55, 0, 0.8], [-0.35, -0.35, 0.8], [0, -0.55, 0.8], [0.35, -0.35, 0.8]])
    r = np.full(len(centres), 0.2)
    checker = CollisionChecker(World(np.column_stack([centres, centres, r, r]), ground_z_m=0.0), np.eye(4))
    start = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    goal = np.array([2.35, 1.0, 0.0, -0.8, 0.0, 2.5, 0.785])
    assert checker.valid(np.vstack([start, goal])).all() and not checker.valid_motion(start, goal)
    return checker, start, goal


def test_dynamic_domain_radii_are_set_by_failed_extensions(cage):
    checker, start, goal = cage
    plain = list(_step(checker, {}, goal[None], 300, start=start))
    _, _, after, radius = plain[-1]
    assert len(radius[0]) == after[0] and np.isinf(radius[0]).all() and np.isinf(radius[1]).all()
    search = {"dynamic_domain": True, "domain_radius_rad": 3.0, "domain_min_radius_rad": 2.0, "domain_alpha": 0.01}
    _, _, after, radius = list(_step(checker, search, goal[None], 300, start=start))[-1]
    finite = np.concatenate([r[np.isfinite(r)] for r in radius])
    assert len(finite) > 0, "no extension failed"
    assert (finite >= 2.0).all() and (finite <= 3.0 * 1.01 ** 300).all()
    assert np.isclose(finite, 3.0).any()  # a node that failed once has the domain's radius


@pytest.mark.parametrize("search", [{}, SEARCHES["as VAMP"]], ids=["connect", "as VAMP"])
def test_storage_that_grows_gives_the_same_plan(cage, search):
    """The trees' storage is left unset and doubled when full: the same seed plans the same path
    whatever the starting capacity."""
    checker, start, goal = cage
    goals = np.vstack([goal, goal + 0.05])
    small, large = (plan_rrtc(checker, start, goals, config=RRTCConfig(seed=3, capacity=cap, **search))
                    for cap in (8, 4096))
    assert small.solved and small.iterations == large.iterations and small.goal_index == large.goal_index
    np.testing.assert_array_equal(small.raw_path_rad, large.raw_path_rad)


@pytest.mark.parametrize("search", SEARCHES.values(), ids=SEARCHES.keys())
def test_every_search_setting_solves_the_cage(cage, search):
    checker, start, goal = cage
    res = plan_rrtc(checker, start, goal[None], config=RRTCConfig(timeout_s=10.0, seed=0, **search))
    assert res.solved and res.iterations > 50
    assert all(checker.valid_motion(a, b) for a, b in zip(res.raw_path_rad[:-1], res.raw_path_rad[1:]))


def test_vectorized_planner_is_deterministic_for_a_seed(problem):
    checker, goals = problem
    a = plan_rrtc(checker, Q_READY_RAD, goals[:1], config=RRTCConfig(seed=5))
    b = plan_rrtc(checker, Q_READY_RAD, goals[:1], config=RRTCConfig(seed=5))
    np.testing.assert_array_equal(a.raw_path_rad, b.raw_path_rad)
    assert a.iterations == b.iterations


def test_an_ompl_plan_follows_its_own_seed_whatever_ran_before(problem):
    """OMPL's generator is process-wide: a trial's seed must fix its plan in any order of trials."""
    checker, goals = problem

    def raw(seed):
        return plan_ompl_rrtc(checker, Q_READY_RAD, goals[:1], config=RRTCConfig(seed=seed, timeout_s=10.0)).raw_path_rad

    first = raw(5)
    raw(6)
    np.testing.assert_array_equal(raw(5), first)
    assert not np.array_equal(raw(6), first)


def test_several_goals_and_invalid_ends(problem):
    checker, goals = problem
    res = plan_rrtc(checker, Q_READY_RAD, goals, config=RRTCConfig(seed=1))
    assert res.solved and 0 <= res.goal_index < len(goals)
    np.testing.assert_allclose(res.path_rad[-1], goals[res.goal_index])
    bad = checker.robot.q_upper_rad + 0.1
    assert plan_rrtc(checker, bad, goals[:1]).status is PlanStatus.INVALID_START
    assert plan_rrtc(checker, Q_READY_RAD, bad[None]).status is PlanStatus.INVALID_GOAL
    assert plan_ompl_rrtc(checker, Q_READY_RAD, bad[None]).status is PlanStatus.INVALID_GOAL
    for planner in (plan_rrtc, plan_ompl_rrtc):
        with pytest.raises(PruneEvalError, match=r"got \(7,\) and \(4, 6\)"):
            planner(checker, Q_READY_RAD, goals[:, :6])
        with pytest.raises(PruneEvalError, match=r"got \(6,\) and \(4, 7\)"):
            planner(checker, Q_READY_RAD[:6], goals)


def test_ompl_tries_the_straight_motion_only_when_asked(problem):
    checker, goals = problem
    rng = np.random.default_rng(3)
    free = [q for q in rng.uniform(checker.robot.q_lower_rad, checker.robot.q_upper_rad, (400, 7))
            if checker.valid(q[None])[0] and checker.valid_motion(Q_READY_RAD, q)]
    goal = free[0]
    first = plan_ompl_rrtc(checker, Q_READY_RAD, goal[None], direct_first=True)
    assert first.solved and first.iterations == 0 and len(first.raw_path_rad) == 2
    # the reached goal is named by its index among all given goals, the invalid ones included
    bad = checker.robot.q_upper_rad + 0.1
    for planner in (plan_rrtc, lambda *a: plan_ompl_rrtc(*a, direct_first=True)):
        res = planner(checker, Q_READY_RAD, np.array([bad, goals[0], goal]))
        assert res.solved and res.iterations == 0 and res.goal_index == 2
        np.testing.assert_allclose(res.path_rad, [Q_READY_RAD, goal])
    shipped = plan_ompl_rrtc(checker, Q_READY_RAD, goal[None])
    # OMPL's own RRTConnect grows its trees even when the straight motion is free
    assert shipped.solved and shipped.iterations >= 2
    np.testing.assert_allclose(shipped.path_rad[-1], goal)


def test_the_search_own_clock_lies_inside_the_call_and_ompl_has_none(problem):
    checker, goals = problem
    bad = checker.robot.q_upper_rad + 0.1
    searched = plan_rrtc(checker, Q_READY_RAD, goals[:1], config=RRTCConfig(seed=0))
    straight = plan_rrtc(checker, Q_READY_RAD, Q_READY_RAD[None] + 0.01)
    invalid = plan_rrtc(checker, bad, goals[:1])
    assert searched.iterations > 0 and straight.iterations == 0 and invalid.status is PlanStatus.INVALID_START
    for res in (searched, straight, invalid):
        # the compiled call's clock: without the call's conversions, so within its wall time
        assert 0.0 < res.search_time_s <= res.planning_time_s
    assert np.isnan(plan_ompl_rrtc(checker, Q_READY_RAD, goals[:1]).search_time_s)


def test_a_config_that_has_planned_pickles_and_plans_alike_and_a_single_goal_may_be_one_row(problem):
    checker, goals = problem
    config = RRTCConfig(seed=4)
    first = plan_rrtc(checker, Q_READY_RAD, goals[:1], config=config)  # the config now keeps compiled settings
    again = pickle.loads(pickle.dumps(config))  # as a Ray worker gets it
    assert again == config
    np.testing.assert_array_equal(plan_rrtc(checker, Q_READY_RAD, goals[:1], config=again).raw_path_rad,
                                  first.raw_path_rad)
    np.testing.assert_array_equal(plan_rrtc(checker, list(Q_READY_RAD), goals[0], config=config).raw_path_rad,
                                  first.raw_path_rad)


def test_timeout_is_reported(problem):
    checker, goals = problem
    res = plan_rrtc(checker, Q_READY_RAD, goals[:1], config=RRTCConfig(timeout_s=0.0, seed=0))
    assert res.status is PlanStatus.TIMEOUT and not res.solved and len(res.path_rad) == 0
    capped = plan_rrtc(checker, Q_READY_RAD, goals[:1], config=RRTCConfig(max_iterations=1, chunk_iterations=1))
    assert capped.iterations <= 1


def _length(path):
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def test_shortcut_keeps_the_ends_and_validity_and_shortens(problem):
    checker, goals = problem
    res = plan_rrtc(checker, Q_READY_RAD, goals[:1], config=RRTCConfig(seed=2, shortcut_attempts=0))
    short = shortcut(checker, res.raw_path_rad, attempts=300, seed=0)
    np.testing.assert_allclose(short[[0, -1]], res.raw_path_rad[[0, -1]])
    assert all(checker.valid_motion(a, b) for a, b in zip(short[:-1], short[1:]))
    assert _length(short) <= _length(res.raw_path_rad) + 1e-9
    # a detour around nothing: the one shortcut there is must be taken
    q0 = Q_READY_RAD
    q1 = q0 + np.array([0.1, 0.0, 0.05, 0.0, 0.0, 0.05, 0.0])
    assert checker.valid_motion(q0, q1)
    detour = np.array([q0, q0 + np.array([0.0, -0.4, 0.0, 0.3, 0.0, 0.0, 0.2]), q1])
    np.testing.assert_allclose(shortcut(checker, detour, attempts=50, seed=0), [q0, q1])


def test_time_parameterization_respects_the_limits():
    robot = load_robot()
    path = np.array([Q_READY_RAD, Q_READY_RAD + [1.0, -0.5, 0.3, 0.2, -1.0, 0.5, 1.5], Q_READY_RAD + [0.01, 0, 0, 0, 0, 0, 0]])
    traj = time_parameterize(path, robot.qd_max_rad_s, QDD_MAX_RAD_S2, dt_s=0.005)
    assert (np.abs(traj.qd_rad_s) <= robot.qd_max_rad_s + 1e-9).all()
    acc = np.diff(traj.qd_rad_s, axis=0) / np.diff(traj.t_s)[:, None]
    assert (np.abs(acc) <= QDD_MAX_RAD_S2 * 1.001 + 1e-6).all()
    np.testing.assert_allclose(traj.q_rad[-1], path[-1], atol=1e-9)
    np.testing.assert_allclose(traj.qd_rad_s[[0, -1]], 0.0, atol=1e-9)
    # the waypoint in the middle is passed through at rest
    mid = np.argmin(np.linalg.norm(traj.q_rad - path[1], axis=1))
    assert np.linalg.norm(traj.q_rad[mid] - path[1]) < 1e-9
    assert np.all(np.diff(traj.t_s) > 0)
    half = time_parameterize(path, robot.qd_max_rad_s, QDD_MAX_RAD_S2, speed_fraction=0.5)
    assert half.duration_s > traj.duration_s * 1.5
    with pytest.raises(PruneEvalError, match="speed_fraction"):
        time_parameterize(path, robot.qd_max_rad_s, QDD_MAX_RAD_S2, speed_fraction=0.0)
