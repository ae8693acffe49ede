from pathlib import Path

import numpy as np
import pytest

from prune_eval.collision import LIB, CollisionChecker, World, cpu_builds, load_build, stand_box
from prune_eval.errors import PruneEvalError
from prune_eval.poses import base_poses
from prune_eval.robot import Q_READY_RAD, load_robot
from prune_eval.scene import Obstacle, Scene

from .conftest import small_tree_capsules


def _brute_distance(p, cap, n=20001):
    t = np.linspace(0, 1, n)[:, None]
    axis = cap[:3] + t * (cap[3:6] - cap[:3])
    return (np.linalg.norm(p - axis, axis=1) - (cap[6] + t[:, 0] * (cap[7] - cap[6]))).min()


def test_round_cone_distance_matches_brute_force():
    rng = np.random.default_rng(0)
    caps = np.array([[0, 0, 0, 0.3, 0.1, 0.5, 0.06, 0.01], [0, 0, 0, 0.02, 0, 0, 0.05, 0.01],
                     [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.02, 0.02], [0, 0, 0, 0, 0, 1.0, 0.01, 0.01]])
    for k, cap in enumerate(caps):
        for p in rng.uniform(-0.3, 0.8, size=(60, 3)):
            assert LIB.capsule_distances(p[None], caps)[0, k] == pytest.approx(_brute_distance(p, cap), abs=2e-6)


@pytest.fixture(scope="module")
def world_and_base():
    world = World(small_tree_capsules())
    lo, hi = world.aabb_m
    return world, base_poses(lo, hi)[1]


def test_no_pybullet_collision_is_missed(world_and_base):
    world, T_world_base = world_and_base
    robot = load_robot()
    q = robot.sample(1200, np.random.default_rng(4))
    ours = ~CollisionChecker(world, T_world_base).valid(q)
    with Scene(world, T_world_base) as scene:
        theirs = scene.in_collision_batch(q)
    assert theirs.sum() > 50, "the test tree must stand in the robot's way"
    assert not (theirs & ~ours).any()
    # conservative, but not absurdly so
    assert (ours & ~theirs).sum() < ours.sum() * 0.6


def test_every_obstacle_kind_is_seen(world_and_base):
    world, T_world_base = world_and_base
    lifted = T_world_base.copy()
    lifted[2, 3] = 0.4
    checker = CollisionChecker(world, lifted)
    robot = load_robot()
    q = robot.sample(3000, np.random.default_rng(5))
    ours = ~checker.valid(q)
    kinds = set()
    with Scene(world, lifted) as scene:
        for k in np.flatnonzero(ours)[:400]:
            scene.set_q(q[k])
            kinds |= {c.obstacle for c in scene.contacts()}
    assert {Obstacle.TREE, Obstacle.SELF, Obstacle.GROUND, Obstacle.STAND} <= kinds
    assert checker.valid(Q_READY_RAD)[0] == (not Scene(world, lifted).in_collision(Q_READY_RAD))


def _brute_valid(checker, q):
    """Every sphere against everything, no hierarchy: what the compiled checker must answer."""
    from prune_eval.collision import FIRST_FRAME_VS_GROUND, FIRST_FRAME_VS_STAND
    from prune_eval.spheres import load_spheres

    sp, robot, world = load_spheres(), checker.robot, checker.world
    box = checker.stand_box_m
    has_stand = box[5] > box[2]
    out = robot.within_limits(q)
    frames = robot.fk(q, checker.T_world_base)
    for n in np.flatnonzero(out):
        c = sp.world(frames[n])
        r = sp.radius_m
        hit = (world.distances_m(c) < r).any()
        hit |= ((c[:, 2] - r < world.ground_z_m) & (sp.frame >= FIRST_FRAME_VS_GROUND)).any()
        if has_stand:
            d_box = np.linalg.norm(np.maximum(np.maximum(box[:3] - c, c - box[3:]), 0.0), axis=1)
            hit |= ((d_box < r) & (sp.frame >= FIRST_FRAME_VS_STAND)).any()
        for a, b in sp.self_pairs:
            ia, ib = np.flatnonzero(sp.frame == a), np.flatnonzero(sp.frame == b)
            d = np.linalg.norm(c[ia, None] - c[None, ib], axis=2)
            hit |= (d < r[ia, None] + r[None, ib]).any()
        out[n] = not hit
    return out


@pytest.mark.parametrize("lift_m", [0.0, 0.4])
def test_compiled_checker_answers_as_every_sphere_against_everything(world_and_base, lift_m):
    world, T_world_base = world_and_base
    T = T_world_base.copy()
    T[2, 3] += lift_m
    checker = CollisionChecker(world, T)
    rng = np.random.default_rng(7)
    q = np.vstack([checker.robot.sample(600, rng), Q_READY_RAD + rng.normal(0, 0.3, (300, 7))])
    q[::50, 3] = np.nan
    got, want = checker.valid(q), _brute_valid(checker, q)
    assert want.sum() > 100 and (~want).sum() > 100
    np.testing.assert_array_equal(got, want)
    # the batches of eight give the same answers one configuration at a time
    assert all(checker.valid(q[k])[0] == got[k] for k in range(0, len(q), 7))


def test_a_world_of_few_balls_answers_as_every_sphere_against_everything():
    """A world of a few balls is checked without the grid: the same answers, and a ball the
    checker ignores (its radius made negative, which puts the world back on the grid) touches nothing."""
    from prune_eval.collision import FEW_BALLS

    rng = np.random.default_rng(11)
    centres = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.2], (200, 3))
    centres = centres[np.linalg.norm(centres[:, :2], axis=1) > 0.35][:FEW_BALLS]  # clear of the base
    balls = np.column_stack([centres, centres, np.full((len(centres), 2), 0.12)])
    checker = CollisionChecker(World(balls, ground_z_m=-0.5), np.eye(4))
    q = np.vstack([checker.robot.sample(600, rng), Q_READY_RAD + rng.normal(0, 0.3, (300, 7))])
    got, want = checker.valid(q), _brute_valid(checker, q)
    assert want.sum() > 100 and (~want).sum() > 100
    np.testing.assert_array_equal(got, want)
    blind = checker.ignoring(np.arange(len(balls)) >= 4)
    np.testing.assert_array_equal(blind.valid(q), _brute_valid(CollisionChecker(World(balls[:4], ground_z_m=-0.5),
                                                                                np.eye(4)), q))


def test_a_self_pair_table_never_clears_a_collision():
    """The pruner's pose relative to link 5 depends on joints 6 and 7 alone, so a table over those
    two angles clears the pair's sphere tests where the spheres keep apart: on configurations
    crowded where the two collide, the pair checked with its table and without it (every sphere
    tested) gives the same answers, and the table clears most cells."""
    from prune_eval.robot import FRAME_NAMES

    checker = CollisionChecker(World(np.zeros((0, 8))), np.eye(4))
    k = checker.kernel
    pair = [i for i, (a, b) in enumerate(k["self_pairs"]) if (FRAME_NAMES[a], FRAME_NAMES[b]) == ("panda_link5", "pruner")]
    assert len(pair) == 1 and k["pair_table"][pair[0]] == 0 and (k["pair_table"] >= 0).sum() == 1
    assert k["table_joint"].tolist() == [[5, 6]] and 0.5 < k["table_free"].mean() < 1.0
    alone = {**k, "self_pairs": k["self_pairs"][pair], "stand": np.zeros(6), "ground_z": -np.inf}
    with_table = LIB.Kernel(**{**alone, "pair_table": np.zeros(1, np.int64)})
    without = LIB.Kernel(**{**alone, "pair_table": np.full(1, -1, np.int64)})
    rng = np.random.default_rng(12)
    q = checker.robot.sample(20000, rng)
    q[:10000, 5] = rng.uniform(checker.robot.q_lower_rad[5], 0.6, 10000)  # where the pruner folds onto link 5
    want = without.configs_valid(q)
    assert 1000 < (~want).sum() < 15000
    np.testing.assert_array_equal(with_table.configs_valid(q), want)
    with pytest.raises(ValueError, match="pair_table names a table that is not there"):
        LIB.Kernel(**{**alone, "pair_table": np.ones(1, np.int64)})


def test_motion_checks_every_state(world_and_base):
    world, T_world_base = world_and_base
    checker = CollisionChecker(world, T_world_base)
    robot = load_robot()
    rng = np.random.default_rng(6)
    q = robot.sample(400, rng)
    ok = checker.valid(q)
    a, b = q[ok][:-1:2][:60], q[ok][1::2][:60]
    got = checker.valid_motions(a, b)
    for k in range(len(a)):
        n = max(int(np.ceil(np.linalg.norm(b[k] - a[k]) * checker.states_per_rad)), 1)
        states = a[k] + np.linspace(0, 1, n + 1)[1:, None] * (b[k] - a[k])
        assert got[k] == checker.valid(states).all()
    assert got.any() and not got.all()


def test_motion_through_an_obstacle_is_invalid():
    robot = load_robot()
    checker = CollisionChecker(World(np.zeros((0, 8))), np.eye(4))
    a, b = Q_READY_RAD.copy(), Q_READY_RAD.copy()
    a[0], b[0] = -2.5, 2.5
    mid = Q_READY_RAD.copy()
    mid[0] = 0.0
    wall = checker.robot.tcp_pose(mid)[0, :3, 3]
    blocked = CollisionChecker(World(np.array([[*wall, *(wall + [0, 0, 0.01]), 0.02, 0.02]])), np.eye(4))
    assert blocked.valid(np.vstack([a, b])).all()
    assert not blocked.valid_motion(a, b)
    assert checker.valid_motion(a, b)
    assert robot.dof == 7


def test_world_from_a_skeleton_and_points():
    from prune_data.treegraph import Skeleton

    skel = Skeleton(np.array([[0, 0, 0], [0, 0, 1.0], [0.3, 0, 1.3]]), np.array([-1, 0, 1]), np.array([0.05, 0.03, 0.01]))
    world = World.from_skeleton(skel, leftover_points_m=np.array([[1.0, 1.0, 1.0]]))
    assert world.capsules.shape == (3, 8)
    np.testing.assert_allclose(world.capsules[0], [0, 0, 1.0, 0, 0, 0, 0.03, 0.05])
    np.testing.assert_allclose(world.capsules[2], [1, 1, 1, 1, 1, 1, 0.01, 0.01])
    moved = world.transformed(np.array([[1, 0, 0, 2.0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]))
    assert moved.capsules[0, 0] == 2.0


def test_bad_worlds_are_refused():
    with pytest.raises(PruneEvalError, match="NaN"):
        World(np.full((1, 8), np.nan))
    with pytest.raises(PruneEvalError, match="negative"):
        World(np.array([[0, 0, 0, 0, 0, 1, -0.1, 0.1]]))
    with pytest.raises(PruneEvalError, match="4x4"):
        CollisionChecker(World(np.zeros((0, 8))), np.eye(3))
    with pytest.raises(PruneEvalError, match=r"\(N, 7\)"):
        CollisionChecker(World(np.zeros((0, 8))), np.eye(4)).valid(np.zeros((2, 5)))


def test_stand_only_when_lifted():
    T = np.eye(4)
    assert stand_box(T, 0.0)[5] == 0.0
    T[2, 3] = 0.5
    box = stand_box(T, 0.0)
    assert box[2] == 0.0 and box[5] == 0.5


def test_world_distance():
    world = World(np.array([[0, 0, 0, 0, 0, 1.0, 0.05, 0.02]]))
    assert world.distance_m(np.array([0.1, 0, 0])) == pytest.approx(0.05, abs=1e-3)
    assert world.distance_m(np.array([0, 0, 0.5])) < -0.02
    assert World(np.zeros((0, 8))).distance_m(np.zeros(3)) == np.inf


def test_checker_survives_pickling_and_ignoring(world_and_base):
    import pickle

    world, T_world_base = world_and_base
    checker = CollisionChecker(world, T_world_base)
    q = checker.robot.sample(200, np.random.default_rng(8))
    again = pickle.loads(pickle.dumps(checker))
    np.testing.assert_array_equal(again.valid(q), checker.valid(q))
    assert again.build is checker.build
    other = CollisionChecker(world, T_world_base)
    other.use_build(load_build(cpu_builds()[-1]))  # a checker on another build stays on it
    assert pickle.loads(pickle.dumps(other)).build is other.build
    blind = checker.ignoring(np.ones(len(world.capsules), bool))
    assert blind.valid(q).sum() > checker.valid(q).sum()
    # the original still sees the tree after a copy was made blind to it
    np.testing.assert_array_equal(again.valid(q), checker.valid(q))


def test_a_motion_with_a_nan_end_is_invalid(world_and_base):
    world, T_world_base = world_and_base
    checker = CollisionChecker(world, T_world_base)
    bad = Q_READY_RAD.copy()
    bad[2] = np.nan
    assert not checker.valid_motion(Q_READY_RAD, bad)
    assert not checker.valid(bad)[0]


def test_a_lateral_starts_at_its_own_radius_not_its_parents():
    """The capsule world is the tree the scans show: a side branch's first capsule has the side
    branch's radius at its base, as the meshes and the skeleton's edge radii have it."""
    from prune_data.treegraph import Skeleton

    xyz = np.array([[0, 0, 0], [0, 0, 0.8], [0, 0, 1.6], [0.3, 0, 0.9]], float)
    skel = Skeleton(xyz, np.array([-1, 0, 1, 1]), np.array([0.05, 0.045, 0.03, 0.008]))
    caps = World.from_skeleton(skel).capsules
    lateral = caps[np.isclose(caps[:, 0], 0.3)][0]
    np.testing.assert_allclose(lateral[6:], [0.008, 0.008])  # not 0.045 at the junction
    leader = caps[np.isclose(caps[:, 2], 1.6)][0]
    np.testing.assert_allclose(leader[6:], [0.03, 0.045])  # the leader still tapers from its parent


_SIMD_PROBE = """
import json, sys
import numpy as np
from prune_eval.collision import SIMD_LEVEL, CollisionChecker, World
from prune_eval.plan.rrtc import RRTCConfig, plan_rrtc
from prune_eval.poses import base_poses
from prune_eval.robot import Q_READY_RAD, load_robot
from tests.prune_eval.conftest import small_tree_capsules

world = World(small_tree_capsules())
lo, hi = world.aabb_m
checker = CollisionChecker(world, base_poses(lo, hi)[1])
robot = load_robot()
q = robot.sample(3000, np.random.default_rng(11))
ok = checker.valid(q)
to = robot.sample(3000, np.random.default_rng(12))
moves = checker.valid_motions(q[ok], to[ok])
blocked = [g for g in q[ok] if not checker.valid_motion(Q_READY_RAD, g)][:3]
plans = [plan_rrtc(checker, Q_READY_RAD, g[None], config=RRTCConfig(seed=k, timeout_s=20.0))
         for k, g in enumerate(blocked)]
json.dump({"level": SIMD_LEVEL, "valid": ok.tolist(), "motions": moves.tolist(),
           "plans": [[p.status.value, p.iterations, p.raw_path_rad.tolist()] for p in plans]}, sys.stdout)
"""


def _probe(level: str | None) -> dict:
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "PRUNE_EVAL_SIMD"}
    if level:
        env["PRUNE_EVAL_SIMD"] = level
    root = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, "-c", _SIMD_PROBE], cwd=root, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_every_simd_build_gives_the_same_answers():
    """The baseline build (and AVX2 where the CPU runs it) checks and plans exactly as the build
    the CPU gets by default: the same validity of every configuration and motion, the same plans."""
    from prune_eval.collision import SIMD_LEVEL, cpu_builds

    best = _probe(None)
    assert best["level"] == SIMD_LEVEL == cpu_builds()[0]
    assert sum(best["valid"]) > 100 and 0 < sum(best["motions"]) < len(best["motions"])
    assert any(status == "solved" for status, _, _ in best["plans"])
    others = cpu_builds()[1:]
    assert "baseline" in others or SIMD_LEVEL == "baseline"
    for name in others:
        got = _probe(name)
        assert got["level"] == name
        assert got["valid"] == best["valid"] and got["motions"] == best["motions"], name
        assert got["plans"] == best["plans"], name


def test_an_unknown_simd_build_is_refused():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", "import prune_eval.collision"], capture_output=True, text=True,
                       env={**__import__("os").environ, "PRUNE_EVAL_SIMD": "sse9"}, timeout=120)
    assert r.returncode != 0 and "valid: avx512, avx2, baseline" in r.stderr


def test_the_compiled_kernel_checks_its_fields_by_name(world_and_base):
    """The binding takes named arrays and checks each one's shape where it enters; arrays it writes
    into must be the caller's own, never a converted copy."""
    from prune_eval.collision import LIB

    world, T_world_base = world_and_base
    checker = CollisionChecker(world, T_world_base)
    with pytest.raises(ValueError, match=r"base34 must have shape \(3, 4\), got \(4, 4\)"):
        LIB.Kernel(**{**checker.kernel, "base34": np.eye(4)})
    with pytest.raises(TypeError):
        LIB.Kernel(**{k: v for k, v in checker.kernel.items() if k != "caps"})
    with pytest.raises(ValueError, match="q must have shape"):
        checker.core.configs_valid(np.zeros((3, 6)))
    with pytest.raises(ValueError, match=r"goals must have shape \(N, 7\), got \(2, 6\)"):
        checker.core.plan(np.zeros(7), np.zeros((2, 6)), LIB.SearchSettings(), 0, 1.0, 10, 8, 1)
    robot = checker.robot
    with pytest.raises(ValueError, match="q must be a writeable C-contiguous array of float64"):
        LIB.refine_dls(np.zeros((1, 7), np.float32), np.eye(4)[None], 1, 1e-2, robot.q_lower_rad, robot.q_upper_rad,
                       robot.step_origin, robot.step_joint)
