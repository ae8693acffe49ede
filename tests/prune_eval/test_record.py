import numpy as np

from prune_eval.methods import TrialTrace
from prune_eval.record import read_recording, text_logs, write_recording
from prune_eval.robot import Q_READY_RAD, load_robot
from prune_eval.runner import _load_trace, _save_trace

T_BASE = np.eye(4)


def _row(i, ok, failure):
    return {"tree_id": "t0", "base_pose": i % 8, "cut_id": i, "method": "holistic", "overall_success": ok,
            "failure": failure}


def _texts(batches, column):
    out = []
    for b in batches:
        for n in b.schema.names:
            if n.endswith(column):
                for v in b.column(n).to_pylist():
                    out.extend(v or [])
    return out


def test_a_failed_trial_shows_its_cause(tmp_path):
    robot = load_robot()
    q_beyond = Q_READY_RAD.copy()
    q_beyond[3] = robot.q_lower_rad[3] - 0.01
    cut = dict(cut_position_m=np.array([0.5, 0.0, 0.6]), cut_normal=np.array([0.0, 1.0, 0.0]), q_start_rad=Q_READY_RAD)
    t = np.linspace(0.0, 1.0, 11)
    traces = {
        0: TrialTrace(T_BASE, **cut, exec_t_s=t, exec_q_rad=np.repeat(Q_READY_RAD[None], 11, axis=0), message="success"),
        1: TrialTrace(T_BASE, **cut, exec_t_s=t, exec_q_rad=np.repeat(Q_READY_RAD[None], 11, axis=0),
                      contact_world_m=np.array([0.4, 0.1, 0.5]), contact_depth_m=0.003, contact_force_n=21.5,
                      contact_text="panda_link5 touched tree 12 (pliable_branch, 21.5 N over 20 N)",
                      touch_world_m=np.array([[0.4, 0.1, 0.5], [0.3, 0.0, 0.5]]), touch_force_n=np.array([21.5, 2.0]),
                      touch_text=np.array(["panda_link5 touched tree 12 (pliable_branch, 21.5 N)",
                                           "pruner touched tree 3 (pliable_branch, 2 N)"]),
                      exec_force_n=np.linspace(0.0, 21.5, 11), message="collision"),
        2: TrialTrace(T_BASE, **cut, exec_t_s=t, exec_q_rad=np.vstack([np.repeat(Q_READY_RAD[None], 10, axis=0),
                                                                        q_beyond]), message="joint_limit"),
        3: TrialTrace(T_BASE, **cut, rejected_q_rad=np.repeat(Q_READY_RAD[None], 2, axis=0), message="invalid_start"),
    }
    rows = [_row(0, True, "none"), _row(1, False, "collision"), _row(2, False, "joint_limit"),
            _row(3, False, "invalid_start")]
    # traces go through their files, as a run's do
    for i, tr in traces.items():
        _save_trace(tmp_path / f"{i}.npz", tr)
        traces[i] = _load_trace(tmp_path / f"{i}.npz")
    assert traces[1].contact_text.startswith("panda_link5 touched tree 12") and traces[1].contact_depth_m == 0.003
    assert traces[1].contact_force_n == 21.5 and traces[1].touch_text[1] == "pruner touched tree 3 (pliable_branch, 2 N)"
    meta = {"run": {"method": "holistic", "bases": [0, 1], "timeout_s": 30.0}, "dataset_ref": "trees.lance@3",
            "seed": 7, "git_sha": "abc123"}
    rrd = write_recording(tmp_path / "recording.rrd", {}, rows, traces, meta=meta)
    e = read_recording(rrd)
    contact = _texts(e["/world/failure/contact"], "Points3D:labels")
    assert contact == ["panda_link5 touched tree 12 (pliable_branch, 21.5 N over 20 N), 3.0 mm deep"]
    assert _texts(e["/world/execution/touches"], "Points3D:labels")[1] == "pruner touched tree 3 (pliable_branch, 2 N)"
    forces = [v for b in e["/force/external_n"] for n in b.schema.names if n.endswith("Scalars:scalars")
              for v in b.column(n).to_pylist()]
    assert max(max(v) for v in forces) == 21.5
    robot_labels = _texts(e["/world/failure/robot"], "Points3D:labels")
    assert any(label.startswith("panda_link5 touched tree 12") for label in robot_labels)
    assert "the start configuration collides" in robot_labels
    assert any("panda_joint4 at" in label for label in robot_labels)
    logs = text_logs(rrd)
    assert "beyond its limit: panda_joint4" in logs[2]
    assert "/world/candidates/rejected/1" in e and "/world/cut_current" in e and "/world/base/axes" in e
    meta_text = _texts(e["/meta"], "TextDocument:text")[0]
    assert "trees.lance@3" in meta_text and "abc123" in meta_text and "seed: `7`" in meta_text
    # every trial's execution in a span of its own on one timeline
    times = []
    for b in e["/world/execution/tcp"]:
        if "execution" in b.schema.names:
            times.extend(b.column("execution").to_pylist())
    ns = sorted(int(getattr(v, "value", v)) if not hasattr(v, "total_seconds") else int(v.total_seconds() * 1e9)
                for v in times)
    assert len(ns) == 33 and len(set(ns)) == 33 and ns[-1] >= 2.9e9
    # it opens on a timeline of one step, the first failed trial (or the trial asked for)
    def steps(rrd_path, timeline):
        out = {}
        for b in read_recording(rrd_path)["/log/trial"]:
            if timeline in b.schema.names:
                for t, text in zip(b.column(timeline).to_pylist(), b.column("TextLog:text").to_pylist()):
                    if t is not None:
                        out[int(t)] = text[0]
        return out
    first = steps(rrd, "first_failed")
    assert list(first) == [0] and first[0].startswith("trial 1:")
    again = write_recording(tmp_path / "at2.rrd", {}, rows, traces, meta=meta, open_at=2)
    shown = steps(again, "at_trial_2")
    assert list(shown) == [0] and shown[0].startswith("trial 2:")
