"""The tree dataset's row, declared once as data.

Takes nothing; gives :data:`FEATURES`, one :class:`Feature` per value of a tree's row (its name,
how it is stored, its shape, frame and units, what it means), and the functions derived from it
that the dataset's writer, reader, ``verify`` and export use: the Arrow schema, the encoding of a
value into its column(s) and back, and the columns of the export's ``trees.parquet``. A new
column is one line here (lerobot declares its datasets' ``features`` the same way).

Usage::

    table = pa.table(encode_row(values))        # values: {feature name: value}
    values = decode_row(table, 0)
"""

from __future__ import annotations

import datetime as dt
import enum
import json
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from prune_data.errors import ConfigError

SCHEMA_VERSION = 1
POINT_SCALE_M = 1e-4
"""Scan points are stored as LAS stores them: int32 per axis in units of 0.1 mm, offset by the row's
float64 ``origin``. Lance compresses integer lists (bitpacking) but not float32 ones, which made the
dataset three times the size of the LAZ files it came from."""

CUT = pa.struct([
    ("position", pa.list_(pa.float32(), 3)), ("normal", pa.list_(pa.float32(), 3)),
    ("radius", pa.float32()), ("vertex", pa.int32()), ("source", pa.string()),
])


class Codec(enum.Enum):
    """How a feature's value is stored."""

    TEXT = "text"  # string
    DATE = "date"  # date32, from ISO text or a date
    JSON = "json"  # string holding canonical JSON
    FLOAT = "float"  # float64
    COUNT = "count"  # int64
    VEC3 = "vec3"  # fixed_size_list<float64, 3>
    MATRIX = "matrix"  # fixed_size_list<float64, 16>, a row-major 4x4
    SCAN = "scan"  # three list<int32> columns NAME_x, NAME_y, NAME_z in units of POINT_SCALE_M
    LABELS = "labels"  # list<uint8>
    VERTICES = "vertices"  # list<fixed_size_list<float32, 3>>
    INDICES = "indices"  # list<int32>
    RADII = "radii"  # list<float32>
    CUTS = "cuts"  # list<CUT>


ARROW: dict[Codec, pa.DataType] = {
    Codec.TEXT: pa.string(), Codec.DATE: pa.date32(), Codec.JSON: pa.string(), Codec.FLOAT: pa.float64(),
    Codec.COUNT: pa.int64(), Codec.VEC3: pa.list_(pa.float64(), 3), Codec.MATRIX: pa.list_(pa.float64(), 16),
    Codec.SCAN: pa.list_(pa.int32()), Codec.LABELS: pa.list_(pa.uint8()),
    Codec.VERTICES: pa.list_(pa.list_(pa.float32(), 3)), Codec.INDICES: pa.list_(pa.int32()),
    Codec.RADII: pa.list_(pa.float32()), Codec.CUTS: pa.list_(CUT),
}


NUMPY_LISTS: dict[Codec, type] = {Codec.LABELS: np.uint8, Codec.INDICES: np.int32, Codec.RADII: np.float32}
"""The codecs stored as a plain list of numbers, with the numpy type of their values."""


@dataclass(frozen=True)
class Feature:
    """One value of a tree's row.

    Attributes
    ----------
    name : str
        The key writers give and readers get (a ``SCAN`` feature ``X_xyz`` is stored as ``X_x``,
        ``X_y``, ``X_z``).
    codec : Codec
        How it is stored.
    shape : str
        Its shape as readers get it (N points, V vertices, C cuts).
    frame : str
        The frame of coordinates: ``local`` (relative to the row's ``origin``, metres), ``source``
        (the source CRS), or empty.
    meaning : str
        What it is.
    export : bool
        A column of the export's ``trees.parquet``.
    hashed : bool
        Covered by the row's per-column hashes.
    """

    name: str
    codec: Codec
    shape: str
    frame: str
    meaning: str
    export: bool = False
    hashed: bool = True

    @property
    def columns(self) -> tuple[str, ...]:
        if self.codec is Codec.SCAN:
            base = self.name.removesuffix("_xyz")
            return tuple(f"{base}_{a}" for a in "xyz")
        return (self.name,)


F = Feature
FEATURES: tuple[Feature, ...] = (
    F("tree_id", Codec.TEXT, "()", "", "[A-Za-z0-9_.-]+ as a whole string, at most 128 characters; unique", export=True),
    F("structure", Codec.TEXT, "()", "", "2d, spindle, model (a tree from a cylinder model) or unknown", export=True),
    F("variety", Codec.TEXT, "()", "", "free text", export=True),
    F("site", Codec.TEXT, "()", "", "free text", export=True),
    F("row", Codec.TEXT, "()", "", "free text", export=True),
    F("source", Codec.TEXT, "()", "", "tls, tof, synthetic, synthetic from model, or model", export=True),
    F("captured_before", Codec.DATE, "()", "", "date of the before scan"),
    F("captured_after", Codec.DATE, "()", "", "date of the after scan"),
    F("origin", Codec.VEC3, "(3,)", "source", "the local frame's origin in the source CRS, m", export=True),
    F("before_xyz", Codec.SCAN, "(N, 3)", "local", "the before scan, m (stored at 0.1 mm)"),
    F("after_xyz", Codec.SCAN, "(M, 3)", "local", "the after scan, moved into the before scan's local frame, m"),
    F("before_label", Codec.LABELS, "(N,)", "", "per before point: 1 removed, 0 kept, 255 not tree"),
    F("T_before_after", Codec.MATRIX, "(4, 4)", "source", "moves after points onto before points", export=True),
    F("registration_fitness", Codec.FLOAT, "()", "", "share of after points within the gate's distance", export=True),
    F("registration_rmse", Codec.FLOAT, "()", "", "inlier RMSE of the alignment, m", export=True),
    F("skeleton_xyz", Codec.VERTICES, "(V, 3)", "local", "reconstructed skeleton vertices, m"),
    F("skeleton_parent", Codec.INDICES, "(V,)", "", "parent vertex, -1 at the root"),
    F("skeleton_radius", Codec.RADII, "(V,)", "", "branch radius at each vertex, m"),
    F("cuts", Codec.CUTS, "(C,)", "local", "defined cuts: position, normal, radius (m), vertex, source"),
    F("truth_label", Codec.LABELS, "(N,)", "", "synthetic trees: true label per before point"),
    F("truth_part", Codec.LABELS, "(N,)", "", "synthetic trees: true part id per before point"),
    F("truth_skeleton_xyz", Codec.VERTICES, "(V', 3)", "local", "synthetic trees: the true skeleton, m"),
    F("truth_skeleton_parent", Codec.INDICES, "(V',)", "", "synthetic trees: its parents"),
    F("truth_skeleton_radius", Codec.RADII, "(V',)", "", "synthetic trees: its radii, m"),
    F("truth_cuts", Codec.CUTS, "(C',)", "local", "synthetic trees: the true cuts"),
    F("label_config", Codec.JSON, "()", "", "the label config, as JSON"),
    F("source_sha256", Codec.JSON, "()", "", "JSON: file name -> SHA-256 of the files the row came from"),
    F("n_before", Codec.COUNT, "()", "", "points of the before scan", export=True),
    F("n_after", Codec.COUNT, "()", "", "points of the after scan", export=True),
    F("n_cuts", Codec.COUNT, "()", "", "defined cuts", export=True),
    F("column_sha256", Codec.TEXT, "()", "", "JSON: per-column SHA-256 of the row", hashed=False),
    F("content_sha256", Codec.TEXT, "()", "", "SHA-256 of column_sha256", hashed=False, export=True),
)
BY_NAME = {f.name: f for f in FEATURES}
HASHED = [c for f in FEATURES if f.hashed for c in f.columns]


def schema() -> pa.Schema:
    """The Arrow schema of a row, with the schema version in its metadata."""
    return pa.schema([pa.field(c, ARROW[f.codec]) for f in FEATURES for c in f.columns],
                     metadata={"prune_schema_version": str(SCHEMA_VERSION)})


def _list(values, typ: pa.DataType) -> pa.Array:
    return pa.array([None if values is None else values], type=typ)


def _date(value):
    if value in (None, ""):
        return None
    if isinstance(value, dt.date):
        return value
    try:
        return dt.date.fromisoformat(str(value)[:10])
    except ValueError as exc:
        raise ConfigError(f"capture date {value!r} is not an ISO date (YYYY-MM-DD)") from exc


def _cut_structs(cuts: list[dict] | None):
    if cuts is None:
        return None
    return [{"position": [float(v) for v in c["position"]], "normal": [float(v) for v in c["normal"]],
             "radius": float(c["radius"]), "vertex": int(c["vertex"]), "source": str(c["source"])} for c in cuts]


def _vertices(values) -> pa.Array:
    if values is None:
        return pa.array([None], type=ARROW[Codec.VERTICES])
    flat = pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(values, np.float32).reshape(-1)), 3)
    return pa.ListArray.from_arrays(pa.array([0, len(flat)], pa.int32()), flat)


def encode(feature: Feature, value: Any) -> dict[str, pa.Array]:
    """The one-row array of each of ``feature``'s columns for ``value``."""
    c = feature.codec
    if c is Codec.SCAN:
        if value is None:
            return {col: pa.array([None], type=ARROW[c]) for col in feature.columns}
        q = np.round(np.asarray(value, np.float64).reshape(-1, 3) / POINT_SCALE_M)
        if np.abs(q).max(initial=0) >= 2**31:
            raise ConfigError(f"{feature.name}: points lie more than 214 km from the origin")
        return {col: pa.ListArray.from_arrays(pa.array([0, len(q)], pa.int32()), pa.array(q[:, k].astype(np.int32)))
                for k, col in enumerate(feature.columns)}
    if c is Codec.TEXT:
        arr = pa.array([None if value is None else str(value)], pa.string())
    elif c is Codec.DATE:
        arr = pa.array([_date(value)], pa.date32())
    elif c is Codec.JSON:
        arr = pa.array([None if value is None else json.dumps(value, sort_keys=True)], pa.string())
    elif c is Codec.FLOAT:
        arr = pa.array([None if value is None else float(value)], pa.float64())
    elif c is Codec.COUNT:
        arr = pa.array([None if value is None else int(value)], pa.int64())
    elif c in (Codec.VEC3, Codec.MATRIX):
        arr = _list(None if value is None else np.asarray(value, np.float64).reshape(-1).tolist(), ARROW[c])
    elif c in NUMPY_LISTS:
        arr = _list(None if value is None else np.asarray(value, NUMPY_LISTS[c]), ARROW[c])
    elif c is Codec.VERTICES:
        arr = _vertices(value)
    else:  # Codec.CUTS
        arr = pa.array([_cut_structs(value)], ARROW[c])
    return {feature.name: arr}


def encode_row(values: dict[str, Any]) -> dict[str, pa.Array]:
    """Every hashed column of a row from ``{feature name: value}`` (missing features are null)."""
    cols: dict[str, pa.Array] = {}
    for f in FEATURES:
        if f.hashed:
            cols.update(encode(f, values.get(f.name)))
    return cols


def decode(feature: Feature, table: pa.Table, i: int) -> Any:
    """Row ``i``'s value of ``feature`` as readers get it (numpy for arrays, metres for points)."""
    c = feature.codec
    if c is Codec.SCAN:
        axes = [table[col][i] for col in feature.columns]
        if not axes[0].is_valid:
            return None
        return np.column_stack([np.asarray(v.values.to_numpy(zero_copy_only=False), np.float64) * POINT_SCALE_M
                                for v in axes])
    v = table[feature.name][i]
    if c is Codec.VERTICES:
        if not v.is_valid:
            return None
        return np.asarray(v.values.flatten().to_numpy(zero_copy_only=False), dtype=np.float32).reshape(-1, 3)
    if c in NUMPY_LISTS:
        return None if not v.is_valid else np.asarray(v.values.to_numpy(zero_copy_only=False))
    return v.as_py()


def decode_row(table: pa.Table, i: int) -> dict[str, Any]:
    """Row ``i`` as ``{feature name: value}``."""
    return {f.name: decode(f, table, i) for f in FEATURES}


def export_row(values: dict[str, Any]) -> dict[str, Any]:
    """The export's ``trees.parquet`` row of a tree: its ``export`` features, the origin as
    ``origin_x``, ``origin_y``, ``origin_z`` and the transform as JSON text."""
    out: dict[str, Any] = {}
    for f in FEATURES:
        if not f.export:
            continue
        value = values.get(f.name)
        if f.codec is Codec.VEC3:
            out.update({f"{f.name}_{a}": float(value[k]) for k, a in enumerate("xyz")})
        elif f.codec is Codec.MATRIX:
            out[f.name] = None if value is None else json.dumps([float(x) for x in value])
        else:
            out[f.name] = value
    return out
