"""Rerun recordings of a run: the trees and cuts, and per trial the candidates, choice, path and execution.

Takes trees, result rows and trial traces; gives ``recording.rrd`` in the entity layout of
DESIGN.md: ``world`` (right-handed, z up); on the ``trial`` timeline, ``world/tree/skeleton``,
``world/tree/cylinders`` and ``world/cuts/<id>`` (logged when the trial's tree changes, so every
trial shows its own tree), ``world/candidates/approach`` and ``world/candidates/cut`` (TCP
positions and approach axes, green free and red colliding, as the paper's Figure 1c),
``world/candidates/rejected/<k>`` (a few colliding IK solutions), ``world/robot/spheres`` (the
chosen configuration as the checker's spheres), ``world/path`` (the TCP along the planned path),
``world/base`` (the base pose's axes), ``world/cut_current`` (the trial's cut, yellow),
``world/failure/robot`` (the robot where it failed: at the contact, beyond a joint limit, or the
colliding start) and ``world/failure/contact`` (the contact point, both bodies and the depth), and
``log/trial`` (a ``TextLog`` with the outcome, the failure type and its cause); execution samples
under ``world/execution/tcp`` on the ``execution`` timeline, where each trial has its own span;
``meta`` (the run's method, dataset version, seed, git and versions). The blueprint opens a 3-D
view of ``world`` beside the trial log, on the first failed trial (the one-step ``first_failed``
timeline).
``read_recording`` is the one helper that reads a recording back (rerun's reading API moves
between releases).

Usage::

    write_recording(run_dir / "recording.rrd", trees, rows, traces)
    entities = read_recording(run_dir / "recording.rrd")      # {entity path: [record batches]}
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from prune_eval.robot import load_robot
from prune_eval.spheres import load_spheres

GREEN = (40, 200, 60)
RED = (220, 40, 40)


def _tcp_path(robot, path_rad: np.ndarray, T_world_base: np.ndarray, per_segment: int = 8) -> np.ndarray:
    if len(path_rad) < 2:
        return robot.tcp_pose(path_rad, T_world_base)[:, :3, 3] if len(path_rad) else np.zeros((0, 3))
    t = np.linspace(0, 1, per_segment, endpoint=False)
    dense = np.vstack([a + t[:, None] * (b - a) for a, b in zip(path_rad[:-1], path_rad[1:])] + [path_rad[-1:]])
    return robot.tcp_pose(dense, T_world_base)[:, :3, 3]


class _Tracked:
    """A recording stream that remembers the entities it logged, so that they can be cleared one by
    one (rerun deprecates recursive clears)."""

    def __init__(self, rec, rr) -> None:
        self.rec, self.rr, self.entities = rec, rr, set()

    def log(self, entity: str, data) -> None:
        self.entities.add(entity)
        self.rec.log(entity, data)

    def clear(self) -> None:
        for entity in sorted(self.entities):
            self.rec.log(entity, self.rr.Clear(recursive=False))
        self.entities.clear()


def _log_tree(rec: _Tracked, rr, tree) -> None:
    caps = tree.planning.capsules
    rec.clear()
    rec.log("world/tree/skeleton", rr.LineStrips3D(caps[:, :6].reshape(-1, 2, 3), colors=(139, 90, 43)))
    mid = (caps[:, :3] + caps[:, 3:6]) / 2
    rec.log("world/tree/cylinders", rr.Points3D(mid, radii=np.maximum(caps[:, 6], caps[:, 7]), colors=(160, 110, 60)))
    if tree.truth is not None:
        t = tree.truth.capsules
        rec.log("world/tree/truth", rr.LineStrips3D(t[:, :6].reshape(-1, 2, 3), colors=(90, 160, 90)))
    if len(tree.leftover_points_m):
        rec.log("world/tree/points", rr.Points3D(tree.leftover_points_m, radii=0.005, colors=(200, 200, 0)))
    for k, cut in enumerate(tree.cuts):
        rec.log(f"world/cuts/{k}", rr.Arrows3D(origins=[cut.position_m], vectors=[0.06 * cut.normal],
                                               colors=(255, 0, 255), labels=[f"cut {k}"]))


def _poses(rec, rr, entity: str, T: np.ndarray, valid: np.ndarray) -> None:
    if len(T) == 0:
        return
    colors = np.where(np.asarray(valid)[:, None], GREEN, RED).astype(np.uint8)
    rec.log(entity, rr.Arrows3D(origins=T[:, :3, 3], vectors=0.04 * T[:, :3, 2], colors=colors))


YELLOW = (255, 210, 0)
EXEC_GAP_S = 1.0
"""Seconds of the ``execution`` timeline between one trial's execution and the next."""


FOCUS_TIMELINE = "first_failed"
"""The timeline a recording opens on: one step, the first failed trial."""


def focus_timeline(trial: int | None) -> str:
    """The name of the timeline a recording opens on: ``first_failed``, or ``at_trial_<N>`` for a
    recording made to open at trial N (:func:`write_recording`'s ``open_at``)."""
    return FOCUS_TIMELINE if trial is None else f"at_trial_{trial}"


def blueprint(timeline: str = FOCUS_TIMELINE):
    """The layout: a 3-D view of ``world``, the trial log and the run's metadata, on ``timeline``.

    That timeline holds one step, the trial to open at, so the viewer shows it whether it opens a
    recording paused at the start (rerun 0.41, told so here) or plays it to the end (0.46, whose
    blueprint has no play state; a time selection did not hold it either). Rerun's blueprint has no
    field for the time cursor."""
    import inspect

    import rerun.blueprint as rrb

    paused = {"play_state": "paused"} if "play_state" in inspect.signature(rrb.TimePanel.__init__).parameters else {}
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial3DView(origin="world", name="trial"),
                       rrb.Vertical(rrb.TextLogView(origin="log", name="outcome"),
                                    rrb.TimeSeriesView(origin="force", name="external force, N (execution timeline)"),
                                    rrb.TextDocumentView(origin="meta", name="run")),
                       column_shares=[3, 1]),
        rrb.TimePanel(timeline=timeline, **paused),
        collapse_panels=True)


def focused(rows: list[dict], open_at: int | None) -> list[int]:
    """The trial on the timeline a recording opens on: the first failed one (none when every
    trial succeeded), or trial ``open_at``."""
    if open_at is None:
        return [i for i, r in enumerate(rows) if not r["overall_success"]][:1]
    return [open_at]


def _meta_markdown(meta: dict) -> str:
    lines = [f"# {meta.get('run', {}).get('method', '')} on {meta.get('dataset_ref', '')}", ""]
    for key in ("dataset_ref", "seed", "git_sha", "started", "finished", "ik_flow_precision"):
        if key in meta:
            lines.append(f"- {key}: `{meta[key]}`")
    versions = meta.get("versions") or {}
    if versions:
        lines.append("- versions: " + ", ".join(f"{k} {v}" for k, v in versions.items() if v))
    run = meta.get("run") or {}
    if run:
        lines.append("- run: " + ", ".join(f"{k}={run[k]}" for k in ("bases", "timeout_s", "contact", "record", "max_cuts")
                                           if k in run))
    return "\n".join(lines)


def _robot(rec, rr, entity: str, robot, spheres, q: np.ndarray, T_world_base: np.ndarray, rgb, label: str = "") -> None:
    frames = robot.fk(q, T_world_base)[0]
    rec.log(entity, rr.Points3D(spheres.world(frames), radii=spheres.radius_m, colors=rgb,
                                labels=[label] if label else None, show_labels=bool(label)))


def _limit_text(robot, q: np.ndarray) -> str:
    """The joints of ``q`` beyond their limits, named, with the limit."""
    out = []
    for j, name in enumerate(robot.joint_names):
        lo, hi = robot.q_lower_rad[j], robot.q_upper_rad[j]
        if q[j] < lo or q[j] > hi:
            out.append(f"{name} at {q[j]:.3f} rad, limit {lo if q[j] < lo else hi:.3f}")
    return "; ".join(out)


def write_recording(path: Path, trees: dict, rows: list[dict], traces: dict, *, application_id: str = "prune-eval",
                    recording_id: str | None = None, meta: dict | None = None, open_at: int | None = None) -> Path:
    """Write the run's recording (atomically); ``traces`` maps trial index to ``TrialTrace``;
    ``meta`` is the run's ``config.json`` (method, dataset version, seed, git, versions).

    Besides the ``trial`` timeline, the trial of :func:`focused` is on the timeline the recording
    opens on (:func:`focus_timeline`): it opens on the first failed trial, or on trial ``open_at``.
    """
    import rerun as rr

    robot, spheres = load_robot(), load_spheres()
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.save(str(tmp))
    focus = {i: k for k, i in enumerate(focused(rows, open_at))}
    timeline = focus_timeline(open_at)
    rec.send_blueprint(blueprint(timeline))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if meta:
        rec.send_recording_name(f"{meta.get('run', {}).get('method', '')} on {meta.get('dataset_ref', '')}")
        rec.log("meta", rr.TextDocument(_meta_markdown(meta), media_type=rr.MediaType.MARKDOWN), static=True)
    current_tree = focus_tree = None
    shown, tree_shown = _Tracked(rec, rr), _Tracked(rec, rr)  # what a trial drew; what its tree drew
    exec_offset_s = 0.0

    def at_trial(i: int) -> None:
        rec.reset_time()
        rec.set_time("trial", sequence=i)
        if i in focus:
            rec.set_time(timeline, sequence=focus[i])

    for i, row in enumerate(rows):
        at_trial(i)
        # the tree again where the trial's own timelines last showed another one
        if row["tree_id"] in trees and (row["tree_id"] != current_tree or (i in focus and row["tree_id"] != focus_tree)):
            current_tree = row["tree_id"]
            focus_tree = current_tree if i in focus else focus_tree
            _log_tree(tree_shown, rr, trees[current_tree])
        trace = traces.get(i)
        ok = bool(row["overall_success"])
        level = "INFO" if ok else "WARN"
        text = (f"trial {i}: {row['method']} tree {row['tree_id']} base {row['base_pose']} cut {row['cut_id']}: "
                f"{'success' if ok else 'failure ' + row['failure']}")
        if trace is not None and trace.message and trace.message not in ("success", row["failure"]):
            text += f" - {trace.message}"
        shown.clear()
        if trace is None:
            rec.log("log/trial", rr.TextLog(text, level=level))
            continue
        T_base = trace.T_world_base
        shown.log("world/base", rr.Transform3D(translation=T_base[:3, 3], mat3x3=T_base[:3, :3]))
        shown.log("world/base/axes", rr.Arrows3D(origins=np.zeros((3, 3)), vectors=0.25 * np.eye(3),
                                               colors=[(230, 40, 40), (40, 200, 40), (40, 80, 230)],
                                               labels=[f"base {row['base_pose']}", "", ""]))
        if np.isfinite(trace.cut_position_m).all():
            shown.log("world/cut_current", rr.Arrows3D(origins=[trace.cut_position_m], vectors=[0.12 * trace.cut_normal],
                                                     colors=YELLOW, radii=0.006, labels=[f"cut {row['cut_id']}"]))
        _poses(shown, rr, "world/candidates/approach", trace.approach_poses, trace.approach_valid)
        _poses(shown, rr, "world/candidates/cut", trace.cut_poses, trace.cut_valid)
        for k, q in enumerate(trace.rejected_q_rad):
            _robot(shown, rr, f"world/candidates/rejected/{k}", robot, spheres, q, T_base, (230, 120, 120))
        if trace.q_chosen is not None:
            _robot(shown, rr, "world/robot/spheres", robot, spheres, trace.q_chosen, T_base, (90, 140, 230))
        if len(trace.path_rad):
            shown.log("world/path", rr.LineStrips3D([_tcp_path(robot, trace.path_rad, T_base)], colors=(30, 120, 255)))
        if row["failure"] == "invalid_start" and np.isfinite(trace.q_start_rad).all():
            _robot(shown, rr, "world/failure/robot", robot, spheres, trace.q_start_rad, T_base, RED,
                   "the start configuration collides")
        if len(trace.exec_q_rad):
            q_last = trace.exec_q_rad[-1]
            if not ok:
                limits = _limit_text(robot, q_last)
                label = trace.contact_text or limits or row["failure"]
                _robot(shown, rr, "world/failure/robot", robot, spheres, q_last, T_base, RED, label)
                if limits:
                    text += f" - beyond its limit: {limits}"
            if np.isfinite(trace.contact_world_m).all():
                shown.log("world/failure/contact", rr.Points3D([trace.contact_world_m], radii=0.015, colors=YELLOW,
                                                             labels=[f"{trace.contact_text}, "
                                                                     f"{trace.contact_depth_m * 1000:.1f} mm deep"]))
            if len(trace.seen_world_m):
                shown.log("world/execution/seen", rr.Points3D(trace.seen_world_m, radii=0.01, colors=(0, 200, 255),
                                                            labels=["seen by the in-hand camera, not in the model"]
                                                            + [""] * (len(trace.seen_world_m) - 1)))
            if len(trace.touch_force_n):
                # every touch at its largest force: the pliable branches pushed on the way
                shown.log("world/execution/touches", rr.Points3D(trace.touch_world_m, radii=0.01, colors=(255, 120, 200),
                                                               labels=[str(t) for t in trace.touch_text],
                                                               show_labels=True))
            tcp = robot.tcp_pose(trace.exec_q_rad, T_base)[:, :3, 3]
            step = max(1, len(tcp) // 200)
            # one timeline for every trial's execution, each in a span of its own, so none restarts it
            for k in range(0, len(tcp), step):
                rec.reset_time()
                rec.set_time("execution", duration=exec_offset_s + float(trace.exec_t_s[k]))
                rec.log("world/execution/tcp", rr.Points3D(tcp[k:k + 1], radii=0.008, colors=(255, 160, 0)))
                if len(trace.exec_force_n) == len(tcp):
                    rec.log("force/external_n", rr.Scalars(float(np.max(trace.exec_force_n[k:k + step]))))
            exec_offset_s += float(trace.exec_t_s[-1]) + EXEC_GAP_S
            at_trial(i)
            shown.log("world/execution/trace", rr.LineStrips3D([tcp], colors=(255, 160, 0)))
        rec.log("log/trial", rr.TextLog(text, level=level))
    rec.flush()
    rec.disconnect()  # closes the file sink
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    tmp.replace(path)
    return path


def read_recording(path: Path) -> dict[str, list]:
    """Entity path -> record batches of every chunk logged there (blueprint excluded)."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(str(path)).stream():
        out.setdefault(str(chunk.entity_path), []).append(chunk.to_record_batch())
    return out


def text_logs(path: Path) -> list[str]:
    """Every ``log/trial`` text of a recording, in trial order (the file's chunks may come in any)."""
    texts = []
    for batch in read_recording(path).get("/log/trial", []):
        names = batch.schema.names
        trials = batch.column("trial").to_pylist() if "trial" in names else [None] * batch.num_rows
        for name in names:
            if name.endswith("TextLog:text"):
                for t, v in zip(trials, batch.column(name).to_pylist()):
                    for text in (v if isinstance(v, list) else [v]) if v else []:
                        texts.append((-1 if t is None else int(t), text))
    return [text for _, text in sorted(texts, key=lambda p: p[0])]
