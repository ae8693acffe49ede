"""Rerun recordings of a run: the trees and cuts, and per trial the candidates, choice, path and execution.

Takes trees, result rows and trial traces; gives ``recording.rrd`` in the entity layout of
DESIGN.md: ``world`` (right-handed, z up); on the ``trial`` timeline, ``world/tree/skeleton``,
``world/tree/cylinders`` and ``world/cuts/<id>`` (logged when the trial's tree changes, so every
trial shows its own tree), ``world/candidates/approach`` and ``world/candidates/cut`` (TCP
positions and approach axes, green free and red colliding, as the paper's Figure 1c),
``world/robot/spheres`` (the chosen configuration as the checker's spheres), ``world/path`` (the
TCP along the planned path) and ``log/trial`` (a ``TextLog`` with the outcome and failure type);
execution samples on the ``sim_time`` timeline under ``world/execution/tcp``. A blueprint opens
a 3-D view of ``world`` beside the trial log. ``read_recording`` is the one helper that reads a
recording back (rerun's reading API moves between releases).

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


def _log_tree(rec, rr, tree) -> None:
    caps = tree.planning.capsules
    rec.log("world/tree", rr.Clear(recursive=True))
    rec.log("world/cuts", rr.Clear(recursive=True))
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


def write_recording(path: Path, trees: dict, rows: list[dict], traces: dict, *, application_id: str = "prune-eval",
                    recording_id: str | None = None) -> Path:
    """Write the run's recording (atomically); ``traces`` maps trial index to ``TrialTrace``."""
    import rerun as rr
    import rerun.blueprint as rrb

    robot, spheres = load_robot(), load_spheres()
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.save(str(tmp))
    rec.send_blueprint(rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial3DView(origin="world", name="trial"), rrb.TextLogView(origin="log", name="outcome"),
                       column_shares=[3, 1]),
        collapse_panels=True))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    current_tree = None
    for i, row in enumerate(rows):
        rec.set_time("trial", sequence=i)
        if row["tree_id"] != current_tree and row["tree_id"] in trees:
            current_tree = row["tree_id"]
            _log_tree(rec, rr, trees[current_tree])
        trace = traces.get(i)
        ok = bool(row["overall_success"])
        level = "INFO" if ok else "WARN"
        text = (f"trial {i}: {row['method']} tree {row['tree_id']} base {row['base_pose']} cut {row['cut_id']}: "
                f"{'success' if ok else 'failure ' + row['failure']}")
        if trace is not None and trace.message and trace.message not in ("success", row["failure"]):
            text += f" - {trace.message}"
        rec.log("log/trial", rr.TextLog(text, level=level))
        rec.log("world/candidates", rr.Clear(recursive=True))
        rec.log("world/robot", rr.Clear(recursive=True))
        rec.log("world/path", rr.Clear(recursive=True))
        rec.log("world/execution", rr.Clear(recursive=True))
        if trace is None:
            continue
        rec.log("world/base", rr.Transform3D(translation=trace.T_world_base[:3, 3], mat3x3=trace.T_world_base[:3, :3]))
        _poses(rec, rr, "world/candidates/approach", trace.approach_poses, trace.approach_valid)
        _poses(rec, rr, "world/candidates/cut", trace.cut_poses, trace.cut_valid)
        if trace.q_chosen is not None:
            frames = robot.fk(trace.q_chosen, trace.T_world_base)[0]
            rec.log("world/robot/spheres", rr.Points3D(spheres.world(frames), radii=spheres.radius_m,
                                                       colors=(90, 140, 230)))
        if len(trace.path_rad):
            rec.log("world/path", rr.LineStrips3D([_tcp_path(robot, trace.path_rad, trace.T_world_base)],
                                                  colors=(30, 120, 255)))
        if len(trace.exec_q_rad):
            tcp = robot.tcp_pose(trace.exec_q_rad, trace.T_world_base)[:, :3, 3]
            step = max(1, len(tcp) // 200)
            for k in range(0, len(tcp), step):
                rec.set_time("sim_time", duration=float(trace.exec_t_s[k]))
                rec.log("world/execution/tcp", rr.Points3D(tcp[k:k + 1], radii=0.008, colors=(255, 160, 0)))
            rec.reset_time()
            rec.set_time("trial", sequence=i)
            rec.log("world/execution/trace", rr.LineStrips3D([tcp], colors=(255, 160, 0)))
    rec.flush()
    del rec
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
    """Every ``log/trial`` text of a recording, in order."""
    texts = []
    for batch in read_recording(path).get("/log/trial", []):
        for name in batch.schema.names:
            if name.endswith("TextLog:text"):
                for v in batch.column(name).to_pylist():
                    if v:
                        texts.extend(v if isinstance(v, list) else [v])
    return texts
