"""The orchard simulator behind ``prune-data synth``: rows of trees, pruned by the rule
engine, scanned before and after by a simulated TLS or ToF sensor, with truth for every stage.

Takes a :class:`SynthConfig` and gives, per tree, ``before.laz``, ``after.laz`` (with
``before.scanners.json`` and ``after.scanners.json``, the TLS scan positions in each file's
coordinates) and ``truth/`` (per-point labels and part ids of the before cloud in file order: label 1
removed wood, 0 kept wood, 255 not wood, for the target tree and the parts of its
neighbours alike, whose part id tells them apart; the true
skeleton and cuts as Parquet, the true mesh as PLY, the true ``T_before_after``), plus
a ``manifest.json``. The same config gives the same files.

Layout: rows along x, ``row_spacing_m`` apart in y; 2D trees are walls in their row's
x-z plane. With ``models`` (cylinder models of real trees, :mod:`prune_data.synth.models`),
each of ``variants`` rows holds every model once, in a shuffled order, each with its own
yaw, a tilt of up to ``model_tilt_deg``, its stake, and its own pruning (the rule engine's
``model`` rules and ``random_cuts`` random subtree removals); trees stand apart by
``model_overlap`` of the sum of their crowns' half-widths, so neighbours' branches
interlock, and the scan positions stand ``model_clearance_m`` outside the row's widest crown.
Each tree's files hold what lies within ``crop_margin_m`` of the tree in x and y, as the
paper's orchard scan was split per tree; every TLS position scans that whole box at every height. ``mixed`` is the paper's orchard: three rows of 2D trees (Elshof and Gaia)
and one row of Elshof spindles. Each scan sees the target tree, its neighbours in the
row, rough ground, poles, three trellis wires and a drip line; scan positions stand in
the alleys on both sides. The after campaign uses fresh scan positions and noise, and
its whole scan is moved by a random rigid offset (the re-scan misalignment).

Usage::

    summary = synthesize(SynthConfig(trees=4), Path("orchard"))
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prune_data import __version__
from prune_data.config import config_to_dict
from prune_data.errors import ConfigError
from prune_data.io import SCANNERS_SUFFIX, depth_to_points, write_json, write_parquet, write_points_las, write_scanners
from prune_data.outputs import Kind, staged_dir
from prune_data.synth.mesh import ground_mesh, rod_mesh, skeleton_mesh, write_ply
from prune_data.synth.pairs import random_misalignment
from prune_data.synth.rules import Cut, RuleConfig, propose_cuts
from prune_data.synth.sensors import (
    PART_DRIP, PART_GROUND, PART_NEIGHBOUR, PART_POLE, PART_TREE, PART_WIRE, PARTS, Hits, Scene, TLSConfig, ToFConfig,
    tls_scan, tof_frame,
)
from prune_data.synth.tree import KINDS, VARIETIES, make_tree
from prune_data.treegraph import Skeleton, write_skeleton_parquet
from prune_data.workers import die_with_parent

STRUCTURE_CHOICES = ("mixed", "2d", "spindle")
SENSOR_CHOICES = ("tls", "tof")
GENERATOR = f"prune-data synth {__version__}"


@dataclass(frozen=True)
class SynthConfig:
    """Everything ``prune-data synth`` does is fixed by this config (metres, degrees)."""

    trees: int = 21
    seed: int = 0
    structure: str = "mixed"
    sensor: str = "tls"
    tree_spacing_m: float = 1.1
    row_spacing_m: float = 3.5
    scan_positions: int = 4
    scan_offset_m: tuple[float, float] = (1.3, 1.75)
    tls: TLSConfig = field(default_factory=TLSConfig)
    tof: ToFConfig = field(default_factory=ToFConfig)
    tof_distance_m: tuple[float, float] = (1.3, 1.7)
    max_yaw_deg: float = 30.0
    max_offset_m: float = 0.5
    max_tilt_deg: float = 3.0
    origin_world: tuple[float, float, float] = (155000.0, 463000.0, 0.0)
    pole_every: int = 3
    wire_heights_m: tuple[float, ...] = (0.9, 1.6, 2.3)
    max_cuts: int = 10
    crop_margin_m: float = 0.4
    workers: int = 2
    models: tuple[str, ...] = ()
    variants: int = 2
    model_tilt_deg: float = 3.0
    random_cuts: tuple[int, int] = (1, 3)
    model_overlap: float = 0.85
    model_clearance_m: tuple[float, float] = (0.4, 0.8)
    rows: bool = False
    row_scan_spacing_m: float = 2.0
    row_scan_reach_m: float = 3.0

    def __post_init__(self) -> None:
        if self.trees < 1:
            raise ConfigError(f"--trees must be at least 1, got {self.trees}")
        if self.structure not in STRUCTURE_CHOICES:
            raise ConfigError(f"--structure must be one of {', '.join(STRUCTURE_CHOICES)}, got {self.structure!r}")
        if self.sensor not in SENSOR_CHOICES:
            raise ConfigError(f"--sensor must be one of {', '.join(SENSOR_CHOICES)}, got {self.sensor!r}")
        if self.scan_positions < 1 or self.workers < 1 or self.max_cuts < 0:
            raise ConfigError("scan_positions and workers must be >= 1, max_cuts >= 0")
        if not (self.tls.angular_step_deg > 0 and self.tls.range_noise_m >= 0):
            raise ConfigError("--angular-step must be positive and --noise non-negative")
        if not (self.tree_spacing_m > 0 and self.row_spacing_m > 0):
            raise ConfigError("tree and row spacing must be positive")
        if self.models:
            if self.variants < 1:
                raise ConfigError(f"--variants must be at least 1, got {self.variants}")
            # a model orchard holds every model in every variant row
            object.__setattr__(self, "trees", len(self.models) * self.variants)
        if self.rows and self.sensor != "tls":
            raise ConfigError("--rows scans whole rows with the TLS; a ToF camera sees one tree (use --sensor tls)")
        if not (self.row_scan_spacing_m > 0 and self.row_scan_reach_m > 0):
            raise ConfigError("row scan spacing and reach must be positive")
        if not 0 <= self.random_cuts[0] <= self.random_cuts[1]:
            raise ConfigError(f"random_cuts must be a range (lo <= hi, both >= 0), got {self.random_cuts}")


@dataclass(frozen=True)
class TreeSpec:
    """One tree of the layout. Procedural trees stand at ``index * tree_spacing_m``; a model
    tree (``model`` a file path, ``variety`` its stem) at ``x_m`` with its own pose."""

    tree_id: str
    row: int
    index: int
    structure: str
    variety: str
    model: str | None = None
    x_m: float = 0.0
    yaw_deg: float = 0.0
    tilt_deg: float = 0.0
    tilt_azimuth_deg: float = 0.0
    scan_offset_m: float = 0.0


def _model_rows(config: SynthConfig) -> list[list[TreeSpec]]:
    """Each variant a row of every model, shuffled; the first and last carry a virtual neighbour
    each (index -1 and n), the row's last and first model, so every tree has two neighbours."""
    from prune_data.dataset_io import read_model
    from prune_data.synth.models import crown_half_extent, posed_model

    skeletons = {m: read_model(Path(m)) for m in config.models}
    rows = []
    for r in range(config.variants):
        rng = np.random.default_rng([config.seed, r, 0, 3])
        order = [config.models[i] for i in rng.permutation(len(config.models))]
        order = [order[-1], *order, order[0]]
        poses = [(rng.uniform(0, 360), rng.uniform(0, config.model_tilt_deg), rng.uniform(0, 360)) for _ in order]
        half = [crown_half_extent(posed_model(skeletons[m], yaw_deg=y, tilt_deg=t, tilt_azimuth_deg=a))
                for m, (y, t, a) in zip(order, poses)]
        x = [0.0]
        for k in range(1, len(order)):
            x.append(x[-1] + max(config.model_overlap * (half[k - 1][0] + half[k][0]), config.tree_spacing_m))
        offset = max(h[1] for h in half) + rng.uniform(*config.model_clearance_m)
        rows.append([
            TreeSpec(f"r{r}_{Path(m).stem}", r, k - 1, "model", Path(m).stem, model=m, x_m=x[k] - x[1], yaw_deg=y,
                     tilt_deg=t, tilt_azimuth_deg=a, scan_offset_m=offset)
            for k, (m, (y, t, a)) in enumerate(zip(order, poses))
        ])
    return rows


def neighbours(rows: list[list[TreeSpec]], spec: TreeSpec) -> tuple[TreeSpec, TreeSpec]:
    """The trees either side of ``spec`` in its row (procedural rows grow them past the row's ends)."""
    if spec.model is None:
        return tuple(dataclasses.replace(spec, index=k) for k in (spec.index - 1, spec.index + 1))
    row = rows[spec.row]
    return row[spec.index], row[spec.index + 2]


def layout(config: SynthConfig) -> list[list[TreeSpec]]:
    """Rows of tree specs; ``mixed`` is three 2D rows (Elshof, Gaia, Elshof) and one spindle row.

    Model rows (``config.models``) hold a virtual neighbour at each end; :func:`trees_of`
    gives the trees to simulate.
    """
    if config.models:
        return _model_rows(config)
    if config.structure == "mixed":
        rows = [("2d", "elshof"), ("2d", "gaia"), ("2d", "elshof"), ("spindle", "elshof")]
    elif config.structure == "2d":
        rows = [("2d", "elshof"), ("2d", "gaia"), ("2d", "elshof")]
    else:
        rows = [("spindle", "elshof")]
    n_rows = min(len(rows), config.trees)
    counts = [config.trees // n_rows + (1 if r < config.trees % n_rows else 0) for r in range(n_rows)]
    return [[TreeSpec(f"r{r}_t{k:02d}", r, k, rows[r][0], rows[r][1]) for k in range(counts[r])] for r in range(n_rows)]


@dataclass
class _GrownTree:
    skeleton: Skeleton
    removed: np.ndarray
    cuts: list[Cut]
    cut_vertices: np.ndarray
    base_xyz: np.ndarray


def trees_of(rows: list[list[TreeSpec]]) -> list[TreeSpec]:
    """The trees to simulate, without model rows' virtual end neighbours."""
    return [s for row in rows for s in row if s.model is None or 0 <= s.index < len(row) - 2]


def _grow(config: SynthConfig, spec: TreeSpec) -> _GrownTree:
    rng = np.random.default_rng([config.seed, spec.row, spec.index + 1, 1])
    if spec.model is None:
        skel = make_tree(rng, spec.structure, VARIETIES[spec.variety])
        base = np.array([spec.index * config.tree_spacing_m, spec.row * config.row_spacing_m, 0.0])
        skel = dataclasses.replace(skel, xyz_m=skel.xyz_m + base)
        cuts = propose_cuts(skel, RuleConfig.for_structure(spec.structure, max_cuts=config.max_cuts))
    else:
        from prune_data.dataset_io import read_model
        from prune_data.synth.models import posed_model, prune_model

        skel = posed_model(read_model(Path(spec.model)), yaw_deg=spec.yaw_deg, tilt_deg=spec.tilt_deg,
                           tilt_azimuth_deg=spec.tilt_azimuth_deg)
        base = np.array([spec.x_m, spec.row * config.row_spacing_m, 0.0])
        skel = dataclasses.replace(skel, xyz_m=skel.xyz_m + base)
        cuts = prune_model(skel, rng, max_cuts=config.max_cuts, random_cuts=int(rng.integers(config.random_cuts[0],
                                                                                               config.random_cuts[1] + 1)))
    split, inserted, new_of = skel.insert_on_edges(
        np.array([c.vertex for c in cuts], dtype=np.int64), np.array([c.edge_t for c in cuts]),
        np.array([c.radius_m for c in cuts]))
    removed = np.zeros(split.n_vertices, dtype=bool)
    for c in cuts:
        removed[split.subtree(int(new_of[c.vertex]))] = True
    cuts = [dataclasses.replace(c, vertex=int(new_of[c.vertex])) for c in cuts]
    return _GrownTree(split, removed, cuts, inserted, base)


def _row_clutter(config: SynthConfig, rng: np.random.Generator, row: int, x_lo: float, x_hi: float, n_in_row: int,
                 trees: list[_GrownTree], half_width_m: float):
    y = row * config.row_spacing_m
    meshes = [(ground_mesh(rng, (x_lo, x_hi), (y - half_width_m, y + half_width_m)), PART_GROUND)]
    if config.models:
        # each model tree has its stake, 6 cm beside the trunk along the row
        for g in trees:
            bx, by = g.base_xyz[:2]
            meshes.append((rod_mesh([bx + 0.06, by, -0.3], [bx + 0.06, by, 1.8], 0.012, sides=12), PART_POLE))
    else:
        for k in range(-1, n_in_row + 1):
            px = (k + 0.5) * config.tree_spacing_m
            if k % config.pole_every == 0 and x_lo <= px <= x_hi:
                meshes.append((rod_mesh([px, y, -0.3], [px, y, 2.8], 0.04, sides=16), PART_POLE))
    for z in config.wire_heights_m:
        meshes.append((rod_mesh([x_lo, y, z], [x_hi, y, z], 0.0015, sides=6), PART_WIRE))
    meshes.append((rod_mesh([x_lo, y + 0.12, 0.35], [x_hi, y + 0.12, 0.35], 0.008, sides=8), PART_DRIP))
    return meshes


def synth_tree(config: SynthConfig, spec: TreeSpec, near: tuple[TreeSpec, TreeSpec], n_in_row: int, out_dir: Path) -> dict:
    """Simulate, scan and write one tree (``near``: its neighbours); returns its summary for the manifest."""
    t0 = time.perf_counter()
    me = _grow(config, spec)
    # scene meshes: the target tree, its two neighbours, then clutter; trees know their removed edges
    trees = [me, *(_grow(config, s) for s in near)]
    rng = np.random.default_rng([config.seed, spec.row, spec.index + 1, 2])
    x = me.base_xyz[0]
    reach = 2.4 if spec.model is None else max(2.4, float(np.abs(me.skeleton.xyz_m[:, 0] - x).max()) + 1.0)
    half_width = 0.5 * config.row_spacing_m if spec.model is None else spec.scan_offset_m + 0.5
    clutter = _row_clutter(config, rng, spec.row, x - reach, x + reach, n_in_row, trees, half_width)
    meshes = {}
    for phase in ("before", "after"):
        wood = [(skeleton_mesh(g.skeleton, keep=None if phase == "before" else ~g.removed), PART_TREE if i == 0 else PART_NEIGHBOUR)
                for i, g in enumerate(trees)]
        meshes[phase] = [*wood, *clutter]
    lo = me.skeleton.xyz_m.min(axis=0) - [0.2, 0.2, 0.2]
    hi = me.skeleton.xyz_m.max(axis=0) + [0.2, 0.2, 0.1]
    # the file holds the crop box at every height, so the scanner covers all of it: a window over
    # the tree's own box alone left the crop's margin to whichever positions' windows reached it,
    # different ones before and after, and wood scanned before and not after read as removed
    m = config.crop_margin_m
    crop_lo, crop_hi = lo - [m, m, 0.0], hi + [m, m, 0.0]
    crop_hi[2] = max(hi[2], _top_within(meshes["before"], crop_lo, crop_hi) + 0.05)
    origin = np.asarray(config.origin_world, dtype=np.float64)
    T_err = random_misalignment(rng, max_yaw_deg=config.max_yaw_deg, max_offset_m=config.max_offset_m, max_tilt_deg=config.max_tilt_deg)
    # the after scan is moved about the tree's base, as a re-scan registered to a shifted frame
    T_after_true = _about(T_err, me.base_xyz)

    tree_dir = out_dir / spec.tree_id
    (tree_dir / "truth").mkdir(parents=True, exist_ok=True)
    counts = {}
    for phase in ("before", "after"):
        scene = Scene(meshes[phase])
        if config.sensor == "tls":
            hits, scanners = _tls_campaign(scene, config, rng, me.base_xyz, lo, hi, spec, crop_lo, crop_hi)
            inside = ((hits.points[:, :2] >= crop_lo[:2]) & (hits.points[:, :2] <= crop_hi[:2])).all(axis=1)
            hits = hits.select(inside)
            pts = hits.points if phase == "before" else _apply(T_after_true, hits.points)
            write_points_las(tree_dir / f"{phase}.laz", pts + origin, intensity=hits.intensity, source=hits.source,
                             overwrite=True)
            # where the scanner stood, moved with its campaign's points (a registered TLS project knows this)
            write_scanners(tree_dir / f"{phase}{SCANNERS_SUFFIX}",
                           (scanners if phase == "before" else _apply(T_after_true, scanners)) + origin)
            part, mesh_idx, tri = hits.part, hits.mesh, hits.triangle
        else:
            # a model's crown is wide: the camera stands its distance from the crown's near side, not the trunk
            near_y = me.base_xyz[1] if spec.model is None else float(me.skeleton.xyz_m[:, 1].min())
            pts, part, mesh_idx, tri = _tof_capture(scene, config, rng, me.base_xyz, near_y, tree_dir, phase, T_after_true, origin)
        counts[phase] = int(len(pts))
        if phase == "before":
            labels = np.full(len(pts), 255, dtype=np.uint8)
            for i, g in enumerate(trees):
                on = mesh_idx == i
                labels[on] = g.removed[meshes["before"][i][0].edge[tri[on]]].astype(np.uint8)
            _write_points_truth(tree_dir / "truth" / "before_points.parquet", labels, part)
            on_tree = part == PART_TREE
            counts["removed"] = int((labels[on_tree] == 1).sum())
            counts["tree"] = int(on_tree.sum())
    kind = me.skeleton.meta["kind"]
    shifted = dataclasses.replace(me.skeleton, xyz_m=me.skeleton.xyz_m + origin)
    write_skeleton_parquet(shifted, tree_dir / "truth" / "skeleton.parquet",
                           extra={"removed": me.removed, "kind": np.array(KINDS)[kind].astype(str)})
    _write_cuts(tree_dir / "truth" / "cuts.parquet", me.cuts, origin)
    write_ply(skeleton_mesh(me.skeleton), tree_dir / "truth" / "mesh.ply")
    _write_true_transform(tree_dir / "truth" / "T_before_after.json", T_after_true, origin)
    height = float(me.skeleton.xyz_m[:, 2].max() - me.base_xyz[2])
    meta = {
        "tree_id": spec.tree_id, "structure": spec.structure, "variety": spec.variety, "row": str(spec.row),
        "site": "synthetic orchard", "source": "synthetic" if spec.model is None else "synthetic from model",
        "sensor": config.sensor,
        "position_world": (me.base_xyz + origin).tolist(), "mesh_origin_world": origin.tolist(),
        "height_m": height, "branches": len(me.skeleton.branches()), "cuts": len(me.cuts),
        "cut_rules": [c.rule.value for c in me.cuts], "points": counts, "seconds": time.perf_counter() - t0,
    }
    if spec.model is not None:
        from prune_data.config import file_sha256

        meta["model"] = {"path": spec.model, "sha256": file_sha256(Path(spec.model)), "yaw_deg": spec.yaw_deg,
                         "tilt_deg": spec.tilt_deg, "tilt_azimuth_deg": spec.tilt_azimuth_deg}
    write_json(tree_dir / "meta.json", meta, overwrite=True)
    return meta


ROWS_DIR = "rows"
"""The folder of ``synth --rows``' row scans: ``rows/r<K>/before.laz``, ``after.laz``, ``trees.json``, ``truth/``."""
TRUE_TREE = "true_tree"
"""Extra dimension of a row scan: the point's true tree, 0 none, k + 1 the row's k-th tree (``trees.json``)."""
TRUE_LABEL = "true_label"
"""Extra dimension of a before row scan: the point's true label (1 removed wood, 0 kept wood, 255 not wood)."""


def synth_row(config: SynthConfig, rows: list[list[TreeSpec]], r: int, out_dir: Path) -> dict:
    """Simulate, scan and write row ``r`` whole, as a TLS campaign from both alleys sees it.

    Writes ``rows/r<r>/before.laz`` and ``after.laz`` with the extra dimensions :data:`TRUE_TREE`
    (both) and :data:`TRUE_LABEL` (before), the scan positions, ``trees.json`` (each tree's
    number, id, base position and cuts) and ``truth/T_before_after.json``; the after campaign is
    moved by one rigid offset about the row's centre. Returns the row's summary for the manifest.
    """
    t0 = time.perf_counter()
    specs = [s for s in trees_of(rows) if s.row == r]
    grown = [_grow(config, s) for s in specs]
    rng = np.random.default_rng([config.seed, r, 0, 5])
    xyz = np.concatenate([g.skeleton.xyz_m for g in grown])
    lo, hi = xyz.min(axis=0) - [0.2, 0.2, 0.2], xyz.max(axis=0) + [0.2, 0.2, 0.1]
    y_row = r * config.row_spacing_m
    models = specs[0].model is not None
    offset = max(s.scan_offset_m for s in specs) if models else None
    half_width = offset + 0.5 if models else 0.5 * config.row_spacing_m
    clutter = _row_clutter(config, rng, r, lo[0] - 1.0, hi[0] + 1.0, len(specs), grown, half_width)
    centre = np.array([0.5 * (lo[0] + hi[0]), y_row, 0.0])
    T_after_true = _about(random_misalignment(rng, max_yaw_deg=config.max_yaw_deg, max_offset_m=config.max_offset_m,
                                              max_tilt_deg=config.max_tilt_deg), centre)
    origin = np.asarray(config.origin_world, dtype=np.float64)
    row_dir = out_dir / ROWS_DIR / f"r{r}"
    (row_dir / "truth").mkdir(parents=True, exist_ok=True)
    stations = np.arange(lo[0], hi[0] + 1e-9, config.row_scan_spacing_m)
    counts = {}
    for phase in ("before", "after"):
        wood = [(skeleton_mesh(g.skeleton, keep=None if phase == "before" else ~g.removed), PART_TREE) for g in grown]
        scene = Scene([*wood, *clutter])
        parts, positions = [], []
        for side in (-1.0, 1.0):
            for x in stations:
                dist = offset + rng.normal(0, 0.1) if models else rng.uniform(*config.scan_offset_m)
                pos = np.array([x + rng.normal(0, 0.25), y_row + side * dist, rng.uniform(1.3, 1.7)])
                box_lo = [pos[0] - config.row_scan_reach_m, lo[1], lo[2]]
                box_hi = [pos[0] + config.row_scan_reach_m, hi[1], hi[2]]
                parts.append(tls_scan(scene, pos, box_lo, box_hi, config.tls, rng))
                positions.append(pos)
        hits = Hits.concat(parts)
        scanners = np.array(positions)
        on_tree = hits.mesh < len(grown)
        tree = np.where(on_tree, hits.mesh + 1, 0).astype(np.uint16)
        extra = {TRUE_TREE: tree}
        if phase == "before":
            label = np.full(len(tree), 255, dtype=np.uint8)
            for i, g in enumerate(grown):
                on = hits.mesh == i
                label[on] = g.removed[wood[i][0].edge[hits.triangle[on]]].astype(np.uint8)
            extra[TRUE_LABEL] = label
            counts["removed"] = int((label == 1).sum())
            counts["tree"] = int(on_tree.sum())
        pts = hits.points if phase == "before" else _apply(T_after_true, hits.points)
        write_points_las(row_dir / f"{phase}.laz", pts + origin, intensity=hits.intensity, source=hits.source, extra=extra,
                         overwrite=True)
        write_scanners(row_dir / f"{phase}{SCANNERS_SUFFIX}",
                       (scanners if phase == "before" else _apply(T_after_true, scanners)) + origin)
        counts[phase] = int(len(pts))
    _write_true_transform(row_dir / "truth" / "T_before_after.json", T_after_true, origin)
    trees = [{"true_tree": i + 1, "tree_id": s.tree_id, "structure": s.structure, "variety": s.variety,
              "position_world": (g.base_xyz + origin).tolist(), "cuts": len(g.cuts)}
             for i, (s, g) in enumerate(zip(specs, grown))]
    write_json(row_dir / "trees.json", {"trees": trees}, overwrite=True)
    return {"row": f"r{r}", "trees": len(specs), "cuts": sum(t["cuts"] for t in trees), "points": counts,
            "seconds": time.perf_counter() - t0}


def _write_true_transform(path: Path, T_after_true: np.ndarray, origin: np.ndarray) -> None:
    """The true ``T_before_after`` in world coordinates: the inverse of the misalignment the after
    campaign got (in the simulation frame), moved to the world origin."""
    write_json(path, {"T_before_after": _about(np.linalg.inv(T_after_true), origin).tolist()}, overwrite=True)


def _about(T: np.ndarray, centre: np.ndarray) -> np.ndarray:
    A, B = np.eye(4), np.eye(4)
    A[:3, 3], B[:3, 3] = centre, -centre
    return A @ T @ B


def _apply(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


def _top_within(meshes: list, lo: np.ndarray, hi: np.ndarray) -> float:
    """The highest mesh vertex inside the box ``lo``..``hi`` in x and y (metres; ``lo[2]`` where none is)."""
    top = float(lo[2])
    for mesh, _ in meshes:
        v = mesh.vertices
        inside = ((v[:, :2] >= lo[:2]) & (v[:, :2] <= hi[:2])).all(axis=1)
        if inside.any():
            top = max(top, float(v[inside, 2].max()))
    return top


def _tls_campaign(scene: Scene, config: SynthConfig, rng, base, lo, hi, spec: TreeSpec, scan_lo, scan_hi) -> tuple[Hits, np.ndarray]:
    """The campaign's hits and its scan positions, (S, 3): positions placed by the tree's box
    ``lo``..``hi``, each scanning the box ``scan_lo``..``scan_hi`` (what the file will hold)."""
    y_row = spec.row * config.row_spacing_m
    per_side = [config.scan_positions // 2 + config.scan_positions % 2, config.scan_positions // 2]
    # a wide crown is scanned from farther along the alley, as its own part of the row
    spread = 1.0 if spec.model is None else max(1.0, 0.5 * float(hi[0] - lo[0]))
    parts, positions = [], []
    for side, n in zip((-1.0, 1.0), per_side):
        for k in range(n):
            x = base[0] + (np.linspace(-spread, spread, n)[k] if n > 1 else 0.0) + rng.normal(0, 0.25)
            offset = rng.uniform(*config.scan_offset_m) if spec.model is None else spec.scan_offset_m + rng.normal(0, 0.1)
            pos = np.array([x, y_row + side * offset, rng.uniform(1.3, 1.7)])
            parts.append(tls_scan(scene, pos, scan_lo, scan_hi, config.tls, rng))
            positions.append(pos)
    return Hits.concat(parts), np.array(positions)


def _tof_capture(scene: Scene, config: SynthConfig, rng, base, near_y: float, tree_dir: Path, phase: str, T_after_true, origin):
    """One Kinect frame from in front of the tree (``tof_distance_m`` before ``near_y``, the tree's
    near side); writes PNG, intrinsics, pose and LAZ."""
    from PIL import Image

    cam = np.array([base[0] + rng.normal(0, 0.1), near_y - rng.uniform(*config.tof_distance_m), rng.uniform(1.1, 1.4)])
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # columns: camera x, y, z in world
    T_true = np.eye(4)
    T_true[:3, :3], T_true[:3, 3] = R, cam
    depth, part, mesh_idx, tri = tof_frame(scene, T_true, config.tof, rng)
    intr = config.tof.intrinsics()
    # the recorded pose: true for the before campaign, off by the re-scan misalignment after
    T_recorded = T_true if phase == "before" else T_after_true @ T_true
    with_origin = T_recorded.copy()
    with_origin[:3, 3] += origin
    Image.fromarray(depth).save(tree_dir / f"{phase}.png")
    write_json(tree_dir / f"{phase}.json", dataclasses.asdict(intr), overwrite=True)
    write_json(tree_dir / f"{phase}_T_world_camera.json", {"matrix": with_origin.tolist()}, overwrite=True)
    p_cam = depth_to_points(depth, intr)
    write_points_las(tree_dir / f"{phase}.laz", _apply(with_origin, p_cam), overwrite=True)
    valid = depth > 0
    return p_cam, part[valid], mesh_idx[valid], tri[valid]


def _write_points_truth(path: Path, labels: np.ndarray, part: np.ndarray) -> None:
    import pyarrow as pa

    write_parquet(path, pa.table({"label": pa.array(labels), "part": pa.array(part.astype(np.uint8))}), overwrite=True)


def _write_cuts(path: Path, cuts: list[Cut], origin: np.ndarray) -> None:
    import pyarrow as pa

    pos = np.array([c.position_m + origin for c in cuts]).reshape(-1, 3)
    nrm = np.array([c.normal for c in cuts]).reshape(-1, 3)
    table = pa.table({
        "cut_id": pa.array(np.arange(len(cuts), dtype=np.int32)),
        "x": pa.array(pos[:, 0]), "y": pa.array(pos[:, 1]), "z": pa.array(pos[:, 2]),
        "nx": pa.array(nrm[:, 0]), "ny": pa.array(nrm[:, 1]), "nz": pa.array(nrm[:, 2]),
        "radius": pa.array(np.array([c.radius_m for c in cuts], dtype=np.float32)),
        "vertex": pa.array(np.array([c.vertex for c in cuts], dtype=np.int32)),
        "rule": pa.array([c.rule.value for c in cuts], type=pa.string()),
    })
    write_parquet(path, table, overwrite=True)


def _task(args):
    return synth_tree(*args)


def _row_task(args):
    return synth_row(*args)


def synthesize(config: SynthConfig, out_dir: Path, *, overwrite: bool = False,
               progress: Callable[[str], None] | None = None) -> dict:
    """Generate the orchard into ``out_dir``; returns the manifest.

    The orchard is written into a hidden staging folder and renamed onto ``out_dir`` when
    complete. An existing non-empty ``out_dir`` is refused without ``overwrite``, and with it
    replaced only if it is an earlier orchard of this simulator holding nothing else (the
    ownership rule of :mod:`prune_data.outputs`).
    """
    out_dir = Path(out_dir)
    with staged_dir(out_dir, Kind.ORCHARD, overwrite=overwrite) as stage:
        return _synthesize_into(config, stage, progress)


def _synthesize_into(config: SynthConfig, out_dir: Path, progress: Callable[[str], None] | None) -> dict:
    rows = layout(config)
    if config.rows:
        task, key = _row_task, "row"
        jobs = [(config, rows, r, out_dir) for r in range(len(rows))]
    else:
        task, key = _task, "tree_id"
        jobs = [(config, spec, neighbours(rows, spec), len(rows[spec.row]), out_dir) for spec in trees_of(rows)]
    t0 = time.perf_counter()
    metas = []
    if config.workers > 1 and len(jobs) > 1:
        # spawn, not fork: a forked child of a process that has run open3d's OpenMP threads can hang
        with ProcessPoolExecutor(max_workers=config.workers, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=die_with_parent) as pool:
            for meta in pool.map(task, jobs):
                metas.append(meta)
                if progress:
                    progress(meta[key])
    else:
        for job in jobs:
            metas.append(task(job))
            if progress:
                progress(metas[-1][key])
    manifest = {
        "generator": GENERATOR,
        "seed": config.seed,
        "config": config_to_dict(config),
        "parts": {str(i): name for i, name in enumerate(PARTS)},
        "labels": {"0": "kept", "1": "removed", "255": "not tree"},
        "rows" if config.rows else "trees": metas,
        "seconds": time.perf_counter() - t0,
    }
    write_json(out_dir / "manifest.json", manifest, overwrite=True)
    return manifest


