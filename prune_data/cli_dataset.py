"""``prune-data dataset ...``: build, inspect, version, tag, compare, export, verify and optimize tree datasets.

Takes dataset paths (``PATH``, ``PATH@VERSION``, ``PATH@TAG``) and source folders or files,
and gives new versions, tables and exported files; errors are one red line and exit 1.

Usage::

    prune-data dataset build orchard/ --out trees.lance
    prune-data dataset show trees.lance@v1.0
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.markup import escape
from rich.table import Table

from prune_data.cli_console import err, fail, out
from prune_data.errors import ConfigError, PruneDataError
from prune_data.workers import Executor

dataset_app = typer.Typer(help="Versioned tree datasets (Lance): build, log, tag, show, diff, export, verify, optimize.",
                          no_args_is_help=True, rich_markup_mode="markdown")


def _meta(structure, variety, site, row, source) -> dict:
    return {k: v for k, v in {"structure": structure, "variety": variety, "site": site, "row": row, "source": source}.items() if v is not None}


@dataset_app.command(epilog="**Examples**\n\nprune-data dataset build orchard/ --out trees.lance\n\n"
                     "prune-data dataset build campaign2/ --out trees.lance --overwrite --skip-failed\n\n"
                     "prune-data dataset build split/ --out block.lance --workers 2   # a split block: all its rows\n\n"
                     "prune-data dataset build split/r* --out block.lance --executor ray --ray-address auto")
def build(
    src_dirs: list[Path] = typer.Argument(..., help="Folders of <tree_id>/before.* + <tree_id>/after.* (optional meta.json; the prune-data synth and prune-data split layouts); several folders, or a prune-data split block folder (its rows), make one version."),
    out_path: Path = typer.Option(..., "--out", help="The dataset to write (a folder, e.g. trees.lance)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Write a new version holding only these trees into an existing dataset (older versions stay readable), or clear a half-written one."),
    skip_failed: bool = typer.Option(False, "--skip-failed", help="Leave out trees whose labelling fails instead of writing nothing."),
    config: Optional[Path] = typer.Option(None, "--config", help="Label config JSON (or a label sidecar) for every pair."),
    workers: int = typer.Option(1, "--workers", min=1, help="Pairs labelled at once (worker processes, or Ray CPUs of a local Ray instance)."),
    executor: Executor = typer.Option(Executor.LOCAL, "--executor", help="local (worker processes) or ray (Ray tasks: a local instance of --workers CPUs, or the cluster at --ray-address)."),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="With --executor ray: the cluster to join (e.g. auto, or ray://head:10001)."),
) -> None:
    """Label every before/after pair of SRC_DIRS into a dataset, as one new version.

    The pairs are labelled, reconstructed and cut in parallel (--workers, --executor ray);
    the dataset's rows are written in the folders' order, so the version is the same
    whatever the workers. The progress bar counts every pair of every folder.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from prune_data.config import load_config
    from prune_data.dataset_io import build_dataset, find_block_pairs
    from prune_data.label import LabelConfig

    try:
        if ray_address is not None and executor is not Executor.RAY:
            raise ConfigError("--ray-address needs --executor ray")
        cfg = load_config(LabelConfig, config) if config else LabelConfig()
        n = len(find_block_pairs(src_dirs))
        with Progress(TextColumn("building"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                      TextColumn("{task.description}"), console=err) as bar:
            task = bar.add_task("", total=n)
            version, skipped = build_dataset(src_dirs, out_path, cfg, overwrite=overwrite, skip_failed=skip_failed,
                                             workers=workers, executor=executor, ray_address=ray_address,
                                             progress=lambda tid: bar.update(task, advance=1, description=tid))
    except PruneDataError as exc:
        fail(exc)
    for s in skipped:
        err.print(f"[yellow]skipped[/] {s}")
    out.print(f"{out_path}: version {version}, {n - len(skipped)} trees")


@dataset_app.command(epilog="**Examples**\n\nprune-data dataset log trees.lance")
def log(path: Path = typer.Argument(..., help="The dataset.")) -> None:
    """Versions with time, message, rows and tags."""
    from prune_data.dataset import log as dataset_log

    try:
        entries = dataset_log(path)
    except PruneDataError as exc:
        fail(exc)
    t = Table(title=str(path))
    for c in ("version", "time (UTC)", "rows", "tags", "message", "tool"):
        t.add_column(c)
    for e in entries:
        t.add_row(str(e["version"]), e["time"].strftime("%Y-%m-%d %H:%M:%S"), str(e["rows"]), ", ".join(e["tags"]), e["message"], e["tool"])
    out.print(t)
    damaged = [e for e in entries if e["missing"]]
    for e in damaged:
        err.print(f"[red]{path}: version {e['version']} lacks data file {e['missing'][0]}"
                  + (f" and {len(e['missing']) - 1} more" if len(e["missing"]) > 1 else "") + "[/]", soft_wrap=True, highlight=False)
    if damaged:
        fail(f"{path}: {len(damaged)} of {len(entries)} versions lack data files (dataset verify PATH@VERSION says more)")


@dataset_app.command("tag", epilog="**Examples**\n\nprune-data dataset tag trees.lance v1.0\n\nprune-data dataset tag trees.lance before-relabel --version 3")
def tag_cmd(
    path: Path = typer.Argument(..., help="The dataset."),
    name: str = typer.Argument(..., help="Tag name (letters, digits, '_', '.', '-')."),
    version: Optional[int] = typer.Option(None, "--version", help="Version to tag [default: the latest]."),
) -> None:
    """Name a version, so that PATH@NAME reads it forever."""
    from prune_data.dataset import tag

    try:
        v = tag(path, name, version)
    except PruneDataError as exc:
        fail(exc)
    out.print(f"{path}: tagged version {v} as {name}")


@dataset_app.command(epilog="**Examples**\n\nprune-data dataset optimize trees.lance --dry-run\n\n"
                     "prune-data dataset optimize trees.lance\n\nprune-data dataset optimize trees.lance --older-than 0")
def optimize(
    path: Path = typer.Argument(..., help="The dataset."),
    older_than: float = typer.Option(14.0, "--older-than", min=0.0, help="Remove untagged versions older than this many "
                                     "days (0: every untagged version but the latest)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Say which versions would be removed; change nothing."),
) -> None:
    """Compact the latest version's fragments and remove old untagged versions (every tagged version stays).

    A run pins the dataset version it ran on: tag that version (`dataset tag`) before removing it."""
    from prune_data.dataset import optimize as optimize_dataset

    try:
        r = optimize_dataset(path, older_than_days=older_than, dry_run=dry_run)
    except PruneDataError as exc:
        fail(exc)
    kept = ", ".join(f"{n} (version {v})" for n, v in sorted(r.kept_tags.items(), key=lambda t: t[1])) or "none"
    removed = ", ".join(map(str, r.versions_removed)) or "none"
    if dry_run:
        out.print(f"{path}: would remove versions {removed}; {r.fragments_before} fragments at version {r.version}; "
                  f"tags kept: {kept}")
        return
    out.print(f"{path}: version {r.version}, fragments {r.fragments_before} -> {r.fragments_after}; removed versions "
              f"{removed} ({r.bytes_removed / 1e6:.1f} MB); tags kept: {kept}")


@dataset_app.command(epilog="**Examples**\n\nprune-data dataset show trees.lance\n\nprune-data dataset show trees.lance@v1.0")
def show(ref: str = typer.Argument(..., help="PATH, PATH@VERSION or PATH@TAG.")) -> None:
    """A summary: trees, points, cuts per tree, structure, source."""
    from prune_data.dataset import summary

    try:
        rows = summary(ref).to_pylist()
    except PruneDataError as exc:
        fail(exc)
    t = Table(title=f"{ref}: {len(rows)} trees, {sum(r['n_before'] or 0 for r in rows):,} before points")
    for c in ("tree", "structure", "variety", "source", "before points", "after points", "cuts", "fitness"):
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(r["tree_id"], r["structure"] or "", r["variety"] or "", r["source"] or "", f"{r['n_before']:,}",
                  "-" if r["n_after"] is None else f"{r['n_after']:,}", "-" if r["n_cuts"] is None else str(r["n_cuts"]),
                  "-" if r["registration_fitness"] is None else f"{r['registration_fitness']:.3f}")
    out.print(t)


@dataset_app.command(epilog="**Examples**\n\nprune-data dataset diff trees.lance@1 trees.lance@2\n\nprune-data dataset diff trees.lance@v1.0 trees.lance")
def diff(ref_a: str = typer.Argument(..., help="PATH@A."), ref_b: str = typer.Argument(..., help="PATH@B.")) -> None:
    """Which trees were added, removed or changed from A to B, and in which columns."""
    from prune_data.dataset import diff as dataset_diff

    try:
        d = dataset_diff(ref_a, ref_b)
    except PruneDataError as exc:
        fail(exc)
    out.print(f"added ({len(d['added'])}): {', '.join(d['added']) or '-'}")
    out.print(f"removed ({len(d['removed'])}): {', '.join(d['removed']) or '-'}")
    out.print(f"changed ({len(d['changed'])}):" + ("" if d["changed"] else " -"))
    for tid, cols in d["changed"].items():
        out.print(f"  {tid}: {', '.join(cols)}")


@dataset_app.command(epilog="**Examples**\n\nprune-data dataset export trees.lance@v1.0 --out export/")
def export(
    ref: str = typer.Argument(..., help="PATH, PATH@VERSION or PATH@TAG."),
    out_dir: Path = typer.Option(..., "--out", help="Folder to create."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an earlier export of this command (never the dataset, nor a folder holding it)."),
) -> None:
    """Write a version as plain files: LAZ per cloud (with prune_label), Parquet for trees, skeletons and cuts."""
    from prune_data.dataset_io import export_dataset

    try:
        with err.status("exporting"):
            counts = export_dataset(ref, out_dir, overwrite=overwrite)
    except PruneDataError as exc:
        fail(exc)
    out.print(f"{out_dir}: {counts['trees']} trees, {counts['skeleton_vertices']:,} skeleton vertices, {counts['cuts']} cuts")


@dataset_app.command(epilog="**Examples**\n\nprune-data dataset verify trees.lance\n\nprune-data dataset verify trees.lance@v1.0")
def verify(ref: str = typer.Argument(..., help="PATH, PATH@VERSION or PATH@TAG.")) -> None:
    """Re-hash and schema-check every row; exit 1 on any problem."""
    from prune_data.dataset import verify as dataset_verify

    try:
        with err.status("verifying"):
            n, problems = dataset_verify(ref)
    except PruneDataError as exc:
        fail(exc)
    for p in problems:
        err.print(f"[red]{escape(p)}[/]", soft_wrap=True, highlight=False)
    if problems:
        err.print(f"[bold red]error:[/] {ref}: {len(problems)} problems in {n} rows")
        raise typer.Exit(1)
    out.print(f"{ref}: {n} rows verified")


def _write_one(dataset: Path, record, message: str) -> int:
    from prune_data.dataset import commit_properties, write_records

    props = commit_properties(message, config_sha256=None, sources=record.source_sha256 or {})
    return write_records(dataset, [record], message=message, properties=props)


@dataset_app.command("add-annotated", epilog="**Examples**\n\nprune-data dataset add-annotated tree3.laz --tree-id t3 --label-field classification --dataset trees.lance\n\nprune-data dataset add-annotated tree4.ply --tree-id t4 --label-field cut --dataset trees.lance")
def add_annotated(
    cloud: Path = typer.Argument(..., help="LAS/LAZ/PLY whose field marks the points to cut."),
    tree_id: str = typer.Option(..., "--tree-id", help="The row's tree id."),
    label_field: str = typer.Option(..., "--label-field", help="classification, or the name of an extra dimension / PLY property."),
    dataset: Path = typer.Option(..., "--dataset", help="The dataset to add to (created if missing)."),
    cut_value: Optional[list[int]] = typer.Option(None, "--cut-value", help="Field values that mean 'cut' [default: any non-zero]."),
    structure: Optional[str] = typer.Option(None, "--structure"), variety: Optional[str] = typer.Option(None, "--variety"),
    site: Optional[str] = typer.Option(None, "--site"), row: Optional[str] = typer.Option(None, "--row"),
    source: str = typer.Option("tls", "--source", help="tls, tof, synthetic or model."),
) -> None:
    """Add a tree labelled by hand (an expert's annotation) instead of by change detection."""
    from prune_data.dataset_io import annotated_record

    try:
        rec = annotated_record(cloud, tree_id, label_field, meta=_meta(structure, variety, site, row, source),
                               cut_values=tuple(cut_value) if cut_value else None)
        version = _write_one(dataset, rec, f"add annotated {tree_id} from {cloud.name}")
    except PruneDataError as exc:
        fail(exc)
    out.print(f"{dataset}: {tree_id} ({int(rec.before_label.sum()):,} of {len(rec.before_label):,} points to cut) as version {version}")


@dataset_app.command("import-model", epilog="**Examples**\n\nprune-data dataset import-model Apple_11_10_13.txt --tree-id apple11 --dataset trees.lance\n\nprune-data dataset import-model tree1_skeleton.ply --tree-id adtree1 --dataset trees.lance\n\nprune-data dataset import-model Apple_1_TallSpindle.txt --tree-id apple1 --structure spindle --propose-cuts --dataset models.lance")
def import_model(
    model: Path = typer.Argument(..., help="CearLab QSM text (N, then x y z vx vy vz r), TreeQSM cylinder CSV, or AdTree skeleton PLY."),
    tree_id: str = typer.Option(..., "--tree-id", help="The row's tree id."),
    dataset: Path = typer.Option(..., "--dataset", help="The dataset to add to (created if missing)."),
    structure: Optional[str] = typer.Option(None, "--structure"), variety: Optional[str] = typer.Option(None, "--variety"),
    site: Optional[str] = typer.Option(None, "--site"), row: Optional[str] = typer.Option(None, "--row"),
    propose: bool = typer.Option(False, "--propose-cuts", help="Fill the cuts column with the pruning rule "
                                 "engine's proposals for --structure (2d, spindle, or model: the young-wood rules only)."),
) -> None:
    """Add a tree that comes as a cylinder model or skeleton: a row with a skeleton and no scans."""
    from prune_data.dataset_io import model_record
    from prune_data.synth.rules import RULE_STRUCTURES

    try:
        if propose and structure not in RULE_STRUCTURES:
            raise ConfigError(f"--propose-cuts needs --structure {' or '.join(RULE_STRUCTURES)}, got {structure!r}")
        rec = model_record(model, tree_id, meta=_meta(structure, variety, site, row, None),
                           propose_for=structure if propose else None)
        version = _write_one(dataset, rec, f"import model {tree_id} from {model.name}")
    except PruneDataError as exc:
        fail(exc)
    cuts = f", {len(rec.cuts)} proposed cuts" if rec.cuts is not None else ""
    out.print(f"{dataset}: {tree_id} ({len(rec.skeleton[0]):,} skeleton vertices{cuts}) as version {version}")


