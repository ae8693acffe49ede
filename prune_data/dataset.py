"""The versioned tree dataset: one row per tree in a Lance dataset on disk.

Takes labelled trees (clouds, labels, registration, skeletons, cuts, truth) and gives a
Lance dataset where every write is a new version, releases are tags, and any version
can be read back (``PATH@3``, ``PATH@v1.0``). Each commit records a message and
properties: tool version, command, config hash, SHA-256 of every source file. Rows
carry per-column hashes, so that ``diff`` needs no points and ``verify`` can re-hash
everything. The schema version is stored in the schema metadata and checked.

Usage::

    build_dataset(Path("orchard"), "trees.lance", LabelConfig())
    table = read_tree("trees.lance@v1.0", "r0_t00")
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import re
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from prune_data import __version__
from prune_data.errors import (
    ConfigError,
    DamagedDatasetError,
    DatasetConflictError,
    DatasetError,
    PruneDataError,
    SchemaVersionError,
    UnknownRefError,
)
from prune_data.geometry import check_shape
from prune_data.schema import HASHED, POINT_SCALE_M, SCHEMA_VERSION, decode_row, encode_row, schema  # noqa: F401 (re-exported)

STORAGE_VERSION = "2.2"
TREE_ID = re.compile(r"[A-Za-z0-9_.-]+")
"""A tree id matches this whole (``re.fullmatch``: no trailing newline slips through ``$``)."""
TREE_ID_MAX = 128


def check_tree_id(tree_id: str) -> str:
    """``tree_id`` if it is a valid id: letters, digits, '_', '.', '-', at most ``TREE_ID_MAX`` characters."""
    if not isinstance(tree_id, str) or not TREE_ID.fullmatch(tree_id):
        shown = repr(tree_id) if not isinstance(tree_id, str) or len(tree_id) <= 60 else repr(tree_id[:60]) + "..."
        raise ConfigError(f"tree id {shown} is invalid: use letters, digits, '_', '.', '-' only")
    if len(tree_id) > TREE_ID_MAX:
        raise ConfigError(f"tree id {tree_id[:40]!r}... is {len(tree_id)} characters long; at most {TREE_ID_MAX}")
    if tree_id in (".", ".."):
        raise ConfigError(f"tree id {tree_id!r} is invalid")
    return tree_id


def parse_ref(ref: str | Path) -> tuple[Path, int | str | None]:
    """``PATH``, ``PATH@3`` (version) or ``PATH@v1.0`` (tag)."""
    text = str(ref)
    if "@" in text and "/" not in text.rsplit("@", 1)[1]:
        path, version = text.rsplit("@", 1)
        if not version:
            raise DatasetError(f"{text}: empty version after '@'")
        return Path(path), int(version) if version.isdigit() else version
    return Path(text), None


def _is_dataset(path: Path) -> bool:
    return path.is_dir() and (path / "_versions").is_dir() and any((path / "_versions").glob("*.manifest"))


LANCE_ENTRIES = {"data", "_versions", "_transactions", "_indices", "_deletions", "_refs"}


def half_written(path: Path) -> bool:
    """Whether ``path`` is what a killed first write leaves: Lance's folders and no version manifest."""
    if not path.is_dir() or _is_dataset(path):
        return False
    names = {p.name for p in path.iterdir()}
    return bool(names) and names <= LANCE_ENTRIES


def check_write_target(path: str | Path) -> Path:
    """A path a write may create or add a version to: no ``@VERSION`` (writes always make a new version),
    no folder that is not a dataset, and not a half-written one."""
    text = str(path)
    if "@" in Path(text).name:
        raise ConfigError(f"{text}: a dataset to write is a folder path; '@' names a version to read, and every write "
                          "makes a new version (drop the '@...')")
    path = Path(text)
    if half_written(path):
        raise DatasetError(f"{path}: a half-written dataset (a first build was killed); clear it with "
                           "'prune-data dataset build ... --overwrite' or remove it")
    if path.exists() and not _is_dataset(path):
        raise DatasetError(f"{path}: exists and is not a Lance dataset")
    return path


def _named_file(message: str, root: Path) -> str | None:
    """The dataset file a Lance message names, relative to the dataset's folder."""
    for m in re.finditer(r"([\w./-]+\.(?:lance|manifest|txn|json))", message):
        found = m.group(1)
        parts = Path(found).parts
        for anchor in ("data", "_versions", "_transactions", "_refs", "_deletions", "_indices"):
            if anchor in parts:
                return str(Path(*parts[parts.index(anchor):]))
    return None


def damaged_tag_files(path: Path) -> list[str]:
    """Tag files under ``_refs/tags`` that are not JSON objects."""
    bad = []
    for f in sorted((path / "_refs" / "tags").glob("*.json")):
        try:
            ok = isinstance(json.loads(f.read_text()), dict)
        except (OSError, ValueError):
            ok = False
        if not ok:
            bad.append(str(f.relative_to(path)))
    return bad


def lance_error(path: Path, exc: Exception, *, doing: str) -> DatasetError:
    """One line for an error Lance raised while ``doing`` something with the dataset at ``path``."""
    message = " ".join(str(exc).split())
    low = message.lower()
    name = _named_file(message, path)
    if "refs" in low or "tag" in low:
        bad = damaged_tag_files(path)
        if bad:
            return DamagedDatasetError(f"{path}: tag file {bad[0]} is damaged ({doing})")
        if "not found" in low or "does not exist" in low:
            return UnknownRefError(f"{path}: {message.split(',')[0]}")
    if name and name.startswith("_versions") and "not found" in low:
        return UnknownRefError(f"{path}: no version file {name} ({doing})")
    if "conflict" in low:
        return DatasetConflictError(f"{path}: another writer committed first ({type(exc).__name__}); "
                                    "nothing was written, run it again")
    if name:
        what = "missing" if "not found" in low else "damaged or truncated"
        return DamagedDatasetError(f"{path}: file {name} is {what} ({doing}: {type(exc).__name__})")
    return DatasetError(f"{path}: {doing} failed ({type(exc).__name__}: {message[:200]})")


def open_dataset(ref: str | Path):
    """Open a dataset version; clear errors for non-datasets, unknown versions/tags and newer schemas."""
    import lance

    path, version = parse_ref(ref)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset")
    if not _is_dataset(path):
        raise DatasetError(f"{path}: not a Lance dataset")
    try:
        ds = lance.dataset(str(path), version=version)
    except (ValueError, OSError, RuntimeError) as exc:
        problem = lance_error(path, exc, doing=f"opening version {version!r}" if version is not None else "opening")
        if isinstance(problem, UnknownRefError) or version is not None and "not found" in str(exc).lower():
            raise UnknownRefError(f"{path}: unknown version or tag {version!r} (known: {_known_refs(path)})") from exc
        raise problem from exc
    meta = ds.schema.metadata or {}
    try:
        stored = int(meta.get(b"prune_schema_version", b"0"))
    except ValueError:
        stored = 0
    if stored > SCHEMA_VERSION:
        raise SchemaVersionError(f"{path}: written by a newer schema (version {stored}); this prune-data reads up to {SCHEMA_VERSION}")
    if stored < 1:
        raise SchemaVersionError(f"{path}: not a prune-data tree dataset (no schema version)")
    return ds


def _known_refs(path: Path) -> str:
    import lance

    try:
        ds = lance.dataset(str(path))
        versions = [v["version"] for v in ds.versions()]
        tags = list(ds.tags.list())
    except (ValueError, OSError, RuntimeError):
        return "none readable"
    return f"versions {versions[0]}-{versions[-1]}" + (f", tags {', '.join(tags)}" if tags else "")


def _array_bytes(arr: pa.Array) -> bytes:
    """Canonical bytes of an arrow array (nested lists and structs included)."""
    t = arr.type
    if pa.types.is_list(t) or pa.types.is_fixed_size_list(t):
        lengths = np.asarray(arr.value_lengths().fill_null(-1), dtype=np.int64).tobytes() if pa.types.is_list(t) else b""
        return lengths + _array_bytes(arr.flatten())
    if pa.types.is_struct(t):
        return b"".join(_array_bytes(arr.field(i)) for i in range(t.num_fields))
    if pa.types.is_string(t):
        return "\x1f".join("\x00" if v is None else v for v in arr.to_pylist()).encode()
    valid = np.asarray(arr.is_valid(), dtype=np.uint8).tobytes()
    return valid + np.asarray(arr.fill_null(0).to_numpy(zero_copy_only=False)).tobytes()


def _hash_columns(table: pa.Table) -> list[dict[str, str]]:
    out = []
    for i in range(table.num_rows):
        row = table.slice(i, 1)
        out.append({c: hashlib.sha256(_array_bytes(row[c].combine_chunks())).hexdigest() for c in HASHED})
    return out


def _finish(table: pa.Table) -> pa.Table:
    """Conform to the schema and add the per-column and content hashes."""
    table = table.select(HASHED).cast(pa.schema([f for f in schema() if f.name in HASHED]))
    hashes = _hash_columns(table)
    col = [json.dumps(h, sort_keys=True) for h in hashes]
    content = [hashlib.sha256(c.encode()).hexdigest() for c in col]
    table = table.append_column("column_sha256", pa.array(col)).append_column("content_sha256", pa.array(content))
    return table.select(schema().names).cast(schema())


@dataclass
class TreeRecord:
    """One tree's row before it is written; points are relative to ``origin`` (float64).

    ``meta`` holds the text features (structure, variety, site, row, source) and the capture
    dates; ``skeleton`` is (xyz, parent, radius); ``truth`` may hold ``label``, ``part``,
    ``skeleton`` and ``cuts``. :meth:`values` flattens it into the features of
    :mod:`prune_data.schema`, which decide how each is stored.
    """

    tree_id: str
    origin: np.ndarray
    before_xyz: np.ndarray
    before_label: np.ndarray | None = None
    after_xyz: np.ndarray | None = None
    T_before_after: np.ndarray | None = None
    registration_fitness: float | None = None
    registration_rmse: float | None = None
    meta: dict | None = None
    skeleton: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    cuts: list[dict] | None = None
    truth: dict | None = None
    label_config: dict | None = None
    source_sha256: dict | None = None

    def values(self) -> dict[str, Any]:
        """The row as ``{feature name: value}`` (see :data:`prune_data.schema.FEATURES`)."""
        check_tree_id(self.tree_id)
        meta, truth = self.meta or {}, self.truth or {}
        n_before = len(self.before_xyz)
        if self.before_label is not None:
            check_shape(self.before_label, (n_before,), f"{self.tree_id}: before labels")
        skel, tskel = self.skeleton, truth.get("skeleton")
        return {
            "tree_id": self.tree_id,
            **{k: meta.get(k) for k in ("structure", "variety", "site", "row", "source", "captured_before", "captured_after")},
            "origin": self.origin, "before_xyz": self.before_xyz, "after_xyz": self.after_xyz,
            "before_label": self.before_label, "T_before_after": self.T_before_after,
            "registration_fitness": self.registration_fitness, "registration_rmse": self.registration_rmse,
            "skeleton_xyz": None if skel is None else skel[0], "skeleton_parent": None if skel is None else skel[1],
            "skeleton_radius": None if skel is None else skel[2], "cuts": self.cuts,
            "truth_label": truth.get("label"), "truth_part": truth.get("part"),
            "truth_skeleton_xyz": None if tskel is None else tskel[0],
            "truth_skeleton_parent": None if tskel is None else tskel[1],
            "truth_skeleton_radius": None if tskel is None else tskel[2], "truth_cuts": truth.get("cuts"),
            "label_config": self.label_config, "source_sha256": self.source_sha256 or {},
            "n_before": n_before, "n_after": None if self.after_xyz is None else len(self.after_xyz),
            "n_cuts": None if self.cuts is None else len(self.cuts),
        }

    def table(self) -> pa.Table:
        return _finish(pa.table(encode_row(self.values())))


def commit_properties(message: str, *, config_sha256: str | None, sources: dict[str, str]) -> dict[str, str]:
    """Properties every commit records (all strings, as Lance stores them)."""
    return {
        "message": message,
        "tool": f"prune-data {__version__}",
        "command": " ".join(sys.argv),
        "config_sha256": config_sha256 or "",
        "sources_sha256": json.dumps(sources, sort_keys=True),
        "prune_schema_version": str(SCHEMA_VERSION),
    }


def write_records(path: str | Path, records: Iterator[TreeRecord] | list[TreeRecord], *, message: str | Callable[[], str],
                  properties: dict[str, str] | Callable[[], dict[str, str]], replace_all: bool = False) -> int:
    """Write rows as one new version: create, upsert by tree_id, or (``replace_all``) overwrite.

    Rows stream from ``records`` (an iterator is consumed lazily, so a build holds one
    tree in memory at a time); nothing is committed until all rows are written, so an
    interrupted write leaves the previous version as it was. A new dataset is written into
    a hidden staging folder beside ``path`` and renamed into place when complete, so a
    killed first write leaves no half-written dataset. ``message`` and ``properties`` may be
    callables, asked only once every row is written (a build knows its skipped trees and its
    sources' hashes only then). Returns the new version.
    """
    path = check_write_target(path)
    if _is_dataset(path) and not replace_all:
        return upsert(path, open_dataset(path), records, message=_now(message), properties=_now(properties))
    if _is_dataset(path):
        open_dataset(path)  # refuses a newer schema, or a dataset that is not a tree dataset, before overwriting it
    seen: set[str] = set()
    failed: list[BaseException] = []

    def batches() -> Iterator[pa.RecordBatch]:
        try:
            for r in records:
                if r.tree_id in seen:
                    raise DatasetError(f"{path}: tree id {r.tree_id!r} twice in one build")
                seen.add(r.tree_id)
                yield from r.table().to_batches()
        except BaseException as exc:
            failed.append(exc)  # Lance reports it as its own error: the real one is raised below
            raise

    reader = pa.RecordBatchReader.from_batches(schema(), batches())
    try:
        if _is_dataset(path):
            return _write_all(path, path, reader, "overwrite", message, properties)
        return _create(path, reader, records, message=message, properties=properties)
    except DatasetError:
        if failed:
            raise failed[0] from None
        raise


def upsert(path: Path, ds, records: list[TreeRecord], *, message: str, properties: dict[str, str]) -> int:
    """Add or replace rows by tree id, as one commit on top of ``ds`` (the version this writer read).

    Another writer's commit since ``ds`` is either merged by Lance (both land) or refused with a
    :class:`DatasetConflictError`, and then nothing of this write lands.
    """
    import dataclasses

    import lance

    props = {**properties, "message": message}
    table = pa.concat_tables([r.table() for r in records])
    ids = table["tree_id"].to_pylist()
    if len(set(ids)) != len(ids):
        raise DatasetError(f"{path}: duplicate tree ids in one write: {sorted({i for i in ids if ids.count(i) > 1})}")
    builder = ds.merge_insert("tree_id").when_matched_update_all().when_not_matched_insert_all()
    try:
        tx, _ = builder.execute_uncommitted(table)
    except (OSError, RuntimeError, ValueError) as exc:
        raise lance_error(path, exc, doing="writing the new rows") from exc
    tx = dataclasses.replace(tx, transaction_properties={**props, "lance.commit.message": message})
    try:
        return lance.LanceDataset.commit(ds, tx, read_version=ds.version).version
    except (OSError, RuntimeError, ValueError) as exc:
        raise lance_error(path, exc, doing="committing") from exc


def _now(value):
    return value() if callable(value) else value


def _write_all(path: Path, target: Path, reader, mode: str, message, properties) -> int:
    """Write every row of ``reader`` as fragments of ``target``, then commit them as one version."""
    import dataclasses

    import lance

    try:
        tx = lance.fragment.write_fragments(reader, str(target), schema=schema(), return_transaction=True, mode=mode,
                                            max_rows_per_group=64, data_storage_version=STORAGE_VERSION)
    except (OSError, RuntimeError, ValueError) as exc:
        if isinstance(exc, PruneDataError):
            raise
        raise lance_error(path, exc, doing="writing") from exc
    text = _now(message)
    props = {**_now(properties), "message": text, "lance.commit.message": text}
    try:
        return lance.LanceDataset.commit(str(target), dataclasses.replace(tx, transaction_properties=props),
                                         read_version=tx.read_version).version
    except (OSError, RuntimeError, ValueError) as exc:
        raise lance_error(path, exc, doing="committing") from exc


def _create(path: Path, reader, records, *, message, properties) -> int:
    """Write a new dataset into a staging sibling and rename it onto ``path``."""
    import os
    import shutil

    from prune_data.outputs import MARKER, save_marker, stage_path, sweep_stale_stages

    if not path.parent.is_dir():
        raise DatasetError(f"{path}: folder {path.parent} does not exist")
    sweep_stale_stages(path)
    stage = stage_path(path)
    shutil.rmtree(stage, ignore_errors=True)
    try:
        stage.mkdir()
        # the marker tells sweep_stale_stages that a killed write of ours left this folder
        save_marker(stage, {"kind": "dataset", "state": "partial"})
        version = _write_all(path, stage, reader, "create", message, properties)
        (stage / MARKER).unlink()
        try:
            os.rename(stage, path)
        except OSError:
            if _is_dataset(path) and isinstance(records, list):
                # another writer created it meanwhile: upsert instead (a list can be read again)
                return write_records(path, records, message=message, properties=properties)
            raise DatasetError(f"{path}: appeared while this write ran and is not a dataset; nothing was written")
        return version
    finally:
        shutil.rmtree(stage, ignore_errors=True)


@contextlib.contextmanager
def reading(path: str | Path, doing: str) -> Iterator[None]:
    """Turn what Lance raises on a missing or damaged file into one :class:`DatasetError` line."""
    try:
        yield
    except (OSError, RuntimeError, ValueError) as exc:
        if isinstance(exc, PruneDataError):
            raise
        raise lance_error(parse_ref(path)[0], exc, doing=doing) from exc


def read_tree(ref: str | Path, tree_id: str) -> dict[str, Any]:
    """One tree's row (as Python values, points as numpy) at a version."""
    ds = open_dataset(ref)
    check_tree_id(tree_id)
    with reading(ref, f"reading tree {tree_id}"):
        table = ds.to_table(filter=f"tree_id = '{tree_id}'")
    if table.num_rows == 0:
        raise DatasetError(f"{ref}: no tree {tree_id!r}")
    return row_dict(table, 0)


def row_dict(table: pa.Table, i: int) -> dict[str, Any]:
    """A row as ``{feature name: value}``: arrays as numpy, scan points as ``before_xyz``/``after_xyz``,
    (N, 3) float64 metres relative to ``origin`` (:func:`prune_data.schema.decode_row`)."""
    return decode_row(table, i)


def missing_files(ds, root: Path, fragments=None) -> list[str]:
    """The data files of an open version (or of ``fragments`` of it) that are not on disk, relative to
    the dataset folder ``root``."""
    return [f"data/{f.path}" for frag in (ds.get_fragments() if fragments is None else fragments)
            for f in frag.data_files() if not (root / "data" / f.path).exists()]


def log(path: str | Path) -> list[dict[str, Any]]:
    """Versions with time, message, rows, tags and the data files each lacks (``missing``)."""
    ds = open_dataset(path)
    tags: dict[int, list[str]] = {}
    with reading(path, "reading its tags"):
        listed = ds.tags.list()
    for name, info in listed.items():
        tags.setdefault(int(info["version"]), []).append(name)
    out = []
    root = parse_ref(path)[0]
    with reading(path, "listing its versions"):
        versions = ds.versions()
    for v in versions:
        with reading(path, f"reading version {v['version']}'s commit"):
            tx = ds.read_transaction(v["version"])
        props = dict(tx.transaction_properties or {}) if tx is not None else {}
        out.append({
            "version": v["version"], "time": v["timestamp"], "rows": int(v["metadata"].get("total_rows", 0)),
            "message": props.get("message") or props.get("__lance_commit_message")
            or ("compaction (dataset optimize)" if tx is not None and type(tx.operation).__name__ == "Rewrite" else ""),
            "tool": props.get("tool", ""), "tags": tags.get(v["version"], []), "properties": props,
            "missing": missing_files(ds.checkout_version(v["version"]), root),
        })
    return out


def tag(path: str | Path, name: str, version: int | None) -> int:
    """Tag a version (default: the latest); tags are never moved silently."""
    ds = open_dataset(path)
    with reading(path, "reading its tags"):
        tags = ds.tags.list()
    if not TREE_ID.fullmatch(name) or name.isdigit() or len(name) > TREE_ID_MAX:
        raise ConfigError(f"tag {name!r} is invalid: letters, digits, '_', '.', '-', not a bare number")
    if name in tags:
        raise DatasetError(f"{path}: tag {name!r} exists (version {tags[name]['version']})")
    known = [v["version"] for v in ds.versions()]
    version = known[-1] if version is None else version
    if version not in known:
        raise DatasetError(f"{path}: no version {version} (known: {known[0]}-{known[-1]})")
    ds.tags.create(name, version)
    return version


@dataclass(frozen=True)
class OptimizeResult:
    """What :func:`optimize` did.

    ``version`` is the latest version afterwards (the compaction's own when it compacted);
    ``fragments_before`` and ``fragments_after`` count the latest version's fragments; the
    versions removed are listed in ``versions_removed`` and their files took ``bytes_removed``.
    """

    version: int
    fragments_before: int
    fragments_after: int
    versions_removed: list[int]
    bytes_removed: int
    kept_tags: dict[str, int]


def optimize(path: str | Path, *, older_than_days: float = 14.0, dry_run: bool = False) -> OptimizeResult:
    """Compact the latest version's fragments and remove untagged old versions.

    Compaction (Lance's ``compact_files``) merges the small fragments that upserts leave (one per
    ``label --dataset``) into one new version holding the same rows. Cleanup then removes every
    version older than ``older_than_days`` that is neither the latest nor tagged, with the files
    only they use: a tagged version still reads back and verifies. A run pins its dataset version,
    so tag a version a run must resume on. ``dry_run`` changes nothing and says what would go.
    """
    import datetime

    if older_than_days < 0:
        raise ConfigError(f"--older-than must be at least 0 days, got {older_than_days}")
    path = check_write_target(path)  # the folder, not PATH@VERSION: optimizing makes a version
    ds = open_dataset(path)  # refuses a missing path, a newer schema or a dataset that is not ours
    with reading(path, "reading its tags"):
        tags = {name: int(info["version"]) for name, info in ds.tags.list().items()}
    cutoff = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(days=older_than_days)
    before = len(ds.get_fragments())
    with reading(path, "listing its versions"):
        versions = ds.versions()
    latest = versions[-1]["version"]

    def removable(v: dict[str, Any], newest: int) -> bool:
        stamp = v["timestamp"]
        stamp = stamp if stamp.tzinfo else stamp.replace(tzinfo=datetime.timezone.utc)
        return v["version"] != newest and v["version"] not in tags.values() and stamp < cutoff

    if dry_run:
        return OptimizeResult(latest, before, before, [v["version"] for v in versions if removable(v, latest)], 0, tags)
    try:
        ds.optimize.compact_files()
    except (OSError, RuntimeError, ValueError) as exc:
        raise lance_error(path, exc, doing="compacting its fragments") from exc
    ds = open_dataset(path)
    with reading(path, "listing its versions"):
        versions = ds.versions()
    gone = [v["version"] for v in versions if removable(v, ds.version)]
    try:
        # Lance keeps the latest version and every tagged one (error_if_tagged...=False: tagged
        # old versions are kept, not a reason to refuse)
        stats = ds.cleanup_old_versions(older_than=datetime.timedelta(days=older_than_days),
                                        error_if_tagged_old_versions=False)
    except (OSError, RuntimeError, ValueError) as exc:
        raise lance_error(path, exc, doing="removing old versions") from exc
    ds = open_dataset(path)
    left = {v["version"] for v in ds.versions()}
    return OptimizeResult(ds.version, before, len(ds.get_fragments()), [v for v in gone if v not in left],
                          int(stats.bytes_removed), tags)


SUMMARY_COLUMNS = ["tree_id", "structure", "variety", "source", "n_before", "n_after", "n_cuts", "registration_fitness", "content_sha256", "column_sha256"]


def summary(ref: str | Path) -> pa.Table:
    """The light columns of every tree (no points)."""
    ds = open_dataset(ref)
    with reading(ref, "reading its rows"):
        return ds.to_table(columns=SUMMARY_COLUMNS)


def diff(ref_a: str | Path, ref_b: str | Path) -> dict[str, Any]:
    """Trees added, removed and changed (with the changed columns) from A to B."""
    a = {r["tree_id"]: r for r in summary(ref_a).to_pylist()}
    b = {r["tree_id"]: r for r in summary(ref_b).to_pylist()}
    changed = {}
    for tid in sorted(set(a) & set(b)):
        if a[tid]["content_sha256"] != b[tid]["content_sha256"]:
            ca, cb = json.loads(a[tid]["column_sha256"]), json.loads(b[tid]["column_sha256"])
            changed[tid] = sorted(k for k in set(ca) | set(cb) if ca.get(k) != cb.get(k))
    return {"added": sorted(set(b) - set(a)), "removed": sorted(set(a) - set(b)), "changed": changed}


def verify(ref: str | Path) -> tuple[int, list[str]]:
    """Re-hash and schema-check every row; returns (rows checked, problems)."""
    ds = open_dataset(ref)
    problems = []
    got = {f.name: f.type for f in ds.schema}
    for name, typ in ((f.name, f.type) for f in schema()):
        if name not in got:
            problems.append(f"column {name} is missing")
        elif got[name] != typ:
            problems.append(f"column {name} has type {got[name]}, expected {typ}")
    if problems:
        return 0, problems
    root = parse_ref(ref)[0]
    bad_tags = damaged_tag_files(root)
    problems += [f"{root}: tag file {t} is damaged" for t in bad_tags]
    n = 0
    for fragment in ds.get_fragments():
        files = [f.path for f in fragment.data_files()]
        missing = missing_files(ds, root, [fragment])
        if missing:
            problems.append(f"{root}: data file {missing[0]} is missing (fragment {fragment.fragment_id})")
            continue
        try:
            tables = [pa.Table.from_batches([b]) for b in fragment.to_batches(batch_size=4)]
        except (OSError, RuntimeError, ValueError) as exc:
            message = " ".join(str(exc).split()).split(", /")[0]
            problems.append(f"{root}: data file {', '.join('data/' + f for f in files)} is damaged or truncated "
                            f"(fragment {fragment.fragment_id}: {type(exc).__name__}: {message[:160]})")
            continue
        for table in tables:
            n = _verify_rows(table, n, problems)
    return n, problems


def _verify_rows(table: pa.Table, n: int, problems: list[str]) -> int:
    """Check the rows of one batch, appending what is wrong; returns the rows counted so far."""
    if table.num_rows:
        hashes = _hash_columns(table)
        for i in range(table.num_rows):
            n += 1
            tid = table["tree_id"][i].as_py()
            if not isinstance(tid, str) or not TREE_ID.fullmatch(tid) or len(tid) > TREE_ID_MAX:
                problems.append(f"row {n}: invalid tree id {tid!r}")
            stored = json.loads(table["column_sha256"][i].as_py())
            bad = sorted(c for c in HASHED if stored.get(c) != hashes[i][c])
            if bad:
                problems.append(f"{tid}: content does not match its hash in {', '.join(bad)}")
            if hashlib.sha256(table["column_sha256"][i].as_py().encode()).hexdigest() != table["content_sha256"][i].as_py():
                problems.append(f"{tid}: content hash does not match its column hashes")
            labels = table["before_label"][i]
            if labels.is_valid and len(labels) != table["n_before"][i].as_py():
                problems.append(f"{tid}: {len(labels)} labels for {table['n_before'][i].as_py()} points")
            T = table["T_before_after"][i]
            if T.is_valid:
                from prune_data.frames import check_rigid

                try:
                    check_rigid(np.asarray(T.as_py()).reshape(4, 4), source=tid)
                except PruneDataError as exc:
                    problems.append(str(exc))
    return n
