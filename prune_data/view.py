"""A labelled tree as a rerun recording: what ``prune-data label`` decided, to look at.

Takes a labelled LAZ (``prune-data label``'s output; its JSON sidecar names the after scan and
holds ``T_before_after``) or one tree of a dataset version; gives a recording (``.rrd``, the
``view`` extra) in the before scan's local frame (metres, z up; the origin is in ``meta``):

``labels/removed``, ``labels/kept``, ``labels/not_tree``
    the before points in red, green and grey;
``change/distance``
    the tree points coloured by their distance to the aligned after scan (viridis, from 0 to
    three times the change threshold; farther is yellow), shown in a view of its own;
``after``
    the after scan, aligned onto the before scan (blue);
``skeleton``
    the reconstructed skeleton, one line strip per edge with the edge's radius;
``cuts``
    one arrow per defined cut along its normal, labelled with its radius;
``meta``
    a text document: the source, the tool and version, the counts, ``T_before_after``; it also
    marks the file as this command's output.

A labelled LAZ has no skeleton or cuts: they are reconstructed and defined here, as
``prune-data model`` and ``prune-data cuts`` would; a dataset row has its own.

Usage::

    scene = scene_from_labelled("before.labels.laz")     # or scene_from_dataset("trees.lance@2", "tree7")
    write_view_recording(scene, Path("tree7.rrd"))
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prune_data import __version__
from prune_data.errors import InputError

TOOL = "prune-data view"
REMOVED_RGB, KEPT_RGB, NOT_TREE_RGB, AFTER_RGB = (230, 60, 50), (60, 170, 80), (150, 150, 150), (70, 120, 230)
CUT_RGB, SKELETON_RGB = (255, 0, 255), (120, 80, 40)
CUT_ARROW_M = 0.06


@dataclass(frozen=True)
class ViewScene:
    """What a view shows, in the before scan's local frame (metres).

    ``labels`` (N,) uint8 (1 removed, 0 kept, 255 not tree) per ``before_xyz`` (N, 3) point;
    ``change_distance_m`` (N,) float (NaN where unknown); ``after_xyz`` (M, 3) aligned, or None
    where the after scan is not at hand; the skeleton as ``skeleton_xyz`` (V, 3), ``skeleton_parent``
    (V,) and ``skeleton_radius_m`` (V,); each cut as ``cut_position_m``, ``cut_normal`` (C, 3) and
    ``cut_radius_m`` (C,); ``threshold_m`` is the change threshold the colour map is scaled by.
    """

    source: str
    origin: np.ndarray
    before_xyz: np.ndarray
    labels: np.ndarray
    change_distance_m: np.ndarray
    after_xyz: np.ndarray | None
    skeleton_xyz: np.ndarray
    skeleton_parent: np.ndarray
    skeleton_radius_m: np.ndarray
    cut_position_m: np.ndarray
    cut_normal: np.ndarray
    cut_radius_m: np.ndarray
    T_before_after: np.ndarray
    threshold_m: float
    notes: list[str] = field(default_factory=list)


def scene_from_labelled(path: str | Path) -> ViewScene:
    """A labelled LAZ, its after scan (from its sidecar, where the file is still there), and the
    skeleton and cuts reconstructed from its labels."""
    from prune_data.cuts import define_cuts
    from prune_data.io import read_cloud
    from prune_data.label import load_input, sidecar_path
    from prune_data.skeleton import reconstruct

    path = Path(path)
    cloud = read_cloud(path)
    names = cloud.las.point_format.extra_dimension_names if cloud.las is not None else ()
    if "prune_label" not in names:
        raise InputError(path, "has no prune_label dimension; give prune-data label's output (or a dataset tree)")
    labels = np.asarray(cloud.las.prune_label, np.uint8)
    distance = (np.asarray(cloud.las.change_distance, np.float64) if "change_distance" in names
                else np.full(cloud.n_points, np.nan))
    notes: list[str] = []
    side_path = sidecar_path(path)
    T = np.eye(4)
    threshold_m = 0.05
    after_xyz = None
    if side_path.exists():
        try:
            side = json.loads(side_path.read_text())
            T = np.asarray(side["T_before_after"], np.float64).reshape(4, 4)
            threshold_m = float(side.get("change", {}).get("radius_m", threshold_m))
            after_info = side["inputs"]["after"]
        except (ValueError, KeyError, TypeError) as exc:
            raise InputError(side_path, f"is not prune-data label's sidecar ({exc})") from exc
        after_path = Path(after_info["path"])
        if not after_path.is_absolute() and not after_path.exists():
            after_path = path.parent / after_path
        if after_path.exists():
            after = load_input(after_path, transform=side["inputs"].get("transform_after"), intrinsics=None)
            after_world = after.points_local + after.origin
            after_xyz = after_world @ T[:3, :3].T + T[:3, 3] - cloud.origin
        else:
            notes.append(f"the after scan {after_path} is not there: not shown")
    else:
        notes.append(f"no sidecar {side_path.name}: the after scan is not shown")
    tree = labels != 255
    if tree.sum() >= 10:
        skeleton = reconstruct(cloud.points_local[tree]).skeleton
        cuts = define_cuts(skeleton, cloud.points_local, labels) if (labels == 1).any() else []
        sk = (skeleton.xyz_m, skeleton.parent, skeleton.radius_m)
    else:
        cuts, sk = [], (np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0))
        notes.append("fewer than 10 tree points: no skeleton")
    return ViewScene(
        source=str(path), origin=cloud.origin, before_xyz=cloud.points_local, labels=labels,
        change_distance_m=distance, after_xyz=after_xyz, skeleton_xyz=sk[0], skeleton_parent=sk[1],
        skeleton_radius_m=sk[2], cut_position_m=np.array([c.position_m for c in cuts]).reshape(-1, 3),
        cut_normal=np.array([c.normal for c in cuts]).reshape(-1, 3),
        cut_radius_m=np.array([c.radius_m for c in cuts], np.float64), T_before_after=T, threshold_m=threshold_m,
        notes=notes)


def scene_from_dataset(ref: str, tree_id: str) -> ViewScene:
    """One tree of a dataset version: its stored labels, after scan (aligned), skeleton and cuts;
    the change distance measured here from the stored scans."""
    from scipy.spatial import cKDTree

    from prune_data.dataset import read_tree

    row = read_tree(ref, tree_id)
    before, after = np.asarray(row["before_xyz"], np.float64), np.asarray(row["after_xyz"], np.float64)
    distance = (cKDTree(after).query(before, k=1)[0] if len(after) else np.full(len(before), np.nan))
    config = json.loads(row["label_config"]) if row.get("label_config") else {}
    cuts = row.get("cuts") or []
    return ViewScene(
        source=f"{ref} tree {tree_id}", origin=np.asarray(row["origin"], np.float64), before_xyz=before,
        labels=np.asarray(row["before_label"], np.uint8), change_distance_m=distance, after_xyz=after,
        skeleton_xyz=np.asarray(row["skeleton_xyz"], np.float64).reshape(-1, 3),
        skeleton_parent=np.asarray(row["skeleton_parent"], np.int64),
        skeleton_radius_m=np.asarray(row["skeleton_radius"], np.float64),
        cut_position_m=np.array([c["position"] for c in cuts], np.float64).reshape(-1, 3),
        cut_normal=np.array([c["normal"] for c in cuts], np.float64).reshape(-1, 3),
        cut_radius_m=np.array([c["radius"] for c in cuts], np.float64),
        T_before_after=np.asarray(row["T_before_after"], np.float64).reshape(4, 4),
        threshold_m=float(config.get("change", {}).get("radius_m", 0.05)))


def distance_colors(distance_m: np.ndarray, threshold_m: float) -> np.ndarray:
    """(N, 3) uint8 viridis colours of change distances from 0 to ``3 * threshold_m`` (grey where NaN)."""
    from matplotlib import colormaps

    scaled = np.clip(np.nan_to_num(distance_m, nan=0.0) / (3.0 * threshold_m), 0.0, 1.0)
    rgb = (colormaps["viridis"](scaled)[:, :3] * 255).astype(np.uint8)
    rgb[~np.isfinite(distance_m)] = NOT_TREE_RGB
    return rgb


def _meta_text(scene: ViewScene) -> str:
    counts = {name: int((scene.labels == v).sum()) for name, v in (("removed", 1), ("kept", 0), ("not tree", 255))}
    rows = "\n".join(f"| {k} | {v:,} |" for k, v in counts.items())
    T = "\n".join("    " + " ".join(f"{v: .6f}" for v in r) for r in scene.T_before_after)
    notes = "".join(f"\n- {n}" for n in scene.notes)
    return (f"# {TOOL} {__version__}\n\nsource: `{scene.source}`\n\norigin (the frame's, in the source CRS, m): "
            f"{', '.join(f'{v:.3f}' for v in scene.origin)}\n\n| points | |\n|---|---|\n{rows}\n\n"
            f"{len(scene.cut_radius_m)} cuts, {len(scene.skeleton_parent)} skeleton vertices, change threshold "
            f"{scene.threshold_m * 1000:.0f} mm\n\nT_before_after:\n\n{T}\n{notes}")


def write_view_recording(scene: ViewScene, path: Path) -> None:
    """Write ``scene`` as a recording at ``path`` (the caller makes it atomic)."""
    import rerun as rr
    import rerun.blueprint as rrb

    rec = rr.RecordingStream(TOOL.replace(" ", "-"))
    rec.save(str(path))
    _log_scene(rec, rr, rrb, scene)
    rec.flush()
    rec.disconnect()


def spawn_view(scene: ViewScene) -> None:
    """Show ``scene`` in a rerun viewer of its own (needs a display)."""
    import rerun as rr
    import rerun.blueprint as rrb

    rec = rr.RecordingStream(TOOL.replace(" ", "-"))
    rec.spawn()
    _log_scene(rec, rr, rrb, scene)
    rec.flush()


def _log_scene(rec, rr, rrb, scene: ViewScene) -> None:
    rec.send_blueprint(rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/", contents=["labels/**", "after/**", "skeleton/**", "cuts/**"], name="labels"),
            rrb.Spatial3DView(origin="/", contents=["change/**", "cuts/**"], name="change distance"),
            rrb.TextDocumentView(origin="meta", name="meta"), column_shares=[3, 3, 2]),
        collapse_panels=True))
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("meta", rr.TextDocument(_meta_text(scene), media_type=rr.MediaType.MARKDOWN), static=True)
    small = rr.Radius.ui_points(2.0)
    for name, value, rgb in (("removed", 1, REMOVED_RGB), ("kept", 0, KEPT_RGB), ("not_tree", 255, NOT_TREE_RGB)):
        pts = scene.before_xyz[scene.labels == value]
        rec.log(f"labels/{name}", rr.Points3D(pts, colors=rgb, radii=small), static=True)
    tree = scene.labels != 255
    rec.log("change/distance", rr.Points3D(scene.before_xyz[tree], radii=small,
                                           colors=distance_colors(scene.change_distance_m[tree], scene.threshold_m)),
            static=True)
    if scene.after_xyz is not None:
        rec.log("after", rr.Points3D(scene.after_xyz, colors=AFTER_RGB, radii=rr.Radius.ui_points(1.5)), static=True)
    child = np.flatnonzero(scene.skeleton_parent >= 0)
    if len(child):
        segments = np.stack([scene.skeleton_xyz[scene.skeleton_parent[child]], scene.skeleton_xyz[child]], axis=1)
        rec.log("skeleton", rr.LineStrips3D(segments, radii=scene.skeleton_radius_m[child], colors=SKELETON_RGB),
                static=True)
    if len(scene.cut_radius_m):
        rec.log("cuts", rr.Arrows3D(origins=scene.cut_position_m, vectors=CUT_ARROW_M * scene.cut_normal, colors=CUT_RGB,
                                    labels=[f"cut {k}: r {r * 1000:.0f} mm" for k, r in enumerate(scene.cut_radius_m)]),
                static=True)


def is_view_recording(path: Path) -> bool:
    """Whether ``path`` is a recording this command wrote (its ``meta`` document names the tool)."""
    from rerun.chunk import RrdReader

    for chunk in RrdReader(str(path)).stream():
        if str(chunk.entity_path) == "/meta":
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith("TextDocument:text"):
                    texts = batch.column(name).to_pylist()
                    return any(TOOL in str(t) for t in texts)
    return False
