import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from prune_eval.cli import app
from prune_eval.errors import PruneEvalError
from prune_eval.methods import METHODS, PAPER_METHODS, Failure, method_config
from prune_eval.record import read_recording, text_logs
from prune_eval.report import write_report
from prune_eval.runner import RESULT_COLUMNS, RunConfig, parse_bases, resume, run, trial_keys
from prune_eval.trees import load_tree
from tests.prune_eval.conftest import CUTS, NEIGHBOUR_CUT

FAST = {"ik.ik_set": 48, "poses.n_theta": 6}
COMPARED = ["planning_success", "overall_success", "failure", "ik_solutions", "valid_configs", "theta_rad", "reachable"]


def test_method_table_follows_the_design():
    assert set(PAPER_METHODS) <= set(METHODS) and len(PAPER_METHODS) == 7
    assert METHODS["ompl-rrtc"].two_stage is False and METHODS["vamp-rrtc-pbs"].two_stage is True
    assert METHODS["ae1"].poses.mode.value == "one" and METHODS["ae1"].ik.mode.value == "ikflow"
    assert METHODS["ae2"].poses.mode.value == "circle" and METHODS["ae2"].ik.mode.value == "tracik"
    assert METHODS["ompl-rrtc"].planner.name.value == "ompl" and METHODS["vamp-rrtc"].planner.name.value == "vamp"
    assert METHODS["holistic"].planner.timeout_s == 30.0
    with pytest.raises(PruneEvalError, match="must be one of ompl-rrtc, "):
        method_config("rrt-star")


def test_tree_from_the_dataset(tiny_dataset):
    tree = load_tree(tiny_dataset, "t0", with_leftovers=True)
    # every defined cut is a trial, the one on the neighbour's wood (a branch of this model) too;
    # all three lie on wood the execution world holds
    assert len(tree.cuts) == 3 and tree.truth is not None
    np.testing.assert_allclose([c.position_m for c in tree.cuts], [c["position"] for c in [*CUTS, NEIGHBOUR_CUT]])
    assert tree.cut_on_true_wood.tolist() == [True, True, True]
    # execution: the true tree (its twig included) and the neighbour's branch as modelled
    assert len(tree.planning.capsules) == 8 and len(tree.truth.capsules) == 7 + 2
    assert tree.truth.near(NEIGHBOUR_CUT["position"], 0.0).any()
    assert tree.truth.near(np.array([0.0, 0.25, 1.2]), 0.0).any() and not tree.planning.near(np.array([0.0, 0.25, 1.2]), 0.0).any()
    assert tree.bases().shape == (8, 4, 4)
    from prune_data.errors import DatasetError

    with pytest.raises(DatasetError, match="no tree 'nope'"):  # the dataset's own error, its type kept
        load_tree(tiny_dataset, "nope")


def test_a_run_writes_results_recording_and_latest(tiny_dataset, tmp_path):
    config = RunConfig(method="vamp-rrtc-pbs", dataset=tiny_dataset, bases=(0, 1, 2), workers=1, out=str(tmp_path),
                       record="all")
    run_dir = run(config)
    df = pd.read_parquet(run_dir / "results.parquet")
    assert list(df.columns) == RESULT_COLUMNS
    assert len(df) == len(trial_keys(config)) == 2 * 3 * 3  # trees, bases, every defined cut
    assert set(df["failure"]) <= {f.value for f in Failure}
    assert df["overall_success"].any(), df[["failure", "reachable"]]
    assert (df.loc[df["overall_success"], "failure"] == "none").all()
    # the stage times: within the planning time they make up, and execution's own clock
    planned = df[df["reachable"]]
    stages = planned[["ik_time_s", "cost_time_s", "precheck_time_s", "planner_time_s"]].sum(axis=1)
    assert (stages <= planned["planning_time_s"] + 1e-9).all() and (planned["ik_time_s"] > 0).all()
    executed = df["execution_time_s"].notna()
    assert (df.loc[executed, "execution_wall_s"] > 0).all() and df.loc[~executed, "execution_wall_s"].isna().all()
    assert (tmp_path / "latest").resolve() == run_dir.resolve()
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["dataset_version"] >= 1 and cfg["method"]["name"] == "vamp-rrtc-pbs"
    assert cfg["ik_flow_precision"] in ("bfloat16", "float32")
    entities = read_recording(run_dir / "recording.rrd")
    for e in ("/world", "/world/tree/skeleton", "/world/cuts/0", "/world/candidates/approach", "/world/candidates/cut",
              "/log/trial"):
        assert e in entities, sorted(entities)
    reachable = df[df["reachable"]]
    if reachable["planning_success"].any():
        assert "/world/path" in entities and "/world/robot/spheres" in entities
    logs = text_logs(run_dir / "recording.rrd")
    assert len(logs) == len(df)
    assert all(("success" in t) or ("failure" in t) for t in logs)


def test_resume_finishes_without_redoing(tiny_dataset, tmp_path):
    config = RunConfig(method="holistic", dataset=tiny_dataset, trees=("t0",), bases=(1, 2), workers=1,
                       out=str(tmp_path), overrides=FAST, record="failures")
    run_dir = run(config)
    full = pd.read_parquet(run_dir / "results.parquet")
    lines = (run_dir / "trials.jsonl").read_text().splitlines()
    # a run killed after two trials, in the middle of writing the third line
    (run_dir / "trials.jsonl").write_text("\n".join(lines[:2]) + "\n" + lines[2][:20])
    (run_dir / "results.parquet").unlink()
    done_before = [json.loads(x) for x in lines[:2]]
    again = pd.read_parquet(resume(run_dir) / "results.parquet")
    assert len(again) == len(full)
    journal = [json.loads(x) for x in (run_dir / "trials.jsonl").read_text().splitlines() if x.startswith("{") and x.endswith("}")]
    assert journal[:2] == done_before
    key = ["tree_id", "base_pose", "cut_id"]
    merged = full.merge(again, on=key, suffixes=("_a", "_b"))
    for col in COMPARED:
        pd.testing.assert_series_equal(merged[col + "_a"], merged[col + "_b"], check_names=False)


def test_ray_gives_the_same_trials_as_local(tiny_dataset, tmp_path):
    base = dict(method="holistic", dataset=tiny_dataset, trees=("t1",), bases=(1,), out=str(tmp_path), overrides=FAST,
                record="none")
    local = pd.read_parquet(run(RunConfig(workers=1, **base)) / "results.parquet")
    remote = pd.read_parquet(run(RunConfig(workers=1, executor="ray", **base)) / "results.parquet")
    import ray

    ray.shutdown()
    for col in COMPARED:
        pd.testing.assert_series_equal(local[col], remote[col])


def test_config_errors_list_the_choices(tiny_dataset):
    with pytest.raises(PruneEvalError, match="failures, all, none"):
        RunConfig(method="holistic", dataset=tiny_dataset, record="some")
    with pytest.raises(PruneEvalError, match="local, ray"):
        RunConfig(method="holistic", dataset=tiny_dataset, executor="slurm")
    with pytest.raises(PruneEvalError, match="0-7"):
        RunConfig(method="holistic", dataset=tiny_dataset, bases=(9,))
    with pytest.raises(PruneEvalError, match="wrench, rigid"):
        RunConfig(method="holistic", dataset=tiny_dataset, contact="soft")
    assert parse_bases("0-2,5") == (0, 1, 2, 5)
    with pytest.raises(PruneEvalError, match="--bases"):
        parse_bases("a-b")


def test_cli_run_report_and_view(tiny_dataset, tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["run", "--method", "vamp-rrtc", "--dataset", tiny_dataset, "--bases", "1", "--workers", "1",
                            "--out", str(tmp_path / "runs"), "--record", "all"])
    assert r.exit_code == 0, r.output
    assert "planning success" in r.output
    latest = tmp_path / "runs" / "latest"
    r = runner.invoke(app, ["report", str(latest), "-o", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    for name in ("comparison.png", "failures.png", "report.md", "report.html"):
        assert (tmp_path / "rep" / name).exists()
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "vamp-rrtc" in md
    for section in ("## Provenance", "## Per method", "## Failures", "## Per tree", "## Per base pose",
                    "## Failed trials", "## Runs"):
        assert section in md, section
    df = pd.read_parquet(latest / "results.parquet")
    assert f"| vamp-rrtc | {len(df)} | {int(df['reachable'].sum())}/{len(df)} |" in md  # denominators
    assert "mean over trees" in md and "pooled" in md
    failed = pd.read_csv(tmp_path / "rep" / "failed_trials.csv")
    assert len(failed) == int((df["reachable"] & ~df["overall_success"]).sum()) > 0
    # each listed command opens its trial, and that trial is the failure the table names (the first few:
    # each one writes a recording)
    for _, f in failed.head(3).iterrows():
        argv = f["open in the viewer"].split()
        r = runner.invoke(app, [*argv[1:], "--print"], env={"PRUNE_CACHE": str(tmp_path / "cache")})
        assert r.exit_code == 0 and f"failure {f['failure']}" in r.output.splitlines()[0], r.output
    html_text = (tmp_path / "rep" / "report.html").read_text()
    assert "<style>" in html_text and "overflow-x:auto" in html_text and "name='viewport'" in html_text
    r = runner.invoke(app, ["report", str(latest), "-o", str(tmp_path / "rep")])
    assert r.exit_code == 1 and "--overwrite" in r.output
    r = runner.invoke(app, ["view", str(latest), "--trial", "0", "--print"], env={"PRUNE_CACHE": str(tmp_path / "cache")})
    assert r.exit_code == 0 and "_trial0.rrd" in r.output
    # commands that run as printed: the venv's rerun, a blueprint that opens at the trial, a local web viewer
    import shlex
    import sys

    window, browser = (line.split(":", 1)[1].split("#")[0] for line in r.output.splitlines()[-2:])
    argv = shlex.split(window)
    assert argv[0] == str(Path(sys.executable).parent / "rerun") and Path(argv[0]).exists()
    # a recording of the run made to open at the trial, in the tool's folder, not the run's
    assert Path(argv[1]).name.endswith("_trial0.rrd") and Path(argv[1]).is_relative_to(tmp_path / "cache")
    assert "/at_trial_0" not in read_recording(Path(argv[1]))  # a timeline, not an entity
    assert len(text_logs(Path(argv[1]))) == len(text_logs(latest / "recording.rrd"))
    assert "--serve-web --bind 127.0.0.1" in browser
    r = runner.invoke(app, ["view", str(latest), "--trial", "99", "--print"])
    assert r.exit_code == 1
    r = runner.invoke(app, ["run", "--method", "nope", "--dataset", tiny_dataset])
    assert r.exit_code == 1 and "must be one of" in r.output
    r = runner.invoke(app, ["run", "--dataset", str(tmp_path / "missing.lance")])
    assert r.exit_code == 1 and "missing.lance" in r.output
    # method settings: one clear line for a bad form, an unknown setting (the valid ones listed) or value
    for setting, why in (("ik.mode", "stage.setting=VALUE"), ("ik.newton=3", "valid ones are"),
                         ("planner.fallback=0", "planner.fallback must be at least 1"),
                         ("ik.mode=newton", "'ikflow', 'tracik' or 'analytic'")):
        r = runner.invoke(app, ["run", "--dataset", tiny_dataset, "--set", setting])
        assert r.exit_code == 1 and why in r.output and "Traceback" not in r.output, (setting, r.output)
    r = runner.invoke(app, ["run", "--resume", str(latest), "--set", "ik.ik_set=3"])
    assert r.exit_code == 1 and "drop --set" in r.output


def test_method_settings_from_the_command_line():
    from prune_eval.methods.ik_stage import IKMode
    from prune_eval.runner import parse_settings

    overrides = parse_settings(["ik.mode=analytic", "planner.fallback=3", "executor.reobserve=false",
                                "contact.force_threshold_n=30.5"])
    assert overrides == {"ik.mode": "analytic", "planner.fallback": 3, "executor.reobserve": False,
                         "contact.force_threshold_n": 30.5}
    method = RunConfig(method="holistic-plus", dataset="trees.lance", contact="rigid", overrides=overrides).method_config()
    assert method.ik.mode is IKMode.ANALYTIC and method.planner.fallback == 3 and not method.executor.reobserve
    # the run's contact rule and the setting of the same stage both hold
    assert method.contact.rule.value == "rigid" and method.contact.force_threshold_n == 30.5


def test_report_numbers_match_the_results(tiny_dataset, tmp_path):
    run_dir = run(RunConfig(method="vamp-rrtc", dataset=tiny_dataset, bases=(1, 2), workers=1, out=str(tmp_path),
                            record="none"))
    summary = write_report([run_dir], tmp_path / "rep")
    df = pd.read_parquet(run_dir / "results.parquet")
    reach = df[df["reachable"]]
    assert summary["vamp-rrtc"]["trials"] == len(reach)
    assert summary["vamp-rrtc"]["overall_success"] == pytest.approx(reach["overall_success"].mean())
    assert np.isfinite(summary["vamp-rrtc"]["planning_success"])
    from prune_eval.report import stage_times_table

    times = stage_times_table(df).iloc[0]
    assert times["IK median s"] == pytest.approx(round(float(reach["ik_time_s"].median()), 4))
    assert times["planner median s"] == pytest.approx(round(float(reach["planner_time_s"].median()), 4))
    assert "## Time per stage" in (tmp_path / "rep" / "report.md").read_text()


def test_report_pools_only_runs_of_one_dataset_version_and_config(tiny_dataset, tmp_path):
    from prune_data.dataset import write_records
    from tests.prune_eval.conftest import tree_record

    ds = tmp_path / "ds.lance"
    import shutil

    shutil.copytree(tiny_dataset, ds)
    base = dict(method="vamp-rrtc", trees=("t0",), bases=(1,), workers=1, out=str(tmp_path / "runs"), record="none")
    a = run(RunConfig(dataset=str(ds), **base))
    b = run(RunConfig(dataset=str(ds), **base))  # the same version and config: pooled with a
    write_records(ds, [tree_record("t0")], message="v2", properties={"tool": "test"})
    c = run(RunConfig(dataset=str(ds), **base))  # a new version: a row of its own
    summary = write_report([a, b, c], tmp_path / "rep")
    assert len(summary) == 2 and all(k.startswith("vamp-rrtc (") for k in summary), list(summary)
    (v1,) = [k for k in summary if "@1," in k]
    assert summary[v1]["trials"] == 2 * summary[next(k for k in summary if k != v1)]["trials"]
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "'pooled' shares count the reachable trials of a row" in text and "mean over trees" in text
    one = write_report([a, b], tmp_path / "rep2")
    assert list(one) == ["vamp-rrtc"]
    assert one["vamp-rrtc"]["overall_success_mean_trees"] == pytest.approx(one["vamp-rrtc"]["overall_success"])


def test_a_report_keeps_the_contact_rules_apart(tiny_dataset, tmp_path):
    base = dict(method="vamp-rrtc-pbs", dataset=tiny_dataset, trees=("t0",), bases=(1,), workers=1,
                out=str(tmp_path / "runs"), record="none")
    wrench, rigid = run(RunConfig(**base)), run(RunConfig(contact="rigid", **base))
    assert json.loads((rigid / "config.json").read_text())["method"]["contact"]["rule"] == "rigid"
    summary = write_report([wrench, rigid], tmp_path / "rep")
    assert list(summary) == ["vamp-rrtc-pbs wrench", "vamp-rrtc-pbs rigid"] or \
        list(summary) == ["vamp-rrtc-pbs rigid", "vamp-rrtc-pbs wrench"]
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "## Contacts" in text and "collisions on pliable_branch" in text
    df = pd.read_parquet(wrench / "results.parquet")
    executed = df[df["execution_time_s"].notna()]
    assert set(df["touched_part"]) <= {"none", "pliable_branch", "rigid_wood", "ground", "stand", "self"}
    assert (executed["max_contact_force_n"] >= 0).all()


def test_the_ground_is_the_scans_not_the_lowest_vertex():
    """The skeleton's lowest vertex sits above the ground by the segmentation's ground band: the
    evaluator takes the ground from the scan's not-tree points below the tree."""
    from prune_eval.trees import ground_z_m, tree_from_row

    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(-1, 1, (500, 2)), rng.normal(0.0, 0.003, 500)])
    trunk = np.column_stack([rng.normal(0, 0.02, (300, 2)), rng.uniform(0.06, 1.5, 300)])
    row = {"tree_id": "t", "cuts": [], "skeleton_xyz": np.array([[0, 0, 0.06], [0, 0, 1.5]]),
           "skeleton_parent": np.array([-1, 0]), "skeleton_radius": np.array([0.03, 0.02]),
           "before_xyz": np.vstack([ground, trunk]), "before_label": np.r_[np.full(500, 255), np.zeros(300)].astype(np.uint8)}
    assert abs(ground_z_m(row)) < 0.01
    assert abs(tree_from_row(row).planning.ground_z_m) < 0.01
    assert ground_z_m({**row, "before_xyz": None}) == pytest.approx(0.06)  # a model: its lowest vertex


def test_a_cut_off_the_true_wood_is_a_trial_that_fails_as_missed_cut(tiny_dataset):
    """The truth never chooses the trials: a cut the dataset defined in mid-air (a reconstruction
    or cut-defining error) is planned and executed like any other, and fails as missed_cut."""
    from prune_data.dataset import read_tree
    from prune_eval.methods import Solvers, run_trial
    from prune_eval.trees import tree_from_row

    row = read_tree(tiny_dataset, "t0")
    air = {"position": [0.25, -0.3, 1.25], "normal": [0.0, 1.0, 0.0], "radius": 0.008, "vertex": 4, "source": "test"}
    row["cuts"] = [*row["cuts"], air]
    tree = tree_from_row(row)
    assert tree.cut_on_true_wood.tolist() == [True, True, True, False]
    k = len(tree.cuts) - 1
    results = [run_trial(tree, b, k, METHODS["holistic"], Solvers.load(), seed=b)[0] for b in range(8)]
    assert all(r.cut_on_true_wood is False for r in results)
    executed = [r for r in results if r.planning_success]
    assert executed, [r.failure for r in results]
    assert all(not r.overall_success for r in results)
    assert any(r.failure is Failure.MISSED_CUT for r in executed)
