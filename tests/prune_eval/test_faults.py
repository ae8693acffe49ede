"""The fault suite of ``prune-eval``: settings checked before any work, resumes that are what they
claim, locked run folders, journals that survive garbage, failing trials recorded, workers that
die with their run, and outputs that follow the ownership rule."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest

from prune_eval.cli import app
from prune_eval.errors import RunStateError
from prune_eval.methods import Failure, TrialResult, method_config
from prune_eval.runner import RunConfig, _execute, locked, resume, run
from tests.faults import invoke, refused, snapshot

ROOT = Path(__file__).resolve().parents[2]
FAST = {"ik.ik_set": 48, "poses.n_theta": 6}


def _config(dataset, out, **kw):
    base = dict(method="holistic", dataset=dataset, trees=("t0",), bases=(1, 2), workers=1, out=str(out),
                overrides=FAST, record="none")
    return RunConfig(**{**base, **kw})


@pytest.mark.parametrize("args,needle", [
    (["--method", "magic"], "must be one of ompl-rrtc"),
    (["--max-cuts", "-1"], "--max-cuts"),
    (["--bases", "9"], "--bases must be indices 0-7"),
    (["--bases", "1-2-3"], "--bases must look like"),
    (["--timeout", "nan"], "--timeout"),
    (["--workers", "0"], "--workers"),
    (["--record", "some"], "--record must be one of"),
    (["--executor", "slurm"], "--executor must be one of"),
    (["--trees", "t0,a/b"], "is invalid"),
    (["--force"], "--force goes with --resume"),
    (["--ik-weights", "/no/such.pt"], "no such IK weights file"),
])
def test_run_settings_are_checked_before_the_example_is_made(tmp_path, monkeypatch, args, needle):
    monkeypatch.setenv("PRUNE_CACHE", str(tmp_path / "cache"))
    refused(invoke(app, ["run", *args, "--out", tmp_path / "runs"]), needle)
    assert not (tmp_path / "cache").exists() and not (tmp_path / "runs").exists()


def test_bad_ik_weights_and_a_file_as_out_are_one_line(tiny_dataset, tmp_path):
    (tmp_path / "w.pt").write_bytes(b"\x80\x04not a torch file")
    refused(invoke(app, ["run", "--dataset", tiny_dataset, "--ik-weights", tmp_path / "w.pt", "--out", tmp_path / "r"]),
            "w.pt", "not IK flow weights")
    assert not (tmp_path / "r").exists()
    (tmp_path / "f").write_text("x")
    refused(invoke(app, ["run", "--dataset", tiny_dataset, "--out", tmp_path / "f"]), "must be a folder")


def test_resume_refuses_flags_that_change_the_run(tmp_path):
    for flags in (["--method", "ae1"], ["--bases", "0-3"], ["--seed", "4"], ["--dataset", "x.lance"]):
        refused(invoke(app, ["run", "--resume", tmp_path, *flags]), "drop", flags[0])


def test_resume_through_latest_and_two_resumes_at_once(tiny_dataset, tmp_path):
    run_dir = run(_config(tiny_dataset, tmp_path))
    latest = tmp_path / "latest"
    assert os.readlink(latest) == run_dir.name
    assert resume(latest) == run_dir  # the link is followed, not resumed as a folder of its own
    assert os.readlink(latest) == run_dir.name
    with locked(run_dir):
        with pytest.raises(RunStateError, match="in use by prune-eval pid"):
            resume(run_dir)
        refused(invoke(app, ["run", "--resume", latest]), "in use")
    assert len(pd.read_parquet(run_dir / "results.parquet")) == 6  # 3 defined cuts (the neighbour's too), 2 bases


def test_a_journal_with_garbage_resumes_and_names_what_it_dropped(tiny_dataset, tmp_path):
    run_dir = run(_config(tiny_dataset, tmp_path))
    full = pd.read_parquet(run_dir / "results.parquet")
    lines = (run_dir / "trials.jsonl").read_text().splitlines()
    broken = [lines[0], "garbage {", lines[1], "42", lines[0], lines[2][:30]]  # bad, not a record, twice, cut short
    (run_dir / "trials.jsonl").write_text("\n".join(broken))
    notices = []
    resume(run_dir, notices=notices)
    assert [n.split("line ")[1].split(":")[0] for n in notices] == ["2", "4", "5", "6"], notices
    assert "not a trial record" in notices[0] and "cut short" in notices[-1]
    again = pd.read_parquet(run_dir / "results.parquet")
    assert len(again) == len(full) == 6 and not again.duplicated(["tree_id", "base_pose", "cut_id"]).any()
    dropped = [json.loads(x) for x in (run_dir / "trials.dropped.jsonl").read_text().splitlines()]
    assert [d["line"] for d in dropped] == [2, 4, 5, 6] and dropped[0]["text"] == "garbage {"
    assert all(x.startswith("{") for x in (run_dir / "trials.jsonl").read_text().splitlines())


def test_a_resume_runs_the_method_and_dataset_version_the_run_started_with(tiny_dataset, tmp_path):
    from prune_data.dataset import write_records
    from tests.prune_eval.conftest import tree_record

    ds = tmp_path / "ds.lance"
    shutil.copytree(tiny_dataset, ds)
    run_dir = run(_config(str(ds), tmp_path / "runs", trees=()))
    (run_dir / "trials.jsonl").write_text("")  # as if killed before any trial finished
    # a new version without tree t1 appears meanwhile: the run still reads the version it pinned
    write_records(ds, [tree_record("t0")], message="only t0", properties={"tool": "test"}, replace_all=True)
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["dataset_ref"].endswith("ds.lance@1")
    # a method that differs from the run's is refused, unless forced (and then recorded)
    changed = dict(cfg, method={**cfg["method"], "poses": {**cfg["method"]["poses"], "n_theta": 3}})
    (run_dir / "config.json").write_text(json.dumps(changed))
    with pytest.raises(RunStateError, match="differs in poses.n_theta"):
        resume(run_dir)
    resume(run_dir, force=True)
    df = pd.read_parquet(run_dir / "results.parquet")
    assert set(df["tree_id"]) == {"t0", "t1"} and (df["dataset_version"] == 1).all()
    record = json.loads((run_dir / "config.json").read_text())["resumes"][-1]
    assert record["forced"] and "poses.n_theta" in record["differences"][0]


def _trial_failing_on_cut_0(ref, tree_id, base, cut, config, seed, record, ik_weights):
    if cut == 0:
        raise RuntimeError(f"no luck with {tree_id} cut {cut}")
    return TrialResult(tree_id, base, cut, config.name, seed, failure=Failure.COLLISION).row(), None


@pytest.mark.parametrize("workers", [1, 2])
def test_a_trial_that_raises_is_an_error_row_and_the_others_go_on(tiny_dataset, workers):
    config = _config(tiny_dataset, "unused", workers=workers)
    rows = []
    todo = [("t0", 1, 0), ("t0", 1, 1), ("t0", 2, 0), ("t0", 2, 1)]
    _execute(config, tiny_dataset, todo, method_config("holistic"), lambda row, trace: rows.append(row),
             trial=_trial_failing_on_cut_0)
    by_key = {(r["tree_id"], r["base_pose"], r["cut_id"]): r for r in rows}
    assert sorted(by_key) == sorted(todo)
    assert {by_key[k]["failure"] for k in todo if k[2] == 0} == {"error"}
    assert "RuntimeError: no luck with t0 cut 0" in by_key[("t0", 1, 0)]["error"]
    assert {by_key[k]["failure"] for k in todo if k[2] == 1} == {"collision"}


def test_a_killed_run_takes_its_workers_with_it(tiny_dataset, tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", "from prune_eval.cli import app; app()", "run", "--dataset",
                             tiny_dataset, "--bases", "0-7", "--workers", "2", "--out", str(tmp_path), "--record", "none"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parent = psutil.Process(proc.pid)

    def pool_workers():
        found = []
        for child in parent.children():
            try:  # other children (git, the resource tracker) come and go, some as zombies
                if "spawn_main" in " ".join(child.cmdline()):
                    found.append(child)
            except psutil.Error:
                continue
        return found

    t0 = time.monotonic()
    while len(pool_workers()) < 2:
        assert proc.poll() is None and time.monotonic() - t0 < 120, "the run ended before its workers started"
        time.sleep(0.1)
    workers = pool_workers()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    gone, alive = psutil.wait_procs(workers, timeout=15)
    assert not alive, [p.cmdline() for p in alive]


def test_reports_follow_the_ownership_rule(tiny_dataset, tmp_path):
    run_dir = run(_config(tiny_dataset, tmp_path / "runs"))
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "paper.tex").write_text("keep")
    before = snapshot(tmp_path)
    refused(invoke(app, ["report", run_dir, "-o", tmp_path / "runs", "--overwrite"]), "holds the input")
    refused(invoke(app, ["report", run_dir, "-o", run_dir / "report"]), "inside the input folder")
    refused(invoke(app, ["report", run_dir, "-o", tmp_path / "mine", "--overwrite"]), "not made by this toolchain")
    assert snapshot(tmp_path) == before
    assert invoke(app, ["report", run_dir, "-o", tmp_path / "rep"]).exit_code == 0
    assert invoke(app, ["report", run_dir, "-o", tmp_path / "rep", "--overwrite"]).exit_code == 0
    assert (tmp_path / "rep" / "report.md").exists()


def test_latest_that_is_not_a_link_is_left_alone(tiny_dataset, tmp_path):
    (tmp_path / "latest").mkdir()
    (tmp_path / "latest" / "x").write_text("mine")
    run(_config(tiny_dataset, tmp_path, bases=(1,)))
    assert (tmp_path / "latest" / "x").read_text() == "mine"


def test_train_ik_replaces_only_its_own_weights(tmp_path):
    (tmp_path / "w.pt").write_bytes(b"mine")
    refused(invoke(app, ["train-ik", "-o", tmp_path / "w.pt", "--overwrite", "--steps", "1"]), "not a weights file of the IK flow")
    refused(invoke(app, ["train-ik", "-o", tmp_path / "w.txt", "--steps", "1"]), "written as .pt")
    assert (tmp_path / "w.pt").read_bytes() == b"mine"


def test_a_journal_record_written_from_numpy_values_is_still_a_record():
    """JSON writes numpy flags and indices as 1.0 and 3.0: such a line is a trial, not garbage."""
    from prune_eval.runner import _as_record

    row = _as_record({"tree_id": "t", "base_pose": 3.0, "cut_id": 1, "overall_success": 1.0, "reachable": True})
    assert row["base_pose"] == 3 and isinstance(row["base_pose"], int) and row["overall_success"] is True
    assert _as_record({"tree_id": "t", "base_pose": 2.5, "cut_id": 1, "overall_success": 1, "reachable": 1}) is None
    assert _as_record({"tree_id": 7, "base_pose": 1, "cut_id": 1, "overall_success": 1, "reachable": 1}) is None
    assert _as_record([1, 2]) is None
