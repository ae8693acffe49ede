import json

import numpy as np
import pytest
from typer.testing import CliRunner

from prune_eval.cli import app
from prune_eval.collision import CollisionChecker, World
from prune_eval.errors import PruneEvalError
from prune_eval.ik.flow import FlowConfig, IKFlow, Precision, load_flow, native_bfloat16, train_flow
from prune_eval.ik.reference import coverage, reference_set
from prune_eval.ik.solvers import (ANGLE_TOLERANCE_RAD, POSITION_TOLERANCE_M, DLSSolver, FlowSolver,
                                   TracIKSolver, drop_duplicates, free_ik_farthest_from_limits, refine_and_filter,
                                   refine_dls)
from prune_eval.robot import load_robot

TINY = FlowConfig(couplings=3, hidden=32, layers=2, batch=256, steps=40, minutes=1.0, seed=0, threads=1)


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def pose(robot):
    q = robot.sample(1, np.random.default_rng(12))[0]
    return q, robot.tcp_pose(q)[0]


@pytest.fixture(scope="module")
def tiny_flow():
    return train_flow(TINY)


def test_training_lowers_the_loss_and_logs(tmp_path):
    log = tmp_path / "loss.jsonl"
    flow = train_flow(TINY, log_path=log)
    lines = log.read_text().splitlines()
    assert len(lines) >= 2
    import json

    first, last = json.loads(lines[0]), json.loads(lines[-1])
    assert last["loss_avg"] < first["loss"]
    assert flow.card["steps"] == TINY.steps and flow.card["device"] in ("cpu", "cuda")


def test_weights_round_trip_with_weights_only(tmp_path, tiny_flow, pose):
    path = tmp_path / "flow.pt"
    tiny_flow.save(path)
    again = load_flow(path)
    _, T = pose
    np.testing.assert_allclose(again.sample(T, 8, seed=3), tiny_flow.sample(T, 8, seed=3))
    with pytest.raises(PruneEvalError, match="train-ik"):
        load_flow(tmp_path / "missing.pt")


def test_sampling_is_batched_and_seeded(tiny_flow, robot):
    T = robot.tcp_pose(robot.sample(3, np.random.default_rng(1)))
    q = tiny_flow.sample(T, 5, seed=1)
    assert q.shape == (3, 5, 7)
    np.testing.assert_array_equal(q, tiny_flow.sample(T, 5, seed=1))
    assert not np.array_equal(q, tiny_flow.sample(T, 5, seed=2))


def test_refinement_meets_the_tolerances(robot, pose):
    q_true, T = pose
    seeds = q_true + np.random.default_rng(0).normal(0, 0.08, (200, 7))
    res = refine_and_filter(seeds, T, robot)
    assert len(res) > 0
    assert (res.position_error_m < POSITION_TOLERANCE_M).all() and (res.angle_error_rad < ANGLE_TOLERANCE_RAD).all()
    np.testing.assert_allclose(robot.tcp_pose(res.q_rad)[:, :3, 3], np.tile(T[:3, 3], (len(res), 1)), atol=1e-3)
    assert robot.within_limits(res.q_rad).all()
    # near duplicates are dropped
    assert len(drop_duplicates(res.q_rad)) == len(res)


def test_bfloat16_sampling_stays_near_float32(tiny_flow, pose):
    _, T = pose
    q32 = tiny_flow.sample(T, 400, seed=5, precision=Precision.FLOAT32)
    q16 = tiny_flow.sample(T, 400, seed=5, precision=Precision.BFLOAT16)
    assert q16.dtype == np.float64 and q16.shape == q32.shape
    assert not np.array_equal(q16, q32)
    # bfloat16 keeps 8 bits of mantissa: most draws move by well under a degree
    assert np.median(np.abs(q16 - q32)) < np.deg2rad(1.0)
    auto = tiny_flow.sample(T, 400, seed=5, precision=Precision.AUTO)
    np.testing.assert_array_equal(auto, q16 if native_bfloat16() else q32)


def test_refinement_stops_early_and_gives_up(robot, pose):
    q_true, T = pose
    rng = np.random.default_rng(4)
    near = q_true + rng.normal(0, 0.02, (50, 7))
    far = robot.sample(50, rng)
    seeds = np.vstack([near, far])
    targets = np.ascontiguousarray(np.broadcast_to(T, (len(seeds), 4, 4)))
    args = (robot.q_lower_rad, robot.q_upper_rad, robot.step_origin, robot.step_joint, -1)
    pos_full, _ = refine_dls(seeds.copy(), targets, 6, 1e-2, *args)
    q_stop = seeds.copy()
    pos_stop, ang_stop = refine_dls(q_stop, targets, 6, 1e-2, *args, 1e-4, 1e-3, 1, 0.3)
    converged = pos_full < 1e-4
    assert converged[:50].mean() > 0.9
    # a row that stopped early is within the stop thresholds, not polished further
    done = (pos_stop < 1e-4) & (ang_stop < 1e-3)
    assert (done == converged).mean() > 0.9
    # a row still over 0.3 m after one step gave up there, and the others went on
    one_step, _ = refine_dls(seeds.copy(), targets, 1, 1e-2, *args)
    gave_up = one_step > 0.3
    assert gave_up[50:].any() and not gave_up[:50].any()
    np.testing.assert_allclose(pos_stop[gave_up], one_step[gave_up])
    np.testing.assert_allclose(pos_stop[~gave_up & ~done], pos_full[~gave_up & ~done])


def test_flow_solver_api(tiny_flow, pose):
    _, T = pose
    res = FlowSolver(tiny_flow, oversample=4.0, refine_steps=8).solve(T, 50, seed=0)
    assert res.q_rad.shape[1] == 7 and len(res) <= 50
    assert len(res.position_error_m) == len(res) == len(res.angle_error_rad)
    with pytest.raises(PruneEvalError, match="4x4"):
        FlowSolver(tiny_flow).solve(np.eye(3), 5)


def test_flow_solver_batches_poses(tiny_flow, robot):
    q_true = robot.sample(5, np.random.default_rng(8))
    T = robot.tcp_pose(q_true)
    solver = FlowSolver(tiny_flow, oversample=4.0, refine_steps=8)
    # 400 draws a pose: all five poses share one call of the flow
    results = solver.solve_poses(T, 100, seed=2)
    assert len(results) == 5 and sum(len(r) for r in results) > 0
    for T_k, res in zip(T, results):
        assert len(res) <= 100
        if len(res):
            np.testing.assert_allclose(robot.tcp_pose(res.q_rad)[:, :3, 3], np.tile(T_k[:3, 3], (len(res), 1)), atol=1e-3)
    with pytest.raises(PruneEvalError, match="4x4"):
        solver.solve_poses(T[:, :3], 10)


def test_tracik_solves_a_reachable_pose(robot, pose):
    _, T = pose
    res = TracIKSolver(timeout_s=0.02).solve(T, 3, seed=0)
    assert len(res) >= 1
    assert (res.position_error_m < 1e-4).all()
    with pytest.raises(PruneEvalError, match="rotation"):
        TracIKSolver().solve(np.diag([1.0, 1.0, -1.0, 1.0]), 1)


def test_dls_solver_gives_the_same_distinct_solutions_for_the_same_seed(robot, pose):
    _, T = pose
    solver = DLSSolver(robot=robot)
    res = solver.solve(T, 16, seed=4)
    assert 2 <= len(res) <= 16
    assert (res.position_error_m < POSITION_TOLERANCE_M).all() and (res.angle_error_rad < ANGLE_TOLERANCE_RAD).all()
    np.testing.assert_allclose(robot.tcp_pose(res.q_rad)[:, :3, 3], np.tile(T[:3, 3], (len(res), 1)), atol=1e-3)
    assert robot.within_limits(res.q_rad).all()
    assert len(drop_duplicates(res.q_rad)) == len(res)
    np.testing.assert_array_equal(solver.solve(T, 16, seed=4).q_rad, res.q_rad)
    assert not np.array_equal(solver.solve(T, 16, seed=5).q_rad[:1], res.q_rad[:1])
    with pytest.raises(PruneEvalError, match="rotation"):
        solver.solve(np.diag([1.0, 1.0, -1.0, 1.0]), 1)


def test_free_ik_farthest_from_limits_picks_the_roomiest_free_solution(robot, pose):
    _, T_base_tcp = pose
    T_world_base = np.eye(4)
    T_world_base[:3, 3] = [-0.6, 0.0, 0.0]
    T_world_tcp = T_world_base @ T_base_tcp
    far_post = World(np.array([[1.5, 1.5, 0.0, 1.5, 1.5, 1.0, 0.05, 0.05]]))
    checker = CollisionChecker(far_post, T_world_base)
    q = free_ik_farthest_from_limits(checker, T_world_tcp, seed=2, robot=robot)
    every = DLSSolver(robot=robot).solve(T_base_tcp, 64, seed=2).q_rad
    free = every[checker.valid(every)]
    assert len(free) > 1
    assert checker.valid(q[None])[0]
    np.testing.assert_allclose(robot.tcp_pose(q)[0][:3, 3], T_base_tcp[:3, 3], atol=1e-3)
    assert robot.limit_margin_rad(q)[0] == pytest.approx(robot.limit_margin_rad(free).max())
    # a post through the TCP position leaves no free solution
    p = T_world_tcp[:3, 3]
    post = World(np.array([[p[0], p[1], 0.0, p[0], p[1], p[2] + 0.3, 0.05, 0.05]]))
    assert free_ik_farthest_from_limits(CollisionChecker(post, T_world_base), T_world_tcp, seed=2, robot=robot) is None


def test_reference_set_spans_the_self_motion(robot, pose):
    q_true, T = pose
    ref = reference_set(T, step_rad=np.deg2rad(4), seed=0)
    assert len(ref) > 20
    np.testing.assert_allclose(robot.tcp_pose(ref)[:, :3, 3], np.tile(T[:3, 3], (len(ref), 1)), atol=1e-3)
    assert np.ptp(ref[:, 6]) > 1.0
    assert np.linalg.norm(ref - q_true, axis=1).min() < 0.15
    assert coverage(ref, ref) == 1.0
    assert coverage(ref, ref[:1], within_rad=1e-9) == pytest.approx(1 / len(ref))
    assert coverage(ref, np.zeros((0, 7))) == 0.0


def test_train_ik_command(tmp_path):
    runner = CliRunner()
    out = tmp_path / "f.pt"
    args = ["train-ik", "-o", str(out), "--steps", "20", "--couplings", "2", "--hidden", "16", "--batch", "64",
            "--threads", "1"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert out.exists() and out.with_suffix(".json").exists() and out.with_suffix(".log.jsonl").exists()
    assert isinstance(load_flow(out), IKFlow)
    r = runner.invoke(app, args)
    assert r.exit_code == 1 and "--overwrite" in r.output
    r = runner.invoke(app, ["train-ik", "-o", str(tmp_path / "f.bin")])
    assert r.exit_code == 1 and ".pt" in r.output
    # on from the weights: the architecture comes from them, the old card is kept
    on = tmp_path / "g.pt"
    r = runner.invoke(app, ["train-ik", "--init", str(out), "-o", str(on), "--steps", "10", "--batch", "64",
                            "--threads", "1", "--lr", "1e-4"])
    assert r.exit_code == 0, r.output
    card = json.loads(on.with_suffix(".json").read_text())
    assert card["config"]["couplings"] == 2 and card["config"]["hidden"] == 16
    assert card["card"]["steps"] == 10 and card["card"]["continued_from"]["steps"] == 20
    import torch

    before, after = load_flow(out).model.state_dict(), load_flow(on).model.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    r = runner.invoke(app, ["train-ik", "--init", str(tmp_path / "none.pt"), "-o", str(tmp_path / "h.pt")])
    assert r.exit_code == 1 and "none.pt" in r.output


def test_analytic_solutions_are_exact_diverse_and_cover_the_numerical_sweep(robot, pose):
    """frankik's closed form through our frames: every solution reaches the pruner's TCP pose to
    far below the tolerances and stays in our limits; the solutions spread over the self-motion
    (they cover the numerical q7 sweep, and their own dense sweep); two seeds give other sets, one
    seed the same set again."""
    from prune_eval.ik.analytic import AnalyticSolver

    q_true, T = pose
    solver = AnalyticSolver(robot)
    res = solver.solve(T, 400, seed=0)
    assert len(res) > 50
    T_got = robot.tcp_pose(res.q_rad)
    assert np.abs(T_got - T).max() < 1e-9
    assert robot.within_limits(res.q_rad).all() and res.position_error_m.max() < 1e-9
    assert len(drop_duplicates(res.q_rad)) == len(res)
    exact = solver.reference_set(T)
    assert len(exact) >= len(res)
    assert coverage(exact, res.q_rad, within_rad=0.1) >= 0.95
    # the numerical sweep reaches the margin between the real Panda's limits and the URDF's, which
    # frankik keeps out of: most of it, not all
    assert coverage(reference_set(T, seed=0), res.q_rad, within_rad=0.1) > 0.6
    other = solver.solve(T, 400, seed=1)
    assert not np.array_equal(other.q_rad, res.q_rad)
    np.testing.assert_array_equal(solver.solve(T, 400, seed=0).q_rad, res.q_rad)  # a seed repeats its set
    assert len(solver.solve(T, 0)) == 0


def test_a_method_can_take_the_analytic_ik(tiny_dataset):
    """``ik: analytic`` plans with the analytic solver's candidates (no paper method uses it)."""
    from prune_eval.methods import Solvers, method_config, run_trial
    from prune_eval.methods.ik_stage import IKConfig, IKMode
    from prune_eval.trees import load_tree

    config = method_config("holistic", ik=IKConfig(IKMode.ANALYTIC, ik_set=32), **{"planner.timeout_s": 5.0})
    tree = load_tree(tiny_dataset, "t0")
    tried = [run_trial(tree, b, 0, config, Solvers.load(), seed=b, execute_trial=False)[0] for b in range(8)]
    reached = [r for r in tried if r.reachable]
    assert reached and all(r.ik_solutions > 0 for r in reached)
    assert any(r.planning_success for r in reached)
