"""The ``prune-data`` command line.

Takes scan files and options and gives labelled clouds and example data; every
library error becomes one red line on stderr and exit code 1.

Usage::

    prune-data label before.laz after.laz
    prune-data make-example example/
    prune-data synth --out orchard/
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import json
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.table import Table

from prune_data import __version__
from prune_data.change import ChangeMethod
from prune_data.cli_console import OneLineErrors, err, fail, out
from prune_data.config import load_config
from prune_data.errors import ConfigError, InputError, PruneDataError
from prune_data.io import scanners_path
from prune_data.label import LabelConfig, LabelResult, ScanPair, label_files, sidecar_path
from prune_data.segment import GroundMethod
from prune_data.workers import Executor

app = typer.Typer(
    name="prune-data",
    help="Scans of fruit trees before and after pruning -> per-point pruning labels.",
    no_args_is_help=True,
    rich_markup_mode="markdown",
    pretty_exceptions_enable=False,
    cls=OneLineErrors,
)
_D = LabelConfig()


def _version(value: bool) -> None:
    if value:
        out.print(f"prune-data {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Scans of fruit trees before and after pruning -> per-point pruning labels."""


def _parse_box(text: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise ConfigError(f"--crop must be six numbers xmin,ymin,zmin,xmax,ymax,zmax, got {text!r}") from exc
    if len(values) != 6:
        raise ConfigError(f"--crop must be six numbers xmin,ymin,zmin,xmax,ymax,zmax, got {len(values)}")
    return tuple(values[:3]), tuple(values[3:])


def build_label_config(
    base: LabelConfig,
    *,
    method: ChangeMethod | None = None,
    radius: float | None = None,
    ground: GroundMethod | None = None,
    crop: str | None = None,
    cluster_eps: float | None = None,
    no_outliers: bool = False,
    no_wires: bool = False,
    max_yaw: float | None = None,
    min_fitness: float | None = None,
    max_rmse: float | None = None,
    force: bool = False,
    seed: int | None = None,
    no_rays: bool = False,
) -> LabelConfig:
    """Apply the options a user gave on top of ``base`` (defaults or ``--config``)."""
    seg, reg, chg = base.segment, base.register, base.change
    seg_kw: dict = {}
    if ground is not None:
        seg_kw["ground"] = ground
    if crop is not None:
        seg_kw["crop_min_world"], seg_kw["crop_max_world"] = _parse_box(crop)
    if cluster_eps is not None:
        seg_kw["cluster_eps_m"] = cluster_eps
    if no_outliers:
        seg_kw["outlier_neighbors"] = 0
    if no_wires:
        seg_kw["wires"] = False
    reg_kw = {k: v for k, v in {"max_yaw_deg": max_yaw, "min_fitness": min_fitness, "max_rmse_m": max_rmse}.items() if v is not None}
    chg_kw = {k: v for k, v in {"method": method, "radius_m": radius}.items() if v is not None}
    if no_rays:
        chg_kw["rays"] = False
    return dataclasses.replace(
        base,
        segment=dataclasses.replace(seg, **seg_kw),
        register=dataclasses.replace(reg, **reg_kw),
        change=dataclasses.replace(chg, **chg_kw),
        force=force or base.force,
        seed=base.seed if seed is None else seed,
    )


def _rays_row(result: LabelResult, after: Path, config: LabelConfig) -> str:
    """What the summary says of the after scan's rays: used, switched off, or why the file has none."""
    if result.rays_positions:
        return f"from {result.rays_positions} scan positions"
    if not config.change.uses_rays:
        return "not used (--no-rays, or a method other than region)"
    sidecar = scanners_path(after)
    if sidecar.is_file():
        # a sidecar without point_source_id (a file written before synth wrote them, or by a tool
        # that drops them) would otherwise pass for a scan without rays
        return f"none: {sidecar.name} is there, but no point's point_source_id names one of its positions"
    return "none in the file"


def summary_table(result: LabelResult, out_path: Path, after: Path, config: LabelConfig) -> Table:
    """The summary a user sees after labelling."""
    c = result.counts
    reg = result.registration
    table = Table(title=f"labelled {out_path}", show_header=False, title_justify="left")
    table.add_column(style="bold")
    table.add_column()
    tree = max(c["tree"], 1)
    table.add_row("points", f"{c['points']:,}")
    table.add_row("tree", f"{c['tree']:,}")
    table.add_row("removed (1)", f"{c['removed']:,} ({100 * c['removed'] / tree:.1f}% of tree)")
    table.add_row("kept (0)", f"{c['kept']:,}")
    table.add_row("not tree (255)", f"{c['not_tree']:,}  " + ", ".join(f"{k} {v:,}" for k, v in c["segmentation_before"].items()))
    status = "ok" if result.registration_ok else "[red]POOR (--force)[/]"
    table.add_row("registration", f"fitness {reg.fitness:.3f}, RMSE {reg.rmse_m * 1000:.1f} mm, {status}, from {reg.chosen}")
    table.add_row("after scan's rays", _rays_row(result, after, config))
    table.add_row("time", ", ".join(f"{k} {v:.2f} s" for k, v in result.timings_s.items()))
    return table


@app.command(
    epilog=(
        "**Examples**\n\n"
        "prune-data label before.laz after.laz\n\n"
        "prune-data label before.las after.las -o tree7.labels.laz --method radius --radius 0.05\n\n"
        "prune-data label before.png after.png --intrinsics kinect.json --transform T_world_camera.yaml\n\n"
        "prune-data label before.laz after.laz --config earlier.labels.laz.json --overwrite"
    )
)
def label(
    before: Path = typer.Argument(..., help="Scan before pruning (LAS/LAZ/PLY/PCD/XYZ/TXT/E57, or a ToF depth PNG)."),
    after: Path = typer.Argument(..., help="Scan after pruning, same formats."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="Labelled LAZ to write [default: BEFORE-STEM.labels.laz beside BEFORE]."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace outputs of an earlier label run (a labelled cloud and sidecar this toolchain wrote; never an input)."),
    method: Optional[ChangeMethod] = typer.Option(None, "--method", help="Change detection: region (default), radius (the paper's rule) or m3c2 (py4dgeo's M3C2; the m3c2 extra)."),
    radius: Optional[float] = typer.Option(None, "--radius", help=f"Removed if no after point within this many metres [default: {_D.change.radius_m}]."),
    transform: Optional[Path] = typer.Option(None, "--transform", help="Rigid transform (JSON/.npy 4x4, or JSON/YAML translation + quaternion) into the world frame, applied to both scans first."),
    transform_after: Optional[Path] = typer.Option(None, "--transform-after", help="A different transform for the after scan."),
    intrinsics: Optional[Path] = typer.Option(None, "--intrinsics", help="Intrinsics JSON for depth-PNG input [default: PNG-STEM.json or intrinsics.json beside it]."),
    intrinsics_after: Optional[Path] = typer.Option(None, "--intrinsics-after", help="Intrinsics for the after depth PNG, if they differ."),
    ground: Optional[GroundMethod] = typer.Option(None, "--ground", help="Ground removal: ransac (default), height or none."),
    crop: Optional[str] = typer.Option(None, "--crop", help="Keep only xmin,ymin,zmin,xmax,ymax,zmax (world frame, metres)."),
    cluster_eps: Optional[float] = typer.Option(None, "--cluster-eps", help=f"Euclidean clustering link distance in metres; 0 turns it off [default: {_D.segment.cluster_eps_m}]."),
    no_outliers: bool = typer.Option(False, "--no-outliers", help="Skip local outlier removal."),
    no_wires: bool = typer.Option(False, "--no-wires", help="Keep straight level runs (trellis wires) in the tree."),
    no_rays: bool = typer.Option(False, "--no-rays", help="Do not use the after scan's rays (its AFTER-STEM.scanners.json positions and LAS point_source_id) where it has them."),
    max_yaw: Optional[float] = typer.Option(None, "--max-yaw", help=f"Largest expected yaw between scans in degrees [default: {_D.register.max_yaw_deg}]."),
    min_fitness: Optional[float] = typer.Option(None, "--min-fitness", help=f"Stop if the share of after points within {_D.register.eval_distance_m} m of the before scan is below this [default: {_D.register.min_fitness}]."),
    max_rmse: Optional[float] = typer.Option(None, "--max-rmse", help=f"Stop if the ICP inlier RMSE exceeds this many metres [default: {_D.register.max_rmse_m}]."),
    force: bool = typer.Option(False, "--force", help="Write labels even if the alignment fails the quality gate."),
    seed: Optional[int] = typer.Option(None, "--seed", help=f"Seed of every random choice [default: {_D.seed}]."),
    config: Optional[Path] = typer.Option(None, "--config", help="Start from this config JSON (or an earlier run's sidecar); options given here override it."),
    as_json: bool = typer.Option(False, "--json", help="Print the sidecar JSON instead of the table."),
    dataset: Optional[Path] = typer.Option(None, "--dataset", help="Also add (or replace) this tree's row in a tree dataset, as a new version."),
    tree_id: Optional[str] = typer.Option(None, "--tree-id", help="The row's tree id with --dataset [default: the before file's folder name]."),
) -> None:
    """Label each point of BEFORE: **1** removed by the pruner, **0** kept, **255** not tree.

    Reads both scans, moves them by `--transform`, segments the tree (ground, crop
    box, Euclidean clustering, outliers), aligns AFTER onto BEFORE (global search +
    robust ICP), and labels by kd-tree change detection, with the after scan's rays where
    it says where each point was measured from (`AFTER-STEM.scanners.json` and LAS
    `point_source_id`, as `prune-data synth` writes them). Writes a LAZ 1.4 with the
    extra dimensions `prune_label` and `change_distance`, and `OUTPUT.json` with the
    config, the transform, fitness, RMSE, counts and timings.
    """
    try:
        base = load_config(LabelConfig, config) if config is not None else LabelConfig()
        cfg = build_label_config(
            base, method=method, radius=radius, ground=ground, crop=crop, cluster_eps=cluster_eps,
            no_outliers=no_outliers, no_wires=no_wires, max_yaw=max_yaw, min_fitness=min_fitness, max_rmse=max_rmse,
            force=force, seed=seed, no_rays=no_rays,
        )
        commit = None
        if dataset is not None:
            from prune_data.dataset import check_tree_id, check_write_target

            tree_id = check_tree_id(tree_id or before.resolve().parent.name)
            check_write_target(dataset)
            written: dict[str, int] = {}

            def commit(result: LabelResult, pair: ScanPair) -> None:
                status.update(f"writing {tree_id} into {dataset} ...")
                written["version"] = _label_into_dataset(dataset, tree_id, before, after, pair, result, cfg)

        with err.status("labelling") as status:
            result, out_path = label_files(
                before, after, output, cfg,
                transform=transform, transform_after=transform_after,
                intrinsics=intrinsics, intrinsics_after=intrinsics_after,
                overwrite=overwrite, progress=lambda stage: status.update(f"{stage} ..."), before_rename=commit,
                other_inputs=(config,) if config is not None else (),
            )
    except PruneDataError as exc:
        fail(exc)
    if dataset is not None:
        err.print(f"{dataset}: tree {tree_id} written as version {written['version']}")
    if as_json:
        out.print_json(sidecar_path(out_path).read_text())
    else:
        out.print(summary_table(result, out_path, after, cfg))


def _label_into_dataset(dataset: Path, tree_id: str, before: Path, after: Path, pair: ScanPair, result: LabelResult,
                        cfg: LabelConfig) -> int:
    from prune_data.config import config_hash
    from prune_data.dataset import commit_properties, write_records
    from prune_data.dataset_io import pair_record, read_meta

    sources = {before.name: pair.sha256["before"], after.name: pair.sha256["after"]}
    record = pair_record(tree_id, pair.before, pair.after, result, cfg, meta=read_meta(before.parent), sources=sources)
    props = commit_properties(f"label {tree_id}", config_sha256=config_hash(cfg), sources=sources)
    return write_records(dataset, [record], message=f"label {tree_id} from {before.name} and {after.name}", properties=props)


class ExampleFormat(str, enum.Enum):
    LAZ = "laz"
    LAS = "las"
    PLY = "ply"
    XYZ = "xyz"


@app.command(
    "make-example",
    epilog="**Examples**\n\nprune-data make-example example/\n\nprune-data make-example pair7/ --seed 7 --density 200000",
)
def make_example(
    out_dir: Path = typer.Argument(..., help="Folder to write before.*, after.*, truth.npz and truth.json into."),
    seed: int = typer.Option(0, "--seed", help="Seed of the random tree, pruning, scans and misalignment."),
    density: float = typer.Option(40000.0, "--density", help="Surface points per square metre before visibility."),
    fmt: ExampleFormat = typer.Option(ExampleFormat.LAZ, "--format", help="File format of the two scans."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an earlier example pair in OUT_DIR (only one this command made)."),
) -> None:
    """Make a small synthetic before/after pair with known labels (a pruned random cylinder tree, ground and a pole, a re-scan offset)."""
    from prune_data.outputs import Kind, staged_dir
    from prune_data.synth.pairs import make_pair, write_pair

    try:
        if not (np.isfinite(density) and density > 0):
            raise ConfigError(f"--density must be a positive number, got {density}")
        with err.status("making example pair"), staged_dir(out_dir, Kind.EXAMPLE, overwrite=overwrite) as stage:
            pair = make_pair(seed, density_per_m2=density)
            staged = write_pair(pair, stage, suffix=f".{fmt.value}", overwrite=True)
            counts = json.loads(staged["truth_json"].read_text())["counts"]
        paths = {k: out_dir / p.name for k, p in staged.items()}
    except PruneDataError as exc:
        fail(exc)
    out.print(
        f"wrote {paths['before']} ({counts['before']:,} points, {counts['removed']:,} removed), "
        f"{paths['after']} ({counts['after']:,} points), {paths['truth']}"
    )


class SynthStructure(str, enum.Enum):
    MIXED = "mixed"
    TWO_D = "2d"
    SPINDLE = "spindle"


class SynthSensor(str, enum.Enum):
    TLS = "tls"
    TOF = "tof"


@app.command(
    epilog=(
        "**Examples**\n\n"
        "prune-data synth --out orchard/\n\n"
        "prune-data synth --out spindles/ --trees 6 --structure spindle --seed 3\n\n"
        "prune-data synth --out lab/ --trees 2 --sensor tof --overwrite\n\n"
        "prune-data synth --models ../shared/data/qsm_models --out orchard_real/\n\n"
        "prune-data synth --rows --out rows/"
    )
)
def synth(
    out_dir: Path = typer.Option(..., "--out", help="Folder for the orchard: one folder per tree and manifest.json."),
    trees: int = typer.Option(21, "--trees", help="Number of trees."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice; the same seed gives the same files."),
    structure: SynthStructure = typer.Option(SynthStructure.MIXED, "--structure", help="mixed (the paper's: three 2D rows, one spindle row), 2d or spindle."),
    sensor: SynthSensor = typer.Option(SynthSensor.TLS, "--sensor", help="tls (RIEGL VZ-400-like) or tof (Azure Kinect NFOV)."),
    angular_step: float = typer.Option(0.1, "--angular-step", help="TLS angular step in degrees (smaller: denser)."),
    noise: float = typer.Option(0.003, "--noise", help="TLS range noise (standard deviation) in metres."),
    workers: int = typer.Option(2, "--workers", help="Trees simulated in parallel."),
    models: Optional[list[Path]] = typer.Option(
        None, "--models", metavar="PATH", help="Real tree geometry: a folder of tree models, or model files (repeat the option): CearLab "
                               "QSM .txt, TreeQSM .csv, AdTree skeleton .ply. Replaces the procedural trees and --trees."),
    variants: int = typer.Option(2, "--variants", help="With --models: rows, each holding every model once (own yaw, tilt, pruning)."),
    rows: bool = typer.Option(False, "--rows", help="Scan each row whole instead of tree by tree: rows/r<K>/before.laz and after.laz "
                              "with each point's true tree and label (extra dimensions true_tree, true_label), for prune-data split."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an earlier orchard of this command in OUT (nothing else)."),
) -> None:
    """Simulate an orchard with ground truth: pruned trees scanned before and after.

    The trees are procedural apple trees, or real trees read from cylinder models
    (`--models`). Per tree: `before.laz`, `after.laz`, `meta.json` and `truth/` (per-point
    labels and part ids of the before cloud, true skeleton and cuts as Parquet, true mesh as
    PLY, true `T_before_after`); a `manifest.json` for the orchard. With `--rows`, each row is
    one TLS campaign from both alleys instead: `rows/r<K>/before.laz`, `after.laz`, `trees.json`
    and `truth/T_before_after.json`.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from prune_data.outputs import Kind, check_dir_output
    from prune_data.synth.orchard import SynthConfig, layout, synthesize
    from prune_data.synth.sensors import TLSConfig

    try:
        if trees < 1:
            raise ConfigError(f"--trees must be at least 1, got {trees}")
        if workers < 1:
            raise ConfigError(f"--workers must be at least 1, got {workers}")
        model_files = _model_files(models or [])
        check_dir_output(out_dir, Kind.ORCHARD, overwrite=overwrite, inputs=model_files)
        config = SynthConfig(trees=trees, seed=seed, structure=structure.value, sensor=sensor.value,
                             tls=TLSConfig(angular_step_deg=angular_step, range_noise_m=noise), workers=workers,
                             models=tuple(str(p.resolve()) for p in model_files), variants=variants, rows=rows)
        with Progress(TextColumn("simulating"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      TextColumn("{task.description}"), console=err) as bar:
            task = bar.add_task("", total=len(layout(config)) if rows else config.trees)
            manifest = synthesize(config, out_dir, overwrite=overwrite,
                                  progress=lambda name: bar.update(task, advance=1, description=name))
    except PruneDataError as exc:
        fail(exc)
    if rows:
        metas = manifest["rows"]
        out.print(f"wrote {len(metas)} row scans of {sum(m['trees'] for m in metas)} trees to {out_dir / 'rows'} in "
                  f"{manifest['seconds']:.0f} s: {sum(m['cuts'] for m in metas)} cuts, "
                  f"{sum(m['points']['before'] for m in metas):,} + {sum(m['points']['after'] for m in metas):,} points")
        return
    metas = manifest["trees"]
    cuts = [m["cuts"] for m in metas]
    pts = [m["points"]["before"] for m in metas]
    out.print(
        f"wrote {len(metas)} trees to {out_dir} in {manifest['seconds']:.0f} s: "
        f"{sum(cuts)} cuts ({min(cuts)}-{max(cuts)} per tree), median {int(np.median(pts)):,} points per before scan"
    )


def _model_files(paths: list[Path]) -> list[Path]:
    """The model files named, a folder standing for its files with a model suffix (sorted)."""
    from prune_data.dataset_io import MODEL_SUFFIXES

    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in MODEL_SUFFIXES)
            if not found:
                raise InputError(p, f"holds no tree model ({', '.join(MODEL_SUFFIXES)})")
            files.extend(found)
        elif not p.exists():
            raise InputError(p, "no such file or folder")
        else:
            files.append(p)
    return files


def _is_cylinder_model(path: Path) -> bool:
    """A QSM text starts with a cylinder count alone on its line; a TreeQSM table with a 'radius' header."""
    with open(path, errors="replace") as fh:
        first = next((ln for ln in fh if ln.strip()), "").replace(",", " ").split()
    return (len(first) == 1 and first[0].replace(".", "", 1).isdigit()) or "radius" in [w.lower() for w in first]


@contextlib.contextmanager
def _naming(path: Path):
    """Reconstruction and cut errors know no file: name the one they came from."""
    from prune_data.errors import ReconstructionError, SkeletonError

    try:
        yield
    except (ReconstructionError, SkeletonError) as exc:
        raise InputError(path, str(exc)) from exc


def _tree_points(path: Path):
    """A cloud's tree points (a labelled LAZ drops its 255s) and labels if it has them."""
    from prune_data.io import read_cloud

    cloud = read_cloud(path)
    labels = None
    if cloud.las is not None and "prune_label" in cloud.las.point_format.extra_dimension_names:
        labels = np.asarray(cloud.las.prune_label)
    keep = np.ones(cloud.n_points, bool) if labels is None else labels != 255
    return cloud, keep, labels


@app.command(epilog="**Examples**\n\nprune-data model tree1.xyz -o tree1_model\n\nprune-data model before.labels.laz -o t3 --mesh t3_mesh.ply")
def model(
    cloud_path: Path = typer.Argument(..., help="A tree point cloud (a labelled LAZ uses its tree points)."),
    output: Path = typer.Option(..., "--output", "-o", help="Output stem: writes STEM.parquet and STEM.ply (AdTree's skeleton layout)."),
    mesh: Optional[Path] = typer.Option(None, "--mesh", help="Also write the cylinder mesh (.ply or .obj), in the input's coordinates like the skeleton."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace outputs this command wrote earlier (never the input cloud)."),
) -> None:
    """Reconstruct a skeleton with radii from a tree point cloud (the AdTree step)."""
    from prune_data.skeleton import reconstruct
    from prune_data.outputs import Kind, check_file_output
    from prune_data.synth.mesh import skeleton_mesh, write_ply
    from prune_data.treegraph import Skeleton, write_adtree_ply, write_skeleton_parquet

    try:
        outs = [output.with_name(output.name + ".parquet"), output.with_name(output.name + ".ply")] + ([mesh] if mesh else [])
        kinds = [Kind.SKELETON, Kind.SKELETON_PLY] + ([Kind.MESH] if mesh else [])
        if len({o.resolve() for o in outs}) < len(outs):
            raise ConfigError(f"--mesh {mesh} is the skeleton PLY's own path; give the mesh another name")
        for o, kind in zip(outs, kinds, strict=True):
            check_file_output(o, kind, overwrite=overwrite, inputs=[cloud_path])
        cloud, keep, _ = _tree_points(cloud_path)
        with err.status("reconstructing"), _naming(cloud_path):
            result = reconstruct(cloud.points_local[keep])
        world = Skeleton(result.skeleton.xyz_m + cloud.origin, result.skeleton.parent, result.skeleton.radius_m)
        write_skeleton_parquet(world, outs[0], extra={"radius_fitted": result.fitted})
        write_adtree_ply(world, outs[1], overwrite=overwrite)
        if mesh:  # in the frame of the skeleton files: the input's (world) coordinates, float64
            write_ply(skeleton_mesh(world), mesh, overwrite=overwrite)
    except PruneDataError as exc:
        fail(exc)
    if result.dropped_points:
        err.print(f"[yellow]warning:[/] {result.dropped_points:,} points lay apart from the tree and were left out")
    out.print(f"{world.n_vertices:,} vertices, {world.subtree_length_m[0]:.1f} m of branches, "
              f"{result.fitted.mean():.0%} of radii fitted, {len(result.leftover_points):,} points unexplained: {', '.join(map(str, outs))}")


@app.command(epilog="**Examples**\n\nprune-data cuts before.labels.laz -o cuts.parquet\n\nprune-data cuts before.labels.laz --skeleton tree.parquet --method algorithm1 -o cuts.parquet")
def cuts(
    labelled: Path = typer.Argument(..., help="A labelled LAZ (prune-data label's output)."),
    output: Path = typer.Option(..., "--output", "-o", help="Cuts as Parquet (x, y, z, nx, ny, nz, radius, vertex, source)."),
    skeleton: Optional[Path] = typer.Option(None, "--skeleton", help="A skeleton Parquet [default: reconstruct one from the cloud]."),
    method: str = typer.Option("refined", "--method", help="refined or algorithm1 (the paper's)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a cuts table this toolchain wrote earlier (never an input)."),
) -> None:
    """Define the cuts where the labels change from kept to removed along the skeleton."""
    from prune_data.cuts import CutMethod, define_cuts, write_cuts_parquet
    from prune_data.outputs import Kind, check_file_output
    from prune_data.skeleton import reconstruct
    from prune_data.treegraph import Skeleton, read_skeleton_parquet

    try:
        if method not in {m.value for m in CutMethod}:
            raise ConfigError(f"--method must be one of {', '.join(m.value for m in CutMethod)}, got {method!r}")
        check_file_output(output, Kind.CUTS, overwrite=overwrite, inputs=[labelled, skeleton])
        cloud, keep, labels = _tree_points(labelled)
        if labels is None:
            raise ConfigError(f"{labelled}: has no prune_label dimension; label it first (prune-data label)")
        with _naming(labelled):
            if skeleton is not None:
                s = read_skeleton_parquet(skeleton)
                skel = Skeleton(s.xyz_m - cloud.origin, s.parent, s.radius_m)
            else:
                with err.status("reconstructing"):
                    skel = reconstruct(cloud.points_local[keep]).skeleton
            found = define_cuts(skel, cloud.points_local, labels, method=CutMethod(method))
        write_cuts_parquet(output, [c.position_m + cloud.origin for c in found], [c.normal for c in found],
                           [c.radius_m for c in found], [c.vertex for c in found], [c.source for c in found], overwrite=overwrite)
    except PruneDataError as exc:
        fail(exc)
    out.print(f"{len(found)} cuts ({method}) written to {output}")


@app.command("propose-cuts", epilog="**Examples**\n\nprune-data propose-cuts tree1.xyz --structure spindle -o cuts.parquet\n\nprune-data propose-cuts Apple_11_10_13.txt --structure spindle -o cuts.parquet\n\nprune-data propose-cuts model.parquet --structure 2d -o cuts.parquet")
def propose_cuts_cmd(
    source: Path = typer.Argument(..., help="A skeleton (Parquet, AdTree PLY), a cylinder model (QSM text, TreeQSM CSV), or a tree point cloud to reconstruct first."),
    structure: str = typer.Option(..., "--structure", help="2d or spindle (sets the thick-lateral ratio, 1/2 or 1/3), or model: "
                                                            "the young-wood rules only, for trees of any training (QSM models)."),
    output: Path = typer.Option(..., "--output", "-o", help="Cuts as Parquet (x, y, z, nx, ny, nz, radius, vertex, source = rule)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a cuts table this toolchain wrote earlier (never an input)."),
) -> None:
    """Propose cuts for a tree without labels, by the simulator's pruning rule engine."""
    from prune_data.cuts import write_cuts_parquet
    from prune_data.outputs import Kind, check_file_output
    from prune_data.skeleton import reconstruct
    from prune_data.synth.rules import RULE_STRUCTURES, RuleConfig, propose_cuts
    from prune_data.treegraph import read_skeleton_parquet

    try:
        if structure not in RULE_STRUCTURES:
            raise ConfigError(f"--structure must be one of {', '.join(RULE_STRUCTURES)}, got {structure!r}")
        check_file_output(output, Kind.CUTS, overwrite=overwrite, inputs=[source])
        if not source.is_file():
            raise InputError(source, "no such file")
        suffix = source.suffix.lower()
        if suffix == ".parquet":
            skel, origin = read_skeleton_parquet(source), np.zeros(3)
        elif (suffix in (".txt", ".csv") and _is_cylinder_model(source)) or (
                suffix == ".ply" and b"element edge" in source.read_bytes()[:2048]):
            from prune_data.dataset_io import read_model

            skel, origin = read_model(source), np.zeros(3)
        else:
            cloud, keep, _ = _tree_points(source)
            with err.status("reconstructing"), _naming(source):
                skel, origin = reconstruct(cloud.points_local[keep]).skeleton, cloud.origin
        found = propose_cuts(skel, RuleConfig.for_structure(structure))
        write_cuts_parquet(output, [c.position_m + origin for c in found], [c.normal for c in found], [c.radius_m for c in found],
                           [c.vertex for c in found], [f"rule:{c.rule.value}" for c in found], overwrite=overwrite)
    except PruneDataError as exc:
        fail(exc)
    out.print(f"{len(found)} cuts proposed ({', '.join(sorted({c.rule.value for c in found})) or 'none'}) written to {output}")


@app.command(epilog="**Examples**\n\nprune-data split row_before.laz row_after.laz --out trees/\n\n"
                     "prune-data split block.copc.laz --out trees/ --prefix r3_\n\n"
                     "prune-data split rows/r0/before.laz rows/r0/after.laz --out r0_trees/ --overwrite\n\n"
                     "prune-data split rows/ --out split/ --workers 2   # then: prune-data dataset build split/ --out block.lance")
def split(
    before: Path = typer.Argument(..., help="Row scan before pruning (LAS/LAZ, COPC included; any size, it is streamed), or a folder of rows (<row>/before.* and <row>/after.*, the synth --rows layout): a block."),
    after: Optional[Path] = typer.Argument(None, help="The same row after pruning: registered onto BEFORE once, then split with the same trunks."),
    out_dir: Path = typer.Option(..., "--out", help="Folder to write: <tree_id>/before.laz (+ after.laz, in BEFORE's frame), meta.json, and split.json; for a block, one such folder per row."),
    prefix: str = typer.Option("t", "--prefix", help="Tree ids are PREFIX000, PREFIX001, ... along the row (ROW_PREFIX000 in a block)."),
    reach: float = typer.Option(2.0, "--reach", help="The farthest a crown reaches from its trunk in plan view, metres."),
    chunk_points: int = typer.Option(2_000_000, "--chunk-points", help="Points read per chunk of each streamed pass."),
    workers: int = typer.Option(1, "--workers", min=1, help="Rows of a block split at once (each holds one row's voxels)."),
    executor: Executor = typer.Option(Executor.LOCAL, "--executor", help="local (worker processes) or ray (Ray tasks), for a block."),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="With --executor ray: the cluster to join."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an earlier split in OUT (nothing else)."),
    as_json: bool = typer.Option(False, "--json", help="Print split.json instead of the table (for a block: the rows' split.json by row)."),
) -> None:
    """Split a row scan into one folder per tree, ready for `prune-data dataset build`.

    Streams the file: finds the ground, the trunks standing on it, and gives each piece of wood
    to the tree it grows from, along the wood (an interlocking branch goes to its own tree).
    Trellis wires and posts carry no wood between trees. With AFTER, both campaigns get the same
    tree ids. Two trunks too close to separate are named, never cut apart by guesswork. A
    folder of rows is split row by row, --workers rows at once, into OUT/<row>/.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from prune_data.split import SplitConfig, split_block, split_rows

    try:
        config = SplitConfig(prefix=prefix, reach_m=reach, chunk_points=chunk_points)  # checks the tree ids too
        if ray_address is not None and executor is not Executor.RAY:
            raise ConfigError("--ray-address needs --executor ray")
        if before.is_dir():
            if after is not None:
                raise ConfigError(f"{before} is a folder of rows: each row's after scan is <row>/after.*, give no AFTER")
            with Progress(TextColumn("splitting rows"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                          TextColumn("{task.description}"), console=err) as bar:
                from prune_data.split import find_rows

                task = bar.add_task("", total=len(find_rows(before)))
                summaries = split_block(before, out_dir, config, overwrite=overwrite, workers=workers, executor=executor,
                                        ray_address=ray_address, progress=lambda row: bar.update(task, advance=1, description=row))
        else:
            if workers > 1 or executor is not Executor.LOCAL:
                raise ConfigError("--workers and --executor split the rows of a block (a folder); one row is one stream")
            with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                          TimeElapsedColumn(), console=err) as bar:
                task = bar.add_task("splitting", total=1.0)

                def progress(stage: str, done: int, total: int) -> None:
                    bar.update(task, description=stage, completed=done / max(total, 1))

                summaries = {"": split_rows(before, after, out_dir, config, overwrite=overwrite, progress=progress)}
    except PruneDataError as exc:
        fail(exc)
    for summary in summaries.values():
        for line in summary.merged:
            err.print(f"[yellow]merged[/yellow] {line}")
    if as_json:
        shown = summaries[""].as_dict() if "" in summaries else {k: v.as_dict() for k, v in summaries.items()}
        out.print_json(json.dumps(shown))
        return
    block = "" not in summaries
    table = Table(title=f"{sum(len(s.trees) for s in summaries.values())} trees split from {before.name} into {out_dir}")
    for col in ("tree", "x", "y", "trunk radius mm", "points before", "points after"):
        table.add_column(col, justify="right")
    for summary in summaries.values():
        for t in summary.trees:
            table.add_row(t["tree_id"], f"{t['position_world'][0]:.2f}", f"{t['position_world'][1]:.2f}",
                          f"{t['trunk_radius_m'] * 1000:.0f}", f"{t['points_before']:,}", f"{t['points_after']:,}")
    out.print(table)
    assigned = sum(s.counts["assigned_before"] for s in summaries.values())
    total = sum(s.counts["points_before"] for s in summaries.values())
    posts = sum(len(s.posts) for s in summaries.values())
    rows = f" in {len(summaries)} rows" if block else ""
    out.print(f"{assigned:,} of {total:,} before points in trees{rows}; posts left out: {posts}; "
              f"{sum(s.seconds['total'] for s in summaries.values()):.1f} s of splitting")


@app.command(epilog="**Examples**\n\nprune-data view before.labels.laz\n\nprune-data view before.labels.laz --save tree.rrd\n\n"
             "prune-data view trees.lance@v1.0 --tree r0_t03 --save r0_t03.rrd")
def view(
    source: str = typer.Argument(..., help="A labelled LAZ (prune-data label's output) or a dataset PATH, PATH@VERSION "
                                 "or PATH@TAG."),
    tree: Optional[str] = typer.Option(None, "--tree", help="The tree of the dataset to show (its tree id)."),
    save: Optional[Path] = typer.Option(None, "--save", help="Write the recording to this .rrd file instead of opening "
                                        "a viewer (needs no display)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a recording this command wrote earlier."),
) -> None:
    """Look at what labelling decided: removed, kept and not-tree points, the change distance, the
    aligned after scan, the skeleton with its radii and the cuts with their normals (rerun; the
    `view` extra). A labelled LAZ's skeleton and cuts are made here from its labels."""
    import os
    import sys

    from prune_data.extras import require
    from prune_data.outputs import Kind, atomic_path, check_file_output
    from prune_data.view import scene_from_dataset, scene_from_labelled, spawn_view, write_view_recording

    try:
        require("view", "prune-data view")
        source_path = Path(source.split("@")[0])  # a dataset reference's folder, or the cloud
        from_dataset = source_path.is_dir()
        if from_dataset and tree is None:
            raise ConfigError(f"{source}: a dataset needs --tree ID (prune-data dataset show {source} lists them)")
        if not from_dataset and tree is not None:
            raise ConfigError(f"--tree {tree}: {source} is a labelled cloud, not a dataset; drop --tree")
        if save is not None:
            check_file_output(save, Kind.VIEW_RECORDING, overwrite=overwrite, inputs=[source_path])
        elif not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            rerun = Path(sys.executable).parent / "rerun"
            raise ConfigError("no display to open a viewer on: write the recording with --save TREE.rrd, then open it "
                              f"with `{rerun} TREE.rrd`, or in a browser with `{rerun} --serve-web --bind 127.0.0.1 "
                              "TREE.rrd` and http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy")
        with err.status("reading"), _naming(source_path):
            scene = scene_from_dataset(source, tree) if from_dataset else scene_from_labelled(Path(source))
        if save is None:
            spawn_view(scene)
            return
        with atomic_path(save, overwrite=overwrite) as tmp:
            write_view_recording(scene, tmp)
    except PruneDataError as exc:
        fail(exc)
    for note in scene.notes:
        err.print(f"[yellow]note:[/] {note}")
    out.print(f"{save}: {int((scene.labels == 1).sum()):,} removed, {int((scene.labels == 0).sum()):,} kept, "
              f"{len(scene.cut_radius_m)} cuts; open it with `{Path(sys.executable).parent / 'rerun'} {save}`")


from prune_data.cli_dataset import dataset_app  # noqa: E402  (registers the sub-commands on import)

app.add_typer(dataset_app, name="dataset")


if __name__ == "__main__":
    app()
