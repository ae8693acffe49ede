"""Filling and emptying the tree dataset: build from folders of pairs, hand-annotated clouds,
cylinder models; export a version to plain files.

Takes folders of before/after pairs (the ``prune-data synth`` and ``prune-data split``
layouts, or plain ``<tree_id>/before.*`` + ``<tree_id>/after.*`` with an optional
``meta.json``; each pair is labelled, reconstructed and cut, in parallel workers or Ray
tasks if asked), an
annotated cloud, or a tree model (CearLab 7-column QSM text, TreeQSM cylinder CSV,
AdTree skeleton PLY), and gives :class:`~prune_data.dataset.TreeRecord` rows; exports
a version as LAZ per cloud and Parquet tables that DuckDB, Polars and CloudCompare read.

Usage::

    version = build_dataset(Path("orchard"), Path("trees.lance"), LabelConfig())
    export_dataset("trees.lance@1", Path("export"))
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from prune_data.config import config_hash, config_to_dict, file_sha256
from prune_data.dataset import DatasetError, TreeRecord, check_tree_id, commit_properties, open_dataset, row_dict, write_records
from prune_data.errors import InputError
from prune_data.io import SUPPORTED_SUFFIXES, PointCloud, read_cloud, write_parquet
from prune_data.label import LabelConfig, LabelResult, label_pair, read_pair
from prune_data.workers import Executor, WorkerDiedError, ordered_map

META_KEYS = ("structure", "variety", "site", "row", "source", "captured_before", "captured_after")


def _scan(folder: Path, stem: str) -> Path | None:
    hits = [p for p in sorted(folder.iterdir()) if p.stem == stem and p.suffix.lower() in SUPPORTED_SUFFIXES and p.suffix.lower() != ".png"]
    return hits[0] if hits else None


def find_pairs(src_dir: Path) -> list[tuple[str, Path, Path]]:
    """(tree id, before, after) for every sub-folder holding a before and an after scan."""
    if not src_dir.is_dir():
        raise InputError(src_dir, "is not a folder")
    pairs = []
    for folder in sorted(p for p in src_dir.iterdir() if p.is_dir()):
        before, after = _scan(folder, "before"), _scan(folder, "after")
        if before and after:
            pairs.append((check_tree_id(folder.name), before, after))
    if not pairs:
        raise InputError(src_dir, "holds no <tree_id>/before.* and <tree_id>/after.* pairs")
    return pairs


def _truth(folder: Path) -> dict | None:
    import pyarrow.parquet as pq

    t = folder / "truth"
    if not (t / "before_points.parquet").exists():
        return None
    pts = pq.read_table(t / "before_points.parquet")
    out: dict = {"label": pts["label"].to_numpy(), "part": pts["part"].to_numpy()}
    if (t / "skeleton.parquet").exists():
        from prune_data.treegraph import read_skeleton_parquet

        s = read_skeleton_parquet(t / "skeleton.parquet")
        out["skeleton_world"] = (s.xyz_m, s.parent, s.radius_m)
    if (t / "cuts.parquet").exists():
        c = pq.read_table(t / "cuts.parquet").to_pandas()
        out["cuts_world"] = [
            {"position": r[["x", "y", "z"]].to_numpy(float), "normal": r[["nx", "ny", "nz"]].to_numpy(float),
             "radius": r["radius"], "vertex": r["vertex"], "source": f"truth:{r['rule']}"} for _, r in c.iterrows()]
    return out


def read_meta(folder: Path) -> dict:
    """The known keys of ``folder/meta.json`` (empty if there is none)."""
    path = folder / "meta.json"
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(path, f"is not valid JSON ({exc})") from exc
    return {k: data[k] for k in META_KEYS if k in data}


def model_and_cuts(before: PointCloud, labels: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], list[dict]]:
    """The skeleton of the labelled tree points and its refined cuts, in the cloud's local frame."""
    from prune_data.cuts import define_cuts
    from prune_data.skeleton import reconstruct

    tree = labels != 255
    skel = reconstruct(before.points_local[tree]).skeleton
    cuts = define_cuts(skel, before.points_local[tree], labels[tree])
    return (skel.xyz_m, skel.parent, skel.radius_m), [
        {"position": c.position_m, "normal": c.normal, "radius": c.radius_m, "vertex": c.vertex, "source": c.source} for c in cuts]


def pair_record(tree_id: str, before: PointCloud, after: PointCloud, result: LabelResult, config: LabelConfig,
                *, meta: dict, sources: dict[str, str], truth: dict | None = None) -> TreeRecord:
    """A dataset row from a labelled pair, with its reconstructed skeleton and cuts; truth
    geometry moves into the row's local frame."""
    origin = before.origin
    t = None
    if truth is not None:
        t = {"label": truth["label"], "part": truth["part"]}
        if "skeleton_world" in truth:
            xyz, parent, radius = truth["skeleton_world"]
            t["skeleton"] = (xyz - origin, parent, radius)
        if "cuts_world" in truth:
            t["cuts"] = [{**c, "position": c["position"] - origin} for c in truth["cuts_world"]]
        if len(t["label"]) != before.n_points:
            raise InputError(before.path, f"truth has {len(t['label'])} labels for {before.n_points} points")
    skeleton, cuts = model_and_cuts(before, result.labels)
    return TreeRecord(
        tree_id=tree_id, origin=origin, before_xyz=before.points_local, before_label=result.labels,
        after_xyz=after.in_frame_of(before), T_before_after=result.T_before_after,
        registration_fitness=result.registration.fitness, registration_rmse=result.registration.rmse_m,
        meta=meta, skeleton=skeleton, cuts=cuts, truth=t, label_config=config_to_dict(config), source_sha256=sources,
    )


def check_build_target(out: Path, src_dirs: Sequence[Path], *, overwrite: bool) -> None:
    """Before any labelling: ``out`` may take a build (the ownership rule of :mod:`prune_data.outputs`).

    A new path is created; an existing tree dataset gets a new version only with ``overwrite``
    (never one of a newer schema); a half-written dataset (a killed first build) is cleared
    only with ``overwrite``; anything else is refused, as is an ``out`` inside the sources.
    """
    import shutil

    from prune_data.dataset import _is_dataset, check_write_target, half_written
    from prune_data.outputs import check_not_input

    check_not_input(out, list(src_dirs))
    if half_written(out):
        if not overwrite:
            raise DatasetError(f"{out}: a half-written dataset (a first build was killed); pass --overwrite to clear it")
        shutil.rmtree(out)
    check_write_target(out)
    if _is_dataset(out):
        if not overwrite:
            raise DatasetError(f"{out}: exists; pass --overwrite to write a new version holding only these trees "
                               "(old versions stay readable), or add trees with 'prune-data label --dataset'")
        open_dataset(out)  # a newer schema, or a dataset that is not a tree dataset, is refused here
    if not out.parent.is_dir():
        raise DatasetError(f"{out}: folder {out.parent} does not exist")


def _block_rows(src: Path) -> list[Path]:
    """The row folders of a ``prune-data split`` block folder, in the block's order; else ``[src]``."""
    from prune_data.outputs import Kind, read_marker

    marker = read_marker(src)
    if marker and marker.get("kind") == Kind.SPLIT_BLOCK.value and marker.get("state") == "complete":
        return [src / row for row in marker.get("rows", [])]
    return [src]


def find_block_pairs(src_dirs: Sequence[Path]) -> list[tuple[str, Path, Path]]:
    """:func:`find_pairs` of every folder, in order (a split block folder: of each of its rows);
    a tree id found in two folders is refused."""
    pairs: list[tuple[str, Path, Path]] = []
    where: dict[str, Path] = {}
    for src in (row for folder in src_dirs for row in _block_rows(Path(folder))):
        for tree_id, b, a in find_pairs(Path(src)):
            if tree_id in where:
                raise DatasetError(f"tree id {tree_id!r} is in both {where[tree_id]} and {src}; "
                                   "give the rows distinct prefixes (prune-data split --prefix)")
            where[tree_id] = Path(src)
            pairs.append((tree_id, b, a))
    return pairs


def tree_record(tree_id: str, b_path: Path, a_path: Path, config: LabelConfig) -> tuple[TreeRecord | None, dict[str, str], str]:
    """One pair read, labelled, reconstructed and cut (runs in a worker of a parallel build).

    Returns (record, its sources' SHA-256 by ``<tree_id>/<file name>``, "") or, for a pair the
    toolchain refuses, (None, {}, the reason): a refusal is an answer, not a crash of the worker.
    """
    from prune_data.errors import PruneDataError

    try:
        pair = read_pair(b_path, a_path)
        result = label_pair(pair.before, pair.after, config)
        mine = {f"{tree_id}/{b_path.name}": pair.sha256["before"], f"{tree_id}/{a_path.name}": pair.sha256["after"]}
        record = pair_record(tree_id, pair.before, pair.after, result, config, meta=read_meta(b_path.parent),
                             sources=mine, truth=_truth(b_path.parent))
    except PruneDataError as exc:
        return None, {}, str(exc)
    return record, mine, ""


def build_dataset(src_dirs: Path | Sequence[Path], out: Path, config: LabelConfig, *, overwrite: bool = False,
                  progress: Callable[[str], None] | None = None, skip_failed: bool = False, workers: int = 1,
                  executor: Executor | str = Executor.LOCAL, ray_address: str | None = None) -> tuple[int, list[str]]:
    """Label, reconstruct and cut every pair under ``src_dirs`` into ``out`` as one new version.

    ``src_dirs`` is one folder of ``<tree_id>/`` pairs or several (the rows of a block, each
    split by ``prune-data split``). The pairs are labelled by ``workers`` worker processes, or
    Ray tasks with ``executor="ray"``; the rows are written in the folders' order whatever the
    workers, so a parallel build writes the same dataset as a sequential one. Returns (version,
    skipped). With ``skip_failed`` a tree that fails at any stage (reading, labelling,
    reconstruction, cuts) is left out and named in ``skipped``; without it, nothing is written.
    The commit records every source file's SHA-256, taken when it was read.
    """
    src_dirs = [Path(src_dirs)] if isinstance(src_dirs, (str, Path)) else [Path(p) for p in src_dirs]
    out = Path(out)
    pairs = find_block_pairs(src_dirs)
    check_build_target(out, src_dirs, overwrite=overwrite)
    sources: dict[str, str] = {}
    skipped: list[str] = []

    def records() -> Iterator[TreeRecord]:
        jobs = [(tree_id, b, a, config) for tree_id, b, a in pairs]
        try:
            for (tree_id, _, _), (record, mine, why) in zip(
                    pairs, ordered_map(tree_record, jobs, workers=workers, executor=executor, ray_address=ray_address)):
                if record is None:
                    if not skip_failed:
                        raise DatasetError(f"{tree_id}: {why} (nothing was written; --skip-failed leaves such trees out)")
                    skipped.append(f"{tree_id}: {why}")
                else:
                    sources.update(mine)
                    yield record
                if progress:
                    progress(tree_id)
        except WorkerDiedError as exc:
            raise DatasetError(f"{out}: {exc}; nothing was written (fewer --workers hold less memory)") from exc

    def message() -> str:
        where = ", ".join(str(p) for p in src_dirs)
        return f"build {len(pairs) - len(skipped)} trees from {where}" + (f" ({len(skipped)} skipped)" if skipped else "")

    # the message and the sources are known only once every tree is read: both are asked for then
    version = write_records(out, records(), message=message, replace_all=True,
                            properties=lambda: commit_properties(message(), config_sha256=config_hash(config), sources=sources))
    return version, skipped


def annotated_record(cloud_path: Path, tree_id: str, label_field: str, *, meta: dict, cut_values: tuple[int, ...] | None = None) -> TreeRecord:
    """A row from a hand-annotated cloud: ``label_field`` (LAS classification or an extra
    dimension, PLY scalar property) marks the points to cut (non-zero, or one of ``cut_values``)."""
    check_tree_id(tree_id)
    cloud = read_cloud(cloud_path)
    values = _field_values(cloud_path, cloud, label_field)
    cut = np.isin(values, cut_values) if cut_values else values != 0
    if not cut.any():
        raise InputError(cloud_path, f"field {label_field!r} marks no point to cut")
    return TreeRecord(tree_id=tree_id, origin=cloud.origin, before_xyz=cloud.points_local, before_label=cut.astype(np.uint8),
                      meta=meta, source_sha256={cloud_path.name: file_sha256(cloud_path)})


def _field_values(path: Path, cloud: PointCloud, field: str) -> np.ndarray:
    if cloud.las is not None:
        names = list(cloud.las.point_format.dimension_names)
        if field not in names:
            raise InputError(path, f"has no field {field!r}; fields: {', '.join(names)}")
        return np.asarray(cloud.las[field])
    if path.suffix.lower() == ".ply":
        import open3d as o3d

        pcd = o3d.t.io.read_point_cloud(str(path))
        names = [k for k in pcd.point if k != "positions"]
        if field not in pcd.point:
            raise InputError(path, f"has no scalar field {field!r}; fields: {', '.join(names) or 'none'}")
        return pcd.point[field].numpy().reshape(-1)
    raise InputError(path, "annotated clouds must be LAS, LAZ or PLY")


def read_cylinders(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cylinders as (start (N,3), axis (N,3) with the cylinder's length, radius (N,), parent (N,) or -1s).

    CearLab QSM text (first line N, then ``x y z vx vy vz r``) or a TreeQSM cylinder table
    (CSV/TXT with a header naming radius, length, start_x..z, axis_x..z, parent; 1-based parents).
    """
    if not path.is_file():
        raise InputError(path, "no such file")
    try:
        text = path.read_bytes().decode("utf-8").strip().splitlines()
    except UnicodeDecodeError as exc:
        raise InputError(path, f"is not a text cylinder model (not UTF-8 at byte {exc.start})") from exc
    if not text:
        raise InputError(path, "is empty")
    header = text[0].replace(",", " ").split()
    if header and not _is_number(header[0]):
        cols = {name.lower(): i for i, name in enumerate(header)}
        need = ["radius", "length", "start_x", "start_y", "start_z", "axis_x", "axis_y", "axis_z", "parent"]
        missing = [n for n in need if n not in cols]
        if missing:
            raise InputError(path, f"cylinder table lacks columns {', '.join(missing)}")
        data = _number_rows(path, text[1:], len(header), first_line=2)
        start = data[:, [cols["start_x"], cols["start_y"], cols["start_z"]]]
        axis = data[:, [cols["axis_x"], cols["axis_y"], cols["axis_z"]]]
        norm = np.linalg.norm(axis, axis=1, keepdims=True)
        if (norm == 0).any():
            raise InputError(path, f"cylinder on line {int(np.argmax(norm[:, 0] == 0)) + 2} has a zero axis")
        axis = axis / norm * data[:, [cols["length"]]]
        parent = data[:, cols["parent"]]
        if (parent != np.round(parent)).any() or (parent < 0).any() or (parent > len(data)).any():
            raise InputError(path, f"parents must be 0 (none) or 1-based row numbers up to {len(data)}")
        _check_model_values(path, start, data[:, cols["radius"]])
        return start, axis, data[:, cols["radius"]], parent.astype(np.int64) - 1
    try:
        n = int(float(header[0]))
    except (ValueError, OverflowError) as exc:
        raise InputError(path, f"is not a cylinder model (first line N, then N lines x y z vx vy vz r): {header[0]!r}") from exc
    if n < 1 or len(text) - 1 < n:
        raise InputError(path, f"first line says {n} cylinders, {len(text) - 1} lines follow")
    rows = _number_rows(path, text[1:1 + n], 7, first_line=2)
    _check_model_values(path, rows[:, :3], rows[:, 6])
    return rows[:, :3], rows[:, 3:6], rows[:, 6], np.full(n, -2, dtype=np.int64)


def _number_rows(path: Path, lines: list[str], width: int, *, first_line: int) -> np.ndarray:
    """Lines of ``width`` numbers (comma or space separated) as a float64 array; names the first bad line."""
    rows = []
    for k, ln in enumerate(lines):
        if not ln.strip():
            continue
        parts = ln.replace(",", " ").split()
        if len(parts) != width:
            raise InputError(path, f"line {first_line + k} has {len(parts)} values, expected {width}")
        try:
            rows.append([float(v) for v in parts])
        except ValueError as exc:
            raise InputError(path, f"line {first_line + k} is not numbers ({exc})") from exc
    if not rows:
        raise InputError(path, "holds no cylinders")
    return np.array(rows, dtype=np.float64)


def _check_model_values(path: Path, xyz: np.ndarray, radius: np.ndarray, *, allow_zero_radius: bool = False) -> None:
    """A model's positions and radii are finite and its radii positive (or, where allowed, zero)."""
    if not (np.isfinite(xyz).all() and np.isfinite(radius).all()):
        raise InputError(path, "holds NaN or infinite positions or radii")
    bad = radius < 0 if allow_zero_radius else radius <= 0
    if bad.any():
        what = "below zero" if allow_zero_radius else "of zero or less"
        raise InputError(path, f"{int(bad.sum())} cylinder(s) or vertices have a radius {what}")


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


JOIN_M = 1e-4
"""A cylinder whose start lies this close to another's end continues it."""
ROOT_BAND_M = 0.1
"""The root is the thickest cylinder starting within this of the lowest start: a drooping twig
can reach below the stem's base, and must not become the root."""
MAX_GAP_M = 0.1
"""A cylinder list (without parents) whose pieces lie farther apart than this, and than twice
their radius, is two trees or a damaged file, not one tree."""
MODEL_SUFFIXES = (".txt", ".csv", ".ply")


def read_model(path: Path):
    """A tree model as a :class:`~prune_data.treegraph.Skeleton`: a CearLab QSM text or TreeQSM
    cylinder table (``.txt``, ``.csv``) or an AdTree skeleton PLY (``.ply``).

    Raises
    ------
    InputError
        No such file, an unknown format, NaN or non-positive radii, a model that is not one
        connected tree.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file" if not path.exists() else "is not a file")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        return read_adtree_ply(path)
    if suffix in (".txt", ".csv"):
        return cylinders_to_skeleton(*read_cylinders(path), path=path)
    raise InputError(path, f"is not a tree model: the suffix must be one of {', '.join(MODEL_SUFFIXES)} "
                           "(CearLab QSM text, TreeQSM cylinder table, AdTree skeleton PLY)")


def cylinders_to_skeleton(start, axis, radius, parent, *, path: Path | None = None):
    """A skeleton from cylinders, each lateral joined where it starts along its parent.

    ``parent`` -2 (the CearLab text format, which has no parents) means: the cylinder whose end
    meets this start, else the cylinder whose axis passes nearest to it. A cylinder that starts
    part way along its parent (QSM laterals do) splits the parent there, so that the junction
    keeps its height instead of falling to the parent's end or to the root. The root is the
    thickest cylinder starting within ``ROOT_BAND_M`` of the lowest start.

    Raises
    ------
    InputError
        (naming ``path``) the cylinders are not one tree: a table with several roots, or a
        parentless list with a piece farther than ``MAX_GAP_M`` from the rest.
    """
    from scipy.spatial import cKDTree

    from prune_data.treegraph import Skeleton

    start = np.asarray(start, np.float64)
    end = start + np.asarray(axis, np.float64)
    radius = np.asarray(radius, np.float64)
    parent = np.asarray(parent, np.int64).copy()
    n = len(start)
    low = np.flatnonzero(start[:, 2] <= start[:, 2].min() + ROOT_BAND_M)
    root = int(low[np.argmax(radius[low])])
    at_t = np.ones(n)  # where along its parent each cylinder starts (1 = the parent's end)
    if (parent == -2).all():
        d, j = cKDTree(end).query(start, k=2)
        parent = np.where(d[:, 0] < JOIN_M, np.where(j[:, 0] == np.arange(n), j[:, 1], j[:, 0]), -1)
        parent[np.arange(n) == parent] = -1
        gap, piece = _join_pieces(parent, at_t, start, end, root)
        far = gap > np.maximum(MAX_GAP_M, 2.0 * radius[piece])
        if far.any():
            k = int(np.argmax(np.where(far, gap, -1.0)))
            raise InputError(path or Path("model"), f"is not one connected tree: the cylinder on line {int(piece[k]) + 2} "
                                                    f"starts {gap[k]:.2f} m from every other piece ({int(far.sum())} such piece(s))")
    else:
        roots = np.flatnonzero(parent < 0)
        if len(roots) > 1:
            raise InputError(path or Path("model"), f"is not one connected tree: {len(roots)} cylinders have no parent "
                                                    f"(rows {', '.join(str(int(r) + 2) for r in roots[:5])}...)")
        has = np.flatnonzero(parent >= 0)
        at_t[has] = _on_axis(start[has], start[parent[has]], end[parent[has]])[1]
    parent[root] = -1
    kids: dict[int, list[int]] = {}
    for c in range(n):
        if parent[c] >= 0 and c != root:
            kids.setdefault(int(parent[c]), []).append(c)
    # vertex 0 is the root's start; each cylinder is a chain through the points where its
    # children start, ending at its own end; parents precede children (depth first)
    xyz, rad, par = [start[root]], [radius[root]], [-1]
    stack = [(root, 0)]
    seen = set()
    while stack:
        c, first_parent = stack.pop()
        if c in seen:
            continue
        seen.add(c)
        children = sorted(kids.get(c, []), key=lambda k: at_t[k])
        stops = sorted({float(at_t[k]) for k in children if 0.0 < at_t[k] < 1.0} | {1.0})
        # a child starting at this cylinder's very start hangs from the vertex this one hangs from
        vertex_at, prev = {0.0: first_parent}, first_parent
        for t in stops:
            xyz.append(start[c] + t * (end[c] - start[c]))
            rad.append(radius[c])
            par.append(prev)
            prev = vertex_at[t] = len(xyz) - 1
        for k in reversed(children):
            stack.append((k, vertex_at[min(float(at_t[k]), 1.0)]))
    return Skeleton(np.array(xyz), np.array(par, dtype=np.int64), np.array(rad))


def _on_axis(p, a, b) -> tuple[np.ndarray, np.ndarray]:
    """Distance from points p to the segments a-b and where the nearest point lies on each (0 at a,
    1 at b); all three broadcast over their leading axes, the last is xyz."""
    ab = b - a
    w = p - a
    t = np.clip((w * ab).sum(axis=-1) / np.maximum((ab * ab).sum(axis=-1), 1e-18), 0.0, 1.0)
    return np.linalg.norm(w - t[..., None] * ab, axis=-1), t


def _join_pieces(parent, at_t, start, end, root: int) -> tuple[np.ndarray, np.ndarray]:
    """Join the chains that end-matching left apart, in place: nearest first (as Prim's tree
    grows), each piece's first cylinder to the nearest axis of the pieces already joined.
    Returns each joined piece's gap (m) and its first cylinder."""
    n = len(start)
    piece = np.arange(n)
    for c in range(n):
        seen, p = {c}, c
        while parent[p] >= 0 and parent[p] not in seen:
            seen.add(parent[p])
            p = parent[p]
        piece[c] = p
    firsts = np.array([c for c in np.unique(piece) if c != piece[root]], dtype=np.int64)
    best_d, best_host, best_t = np.full(len(firsts), np.inf), np.full(len(firsts), -1), np.ones(len(firsts))
    left = np.ones(len(firsts), bool)
    new = np.flatnonzero(piece == piece[root])
    while left.any():
        d, t = _on_axis(start[firsts][:, None], start[new][None], end[new][None])
        k = d.argmin(axis=1)
        dk = d[np.arange(len(firsts)), k]
        better = left & (dk < best_d)
        best_d[better], best_host[better], best_t[better] = dk[better], new[k[better]], t[better, k[better]]
        i = int(np.argmin(np.where(left, best_d, np.inf)))
        left[i] = False
        parent[firsts[i]], at_t[firsts[i]] = best_host[i], best_t[i]
        new = np.flatnonzero(piece == piece[firsts[i]])
    return best_d, firsts


def read_adtree_ply(path: Path):
    """AdTree's skeleton PLY (vertex x y z radius as float; edge vertex_indices) as a Skeleton."""
    import plyfile
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order

    from prune_data.treegraph import Skeleton

    try:
        data = plyfile.PlyData.read(str(path))
        v = data["vertex"].data
        e = data["edge"].data
        verts = np.column_stack([np.asarray(v[k], np.float64) for k in ("x", "y", "z", "radius")])
        pairs = [np.asarray(ix, np.int64) for ix in e["vertex_indices"]]
    except (plyfile.PlyParseError, ValueError, KeyError, UnicodeDecodeError, EOFError, OSError) as exc:
        raise InputError(path, f"is not an AdTree skeleton PLY (vertex x y z radius, edge vertex_indices): "
                               f"{type(exc).__name__}: {exc}") from exc
    if len(verts) == 0:
        raise InputError(path, "skeleton PLY has no vertices")
    if any(len(p) != 2 for p in pairs):
        raise InputError(path, "every skeleton edge must join two vertices")
    ab = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    if len(ab) and (ab.min() < 0 or ab.max() >= len(verts)):
        raise InputError(path, f"an edge names a vertex outside 0-{len(verts) - 1}")
    # AdTree writes a radius of 0 where it fits none (most vertices of its `-s` skeletons): allowed here
    _check_model_values(path, verts[:, :3], verts[:, 3], allow_zero_radius=True)
    edges = {"a": ab[:, 0], "b": ab[:, 1]}
    # AdTree writes disjoint chains whose first vertex repeats a vertex of the parent chain: merge equal positions
    uniq, inv = np.unique(np.round(verts[:, :3], 6), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    a, b = inv[edges["a"]], inv[edges["b"]]
    m = len(uniq)
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m))
    root = int(np.argmin(uniq[:, 2]))
    order, pred = breadth_first_order(graph, root, directed=False)
    new = np.full(m, -1)
    new[order] = np.arange(len(order))
    radius = np.zeros(m)
    np.maximum.at(radius, inv, verts[:, 3])
    parent = np.where(pred[order] >= 0, new[np.maximum(pred[order], 0)], -1)
    parent[0] = -1
    if len(order) < m:
        raise InputError(path, f"the skeleton's edges leave {m - len(order)} of {m} vertices apart from the root's tree")
    return Skeleton(uniq[order], parent.astype(np.int64), radius[order])


def model_record(path: Path, tree_id: str, *, meta: dict, propose_for: str | None = None) -> TreeRecord:
    """A row for a tree that comes as a model: skeleton only, no scans.

    With ``propose_for`` (``2d`` or ``spindle``), the cuts column holds the pruning rule engine's
    proposals for that structure (source ``rule:<rule>``), so that the evaluator has cuts to plan.
    """
    check_tree_id(tree_id)
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file")
    skel = read_model(path)
    origin = np.floor(skel.xyz_m.min(axis=0))
    cuts = None
    if propose_for is not None:
        from prune_data.synth.rules import RuleConfig, propose_cuts

        cuts = [{"position": c.position_m - origin, "normal": c.normal, "radius": c.radius_m, "vertex": c.vertex,
                 "source": f"rule:{c.rule.value}"} for c in propose_cuts(skel, RuleConfig.for_structure(propose_for))]
    return TreeRecord(tree_id=tree_id, origin=origin, before_xyz=np.zeros((0, 3)), meta={"source": "model", **meta},
                      skeleton=(skel.xyz_m - origin, skel.parent, skel.radius_m), cuts=cuts,
                      source_sha256={path.name: file_sha256(path)})


def _batches(ref: str, ds):
    """The rows of a version one at a time; a damaged data file is one line naming it."""
    from prune_data.dataset import reading

    with reading(ref, "reading its rows"):
        yield from ds.to_batches(batch_size=1)


def export_dataset(ref: str, out_dir: Path, *, overwrite: bool = False) -> dict[str, int]:
    """Write a version as plain files: ``<tree_id>/before.laz`` (with ``prune_label``), ``after.laz``,
    and ``trees.parquet``, ``skeletons.parquet``, ``cuts.parquet`` for all trees.

    ``out_dir`` is made whole or not at all; ``overwrite`` replaces only an earlier export (its
    marker lists every file it wrote), never the dataset itself, a folder holding it, the
    working folder or a parent (:mod:`prune_data.outputs`)."""
    import pyarrow as pa

    from prune_data.dataset import parse_ref
    from prune_data.io import write_labelled_laz, write_points_las
    from prune_data.outputs import Kind, staged_dir
    from prune_data.schema import export_row

    ds = open_dataset(ref)
    out_dir = Path(out_dir)
    trees, skel_rows, cut_rows = [], [], []
    with staged_dir(out_dir, Kind.EXPORT, overwrite=overwrite, inputs=[parse_ref(ref)[0]],
                    extra={"dataset": str(ref), "version": int(ds.version)}) as tmp:
        for batch in _batches(ref, ds):
            table = pa.Table.from_batches([batch])
            r = row_dict(table, 0)
            tid = check_tree_id(r["tree_id"])
            origin = np.asarray(r["origin"])
            d = tmp / tid
            d.mkdir()
            if r["before_xyz"] is not None and len(r["before_xyz"]):
                cloud = PointCloud(r["before_xyz"].astype(np.float64), origin, d / "before.laz")
                labels = r["before_label"] if r["before_label"] is not None else np.zeros(cloud.n_points, np.uint8)
                # the dataset keeps no change distances: NaN says unknown, where 0 would claim "unchanged"
                write_labelled_laz(d / "before.laz", cloud, labels.astype(np.uint8),
                                   np.full(cloud.n_points, np.nan, np.float32))
            if r["after_xyz"] is not None and len(r["after_xyz"]):
                write_points_las(d / "after.laz", r["after_xyz"].astype(np.float64) + origin)
            if r["skeleton_xyz"] is not None:
                xyz = r["skeleton_xyz"].astype(np.float64) + origin
                for k in range(len(xyz)):
                    skel_rows.append((tid, k, *xyz[k], float(r["skeleton_radius"][k]), int(r["skeleton_parent"][k])))
            for k, c in enumerate(r["cuts"] or []):
                p = np.asarray(c["position"]) + origin
                cut_rows.append((tid, k, *p, *c["normal"], c["radius"], c["vertex"], c["source"]))
            trees.append(export_row(r))
        write_parquet(tmp / "trees.parquet", pa.Table.from_pylist(trees), overwrite=True)
        names = ["tree_id", "vertex_id", "x", "y", "z", "radius", "parent"]
        write_parquet(tmp / "skeletons.parquet", pa.table({n: [row[i] for row in skel_rows] for i, n in enumerate(names)},
                      schema=pa.schema([("tree_id", pa.string()), ("vertex_id", pa.int32()), ("x", pa.float64()), ("y", pa.float64()),
                                        ("z", pa.float64()), ("radius", pa.float32()), ("parent", pa.int32())])), overwrite=True)
        cnames = ["tree_id", "cut_id", "x", "y", "z", "nx", "ny", "nz", "radius", "vertex", "source"]
        write_parquet(tmp / "cuts.parquet", pa.table({n: [row[i] for row in cut_rows] for i, n in enumerate(cnames)},
                      schema=pa.schema([("tree_id", pa.string()), ("cut_id", pa.int32()), *[(n, pa.float64()) for n in cnames[2:8]],
                                        ("radius", pa.float32()), ("vertex", pa.int32()), ("source", pa.string())])), overwrite=True)
    return {"trees": len(trees), "skeleton_vertices": len(skel_rows), "cuts": len(cut_rows)}
