"""Reading and writing point clouds.

Takes scan files (LAS/LAZ, PLY, PCD, XYZ/TXT, E57 with ``pye57``, and ToF depth
PNG + intrinsics JSON) and gives :class:`PointCloud` objects: float64 points in a
local frame beside the float64 ``origin`` they are relative to, so that
georeferenced coordinates (1e5 to 1e6 m) keep sub-millimetre precision. Writes the
labelled LAZ of ``prune-data label`` (DESIGN.md section 4) atomically.

Usage::

    cloud = read_cloud("before.laz")
    write_labelled_laz("before.labels.laz", cloud, labels, change_distance_m)
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from prune_data.errors import InputError
from prune_data.geometry import check_shape
from prune_data.outputs import Kind, atomic_path, parquet_mark

LAS_SUFFIXES = (".las", ".laz")
MESH_SUFFIXES = (".ply", ".pcd")
TEXT_SUFFIXES = (".xyz", ".txt", ".csv", ".pts")
E57_SUFFIXES = (".e57",)
TOF_SUFFIXES = (".png",)
SUPPORTED_SUFFIXES = LAS_SUFFIXES + MESH_SUFFIXES + TEXT_SUFFIXES + E57_SUFFIXES + TOF_SUFFIXES

NEW_LAS_SCALE_M = 0.0001
"""Scale of LAS files this project creates (DESIGN.md: never laspy's 0.01 default)."""


@dataclass(frozen=True)
class PointCloud:
    """A point cloud in a local frame.

    Attributes
    ----------
    points_local : (N, 3) float64
        Coordinates in metres relative to ``origin``.
    origin : (3,) float64
        Position of the local frame's origin in the source (or world) frame, metres.
    path : Path
        The file the cloud came from.
    las : laspy.LasData or None
        The LAS record it was read from, kept so that outputs keep every
        dimension, the point format, scales and offsets of the input.
    scan_positions_local : (S, 3) float64 or None
        Where the scanner stood, relative to ``origin`` (:func:`with_scan_rays`).
    scan_source : (N,) int64 or None
        Per point, the index into ``scan_positions_local`` of the position that measured it;
        -1 where the file does not say.
    """

    points_local: np.ndarray
    origin: np.ndarray
    path: Path
    las: Any = field(default=None, repr=False)
    scan_positions_local: np.ndarray | None = field(default=None, repr=False)
    scan_source: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        p, o = self.points_local, self.origin
        if not (isinstance(p, np.ndarray) and p.ndim == 2 and p.shape[1] == 3 and p.dtype == np.float64):
            raise InputError(self.path, f"points must be (N, 3) float64, got {getattr(p, 'shape', None)} {getattr(p, 'dtype', type(p).__name__)}")
        if not (isinstance(o, np.ndarray) and o.shape == (3,) and o.dtype == np.float64):
            raise InputError(self.path, f"origin must be (3,) float64, got {getattr(o, 'shape', None)}")

    @property
    def n_points(self) -> int:
        return int(self.points_local.shape[0])

    @property
    def points_world(self) -> np.ndarray:
        """(N, 3) float64 coordinates in the source frame, metres."""
        return self.points_local + self.origin

    def in_frame_of(self, other: PointCloud) -> np.ndarray:
        """This cloud's points in ``other``'s local frame, (N, 3) float64 metres."""
        return self.points_local + (self.origin - other.origin)

    def with_points(self, points_local: np.ndarray, origin: np.ndarray) -> PointCloud:
        return replace(self, points_local=points_local, origin=origin)


SCANNERS_SUFFIX = ".scanners.json"
"""The sidecar beside a scan that names where the sensor stood: ``{"positions_m": [[x, y, z], ...]}``
in the scan file's own coordinates (``before.laz`` -> ``before.scanners.json``). A LAS point whose
``point_source_id`` is k >= 1 was measured from position k - 1; 0 means unknown."""


def write_scanners(path: str | Path, positions_m: np.ndarray) -> None:
    """Write a ``.scanners.json`` sidecar (positions in the scan's coordinates)."""
    write_json(path, {"positions_m": np.asarray(positions_m, dtype=np.float64).reshape(-1, 3).tolist()}, overwrite=True)


def scanners_path(scan_path: str | Path) -> Path:
    """The ``.scanners.json`` sidecar's path beside a scan file."""
    scan_path = Path(scan_path)
    return scan_path.with_name(scan_path.stem + SCANNERS_SUFFIX)


def read_scanners(path: str | Path) -> np.ndarray:
    """The scan positions of a ``.scanners.json`` sidecar, (S, 3) float64 in the scan's coordinates.

    Raises
    ------
    InputError
        Not JSON, no ``positions_m`` list of [x, y, z], none, or a NaN/infinite coordinate.
    """
    path = Path(path)
    try:
        positions = np.asarray(json.loads(path.read_text())["positions_m"], dtype=np.float64)
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise InputError(path, f"is not a scanners sidecar ({type(exc).__name__}: {exc}); expected "
                               '{"positions_m": [[x, y, z], ...]}') from exc
    if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) == 0:
        raise InputError(path, f"positions_m must be a non-empty list of [x, y, z], got shape {positions.shape}")
    if not np.isfinite(positions).all():
        raise InputError(path, "positions_m holds NaN or infinite coordinates")
    return positions


def with_scan_rays(cloud: PointCloud) -> PointCloud:
    """``cloud`` with its scan positions and each point's position index, where a LAS/LAZ file has a
    ``.scanners.json`` sidecar (:data:`SCANNERS_SUFFIX`) and ``point_source_id`` names its
    positions; else ``cloud`` unchanged.

    Raises
    ------
    InputError
        The sidecar is bad (:func:`read_scanners`), or a ``point_source_id`` names no position of it.
    """
    sidecar = scanners_path(cloud.path)
    if cloud.las is None or not sidecar.is_file():
        return cloud
    positions = read_scanners(sidecar)
    source = np.asarray(cloud.las.point_source_id).astype(np.int64) - 1
    if not (source >= 0).any():
        return cloud
    if source.max() >= len(positions):
        raise InputError(cloud.path, f"point_source_id {int(source.max()) + 1} names no scan position of {sidecar.name} "
                                     f"({len(positions)} positions)")
    return replace(cloud, scan_positions_local=positions - cloud.origin, scan_source=source)


def local_origin(points_world: np.ndarray) -> np.ndarray:
    """A whole-metre origin below the cloud's minimum corner, (3,) float64."""
    return np.floor(points_world.min(axis=0)).astype(np.float64)


def _from_world(points_world: np.ndarray, path: Path, las: Any = None) -> PointCloud:
    points_world = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    _check_points(points_world, path)
    origin = local_origin(points_world)
    return PointCloud(points_local=points_world - origin, origin=origin, path=path, las=las)


def _check_points(points: np.ndarray, path: Path) -> None:
    if points.shape[0] == 0:
        raise InputError(path, "contains no points")
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise InputError(path, f"contains {int(bad.sum())} points with NaN or infinite coordinates")


def read_cloud(path: str | Path, *, intrinsics: str | Path | None = None) -> PointCloud:
    """Read a point cloud file by its extension.

    Parameters
    ----------
    path
        A LAS/LAZ, PLY, PCD, XYZ/TXT/CSV/PTS, E57 file, or a 16-bit depth PNG.
    intrinsics
        For a depth PNG: the intrinsics JSON. Defaults to ``<stem>.json`` or
        ``intrinsics.json`` beside the PNG.

    Raises
    ------
    InputError
        Missing, unknown-format, truncated, corrupt or empty files, and
        NaN/infinite coordinates.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file")
    if not path.is_file():
        raise InputError(path, "is not a file")
    suffix = path.suffix.lower()
    if suffix in LAS_SUFFIXES:
        return _read_las(path)
    if suffix == ".ply":
        return _read_ply(path)
    if suffix == ".pcd":
        return _read_pcd(path)
    if suffix in TEXT_SUFFIXES:
        return _read_text(path)
    if suffix in E57_SUFFIXES:
        return _read_e57(path)
    if suffix in TOF_SUFFIXES:
        return read_tof(path, intrinsics if intrinsics is not None else _find_intrinsics(path))
    raise InputError(path, f"unknown extension {suffix!r}; expected one of {', '.join(SUPPORTED_SUFFIXES)}")


READ_BYTES_PER_POINT = 3 * 8
"""What reading a LAS/LAZ whole costs per point beyond its record: the float64 coordinates."""


def available_memory_bytes() -> int:
    """The memory this machine can give now (``MemAvailable``; the free pages where that is unknown)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def _read_las(path: Path) -> PointCloud:
    import laspy

    size = path.stat().st_size
    if size == 0:
        raise InputError(path, "is empty (0 bytes)")
    kind = path.suffix.upper()[1:]
    try:
        with laspy.open(path) as reader:
            header = reader.header
            expected = int(header.point_count)
            if not header.are_points_compressed:
                # a header may claim more points than the file holds: refuse before allocating them
                need = int(header.offset_to_point_data) + expected * int(header.point_format.size)
                if size < need:
                    raise InputError(path, f"truncated: header says {expected:,} points ({need:,} bytes), "
                                           f"the file has {size:,} bytes")
            whole = expected * (int(header.point_format.size) + READ_BYTES_PER_POINT)
            free = available_memory_bytes()
            if whole > free:
                raise InputError(path, f"holds {expected:,} points: reading it whole takes {whole / 1e9:.1f} GB, more than the "
                                       f"{free / 1e9:.1f} GB of memory free; split a row scan with `prune-data split`, "
                                       "which streams it")
        las = laspy.read(path)
        points_world = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])
    except InputError:
        raise
    except Exception as exc:  # laspy and lazrs raise many types on bad bytes
        raise InputError(path, f"truncated or corrupt {kind} file ({type(exc).__name__}: {exc})") from exc
    if points_world.shape[0] != expected:
        raise InputError(path, f"truncated: header says {expected} points, file holds {points_world.shape[0]}")
    return _from_world(points_world, path, las=las)


def _read_ply(path: Path) -> PointCloud:
    """A PLY's vertices; plyfile checks every count of the header against the body, so a truncated
    or inconsistent file is refused instead of padded."""
    import plyfile

    if path.stat().st_size == 0:
        raise InputError(path, "is empty (0 bytes)")
    try:
        data = plyfile.PlyData.read(str(path))
    except (plyfile.PlyParseError, ValueError, UnicodeDecodeError, EOFError, MemoryError, OSError) as exc:
        raise InputError(path, f"truncated or corrupt PLY file ({type(exc).__name__}: {exc})") from exc
    names = [e.name for e in data.elements]
    if "vertex" not in names:
        raise InputError(path, f"PLY has no vertex element (elements: {', '.join(names) or 'none'})")
    vertex = data["vertex"].data
    missing = [a for a in "xyz" if a not in (vertex.dtype.names or ())]
    if missing:
        raise InputError(path, f"PLY vertices lack {', '.join(missing)}")
    return _from_world(np.column_stack([np.asarray(vertex[a], np.float64) for a in "xyz"]), path)


def _pcd_header(path: Path) -> tuple[dict[str, list[str]], int]:
    """The PCD header's fields and its length in bytes; raises InputError on a malformed header."""
    fields: dict[str, list[str]] = {}
    with open(path, "rb") as fh:
        for _ in range(64):
            line = fh.readline()
            if not line:
                break
            text = line.decode("ascii", "replace").strip()
            if not text or text.startswith("#"):
                continue
            key, *values = text.split()
            fields[key.upper()] = values
            if key.upper() == "DATA":
                return fields, fh.tell()
    raise InputError(path, "is not a PCD file (no DATA line in its header)")


def _read_pcd(path: Path) -> PointCloud:
    """A PCD's points, read by open3d after its header's counts are checked against the body."""
    import open3d as o3d

    size = path.stat().st_size
    if size == 0:
        raise InputError(path, "is empty (0 bytes)")
    fields, body = _pcd_header(path)
    try:
        n = int(fields.get("POINTS", ["-1"])[0])
        sizes = [int(v) for v in fields.get("SIZE", [])]
        counts = [int(v) for v in fields.get("COUNT", ["1"] * len(sizes))]
        data = fields["DATA"][0].lower()
    except (ValueError, KeyError, IndexError) as exc:
        raise InputError(path, f"malformed PCD header ({exc})") from exc
    if n < 0 or not sizes or len(counts) != len(sizes):
        raise InputError(path, "malformed PCD header (POINTS, SIZE and COUNT must be given)")
    row = sum(s * c for s, c in zip(sizes, counts, strict=True))
    if data == "binary" and size < body + n * row:
        raise InputError(path, f"truncated: header says {n:,} points ({body + n * row:,} bytes), the file has {size:,} bytes")
    if data == "binary_compressed":
        with open(path, "rb") as fh:
            fh.seek(body)
            sizes_raw = fh.read(8)
        if len(sizes_raw) < 8:
            raise InputError(path, "truncated: no compressed block after the header")
        compressed, raw = np.frombuffer(sizes_raw, "<u4")
        if size < body + 8 + int(compressed) or int(raw) != n * row:
            raise InputError(path, f"truncated or inconsistent compressed block for {n:,} points")
    if data == "ascii":
        with open(path, "rb") as fh:
            fh.seek(body)
            lines = sum(1 for ln in fh if ln.strip())
        if lines != n:
            raise InputError(path, f"header says {n:,} points, the file holds {lines:,} lines of points")
    with _quiet_open3d(o3d):
        pcd = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
    points = np.asarray(pcd.points, dtype=np.float64)
    if points.shape[0] != n or n == 0:
        raise InputError(path, f"header says {n:,} points, {points.shape[0]:,} could be read")
    return _from_world(points, path)


@contextlib.contextmanager
def _quiet_open3d(o3d: Any) -> Iterator[None]:
    """Silence open3d's own warnings: we report the problem ourselves, in one line."""
    level = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    try:
        yield
    finally:
        o3d.utility.set_verbosity_level(level)


def _read_text(path: Path) -> PointCloud:
    import io as _io

    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(path, "is not a text point file (not UTF-8)") from exc
    text = text.replace(",", " ").replace(";", " ")
    first = next((ln.split() for ln in text.splitlines() if ln.split() and not ln.lstrip().startswith("#")), None)
    if first is None:
        raise InputError(path, "contains no points")
    if len(first) < 3:
        raise InputError(path, f"has {len(first)} columns per line; expected at least x y z")
    try:
        data = np.loadtxt(_io.StringIO(text), comments="#", ndmin=2, dtype=np.float64, usecols=(0, 1, 2))
    except ValueError as exc:
        raise InputError(path, f"is not a valid x y z text file ({exc})") from exc
    return _from_world(data[:, :3], path)


def _read_e57(path: Path) -> PointCloud:
    try:
        import pye57
    except ImportError as exc:
        raise InputError(path, "reading E57 needs the 'e57' extra: pip install 'prune-toolchain[e57]'") from exc
    try:
        e57 = pye57.E57(str(path))
        scans = [e57.read_scan(i, ignore_missing_fields=True, transform=True) for i in range(e57.scan_count)]
    except Exception as exc:  # libE57 raises its own exception types
        raise InputError(path, f"truncated or corrupt E57 file ({type(exc).__name__}: {exc})") from exc
    parts = [np.column_stack([s["cartesianX"], s["cartesianY"], s["cartesianZ"]]) for s in scans]
    return _from_world(np.concatenate(parts) if parts else np.empty((0, 3)), path)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a depth camera (pixels), as an Azure Kinect reports them.

    ``depth_scale`` is depth units per metre: 1000 for millimetre PNGs.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float = 1000.0

    @classmethod
    def from_json(cls, path: str | Path) -> Intrinsics:
        path = Path(path)
        if not path.exists():
            raise InputError(path, "no such intrinsics file")
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(path, f"is not valid JSON ({exc})") from exc
        if not isinstance(data, dict):
            raise InputError(path, "intrinsics JSON must be an object with fx, fy, cx, cy, width, height")
        missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in data]
        if missing:
            raise InputError(path, f"intrinsics lack {', '.join(missing)}")
        try:
            intr = cls(
                fx=float(data["fx"]), fy=float(data["fy"]), cx=float(data["cx"]), cy=float(data["cy"]),
                width=int(data["width"]), height=int(data["height"]),
                depth_scale=float(data.get("depth_scale", 1000.0)),
            )
        except (TypeError, ValueError) as exc:
            raise InputError(path, f"intrinsics values must be numbers ({exc})") from exc
        values = (intr.fx, intr.fy, intr.depth_scale, intr.width, intr.height)
        if not all(np.isfinite(v) and v > 0 for v in values):
            raise InputError(path, "fx, fy, depth_scale, width and height must be positive")
        return intr


def _find_intrinsics(depth_png: Path) -> Path:
    for candidate in (depth_png.with_suffix(".json"), depth_png.parent / "intrinsics.json"):
        if candidate.exists():
            return candidate
    raise InputError(depth_png, "a depth PNG needs intrinsics: pass --intrinsics or put <stem>.json or intrinsics.json beside it")


def depth_to_points(depth: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Back-project a depth image to (N, 3) float64 camera-frame points (x right, y down, z forward).

    Pixels of depth 0 carry no measurement and are dropped.
    """
    if depth.shape != (intr.height, intr.width):
        raise ValueError(f"depth image is {depth.shape}, intrinsics say {(intr.height, intr.width)}")
    v, u = np.nonzero(depth)
    z_m = depth[v, u].astype(np.float64) / intr.depth_scale
    x_m = (u - intr.cx) * z_m / intr.fx
    y_m = (v - intr.cy) * z_m / intr.fy
    return np.column_stack([x_m, y_m, z_m])


def read_tof(depth_png: str | Path, intrinsics: str | Path | Intrinsics) -> PointCloud:
    """A ToF depth frame (16-bit PNG) and its intrinsics as a camera-frame point cloud."""
    from PIL import Image, UnidentifiedImageError

    depth_png = Path(depth_png)
    intr = intrinsics if isinstance(intrinsics, Intrinsics) else Intrinsics.from_json(intrinsics)
    try:
        with Image.open(depth_png) as img:
            img.load()
            if img.mode not in ("I;16", "I;16B", "I"):
                raise InputError(depth_png, f"depth PNG must be 16-bit single channel, got mode {img.mode}")
            depth = np.asarray(img).astype(np.uint16)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, Image.DecompressionBombError) as exc:
        raise InputError(depth_png, f"truncated or corrupt PNG ({type(exc).__name__}: {exc})") from exc
    if depth.shape != (intr.height, intr.width):
        raise InputError(depth_png, f"image is {depth.shape[1]}x{depth.shape[0]} but intrinsics say {intr.width}x{intr.height}")
    points = depth_to_points(depth, intr)
    if points.shape[0] == 0:
        raise InputError(depth_png, "depth image has no valid (non-zero) pixels")
    return _from_world(points, depth_png)


def json_text(data: dict[str, Any]) -> str:
    """``data`` as indented JSON text (numpy values and paths as plain ones)."""
    return json.dumps(data, indent=2, default=_json_default) + "\n"


def write_json(path: str | Path, data: dict[str, Any], *, overwrite: bool) -> None:
    """Write ``data`` as indented JSON, atomically."""
    with atomic_path(path, overwrite=overwrite) as tmp:
        tmp.write_text(json_text(data))


def write_parquet(path: str | Path, table: Any, *, overwrite: bool, kind: Kind | None = None) -> None:
    """Write a pyarrow table as Parquet, atomically; ``kind`` marks it as that toolchain output."""
    import pyarrow.parquet as pq

    if kind is not None:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), **parquet_mark(kind)})
    with atomic_path(path, overwrite=overwrite) as tmp:
        pq.write_table(table, tmp)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def labelled_las(cloud: PointCloud, labels: np.ndarray, change_distance_m: np.ndarray) -> Any:
    """The LAS 1.4 record of ``cloud`` with ``prune_label`` and ``change_distance`` extra dimensions.

    A LAS input keeps its point format, every dimension, its scales and, unless the
    cloud was moved by a transform, its offsets. Other inputs become point format 6
    with 0.0001 m scale and the local origin as offset.
    """
    import laspy

    n = cloud.n_points
    check_shape(labels, (n,), "labels")
    check_shape(change_distance_m, (n,), "change distances")
    points_world = cloud.points_world
    if cloud.las is not None:
        las = laspy.convert(cloud.las, file_version="1.4")
        stored = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])
        if not np.allclose(stored, points_world, rtol=0, atol=0.5 * float(np.max(las.header.scales))):
            las.change_scaling(offsets=cloud.origin)
            las.x, las.y, las.z = points_world[:, 0], points_world[:, 1], points_world[:, 2]
    else:
        header = laspy.LasHeader(version="1.4", point_format=6)
        header.scales = np.full(3, NEW_LAS_SCALE_M)
        header.offsets = cloud.origin
        las = laspy.LasData(header)
        las.x, las.y, las.z = points_world[:, 0], points_world[:, 1], points_world[:, 2]
    existing = set(las.point_format.extra_dimension_names)
    new_dims = [
        laspy.ExtraBytesParams(name="prune_label", type=np.uint8, description="1 removed 0 kept 255 not tree"),
        laspy.ExtraBytesParams(name="change_distance", type=np.float32, description="m to aligned after scan"),
    ]
    missing = [d for d in new_dims if d.name not in existing]
    if missing:
        las.add_extra_dims(missing)
    las.prune_label = labels.astype(np.uint8)
    las.change_distance = change_distance_m.astype(np.float32)
    return las


def write_las_to(path: str | Path, las: Any, *, compress: bool) -> None:
    """Write a laspy record to ``path`` as it is (a temporary of :func:`atomic_path`)."""
    with open(path, "wb") as fh:
        las.write(fh, do_compress=compress)


def write_las(path: str | Path, las: Any, *, overwrite: bool) -> None:
    """Write a laspy record atomically; ``.laz`` paths are compressed with lazrs."""
    path = Path(path)
    with atomic_path(path, overwrite=overwrite) as tmp:
        write_las_to(tmp, las, compress=path.suffix.lower() == ".laz")


def write_labelled_laz(
    path: str | Path, cloud: PointCloud, labels: np.ndarray, change_distance_m: np.ndarray, *, overwrite: bool = False
) -> None:
    """Write the labelled cloud of DESIGN.md section 4 to ``path`` (LAZ or LAS)."""
    write_las(path, labelled_las(cloud, labels, change_distance_m), overwrite=overwrite)


def write_points_las(
    path: str | Path, points_world: np.ndarray, *, overwrite: bool = False, intensity: np.ndarray | None = None,
    source: np.ndarray | None = None, extra: dict[str, np.ndarray] | None = None,
) -> None:
    """Write bare points (and optional uint16 intensity) as a new LAS/LAZ (point format 6, 0.0001 m scale), atomically.

    ``source`` (N,) is each point's scan position, 0-based in the scan's ``.scanners.json``; it is
    written as LAS ``point_source_id`` one higher (0 there means unknown, :data:`SCANNERS_SUFFIX`).
    ``extra`` adds extra dimensions, one (N,) array each, named by its key and typed by its dtype.
    """
    import laspy

    points_world = np.asarray(points_world, dtype=np.float64)
    check_shape(points_world, (None, 3), "points")
    header = laspy.LasHeader(version="1.4", point_format=6)
    header.scales = np.full(3, NEW_LAS_SCALE_M)
    header.offsets = local_origin(points_world)
    for name, values in (extra or {}).items():
        header.add_extra_dim(laspy.ExtraBytesParams(name=name, type=np.asarray(values).dtype))
    las = laspy.LasData(header)
    las.x, las.y, las.z = points_world[:, 0], points_world[:, 1], points_world[:, 2]
    for name, values in (extra or {}).items():
        check_shape(np.asarray(values), (points_world.shape[0],), name)
        las[name] = values
    if intensity is not None:
        check_shape(intensity, (points_world.shape[0],), "intensity")
        las.intensity = intensity.astype(np.uint16)
    if source is not None:
        check_shape(source, (points_world.shape[0],), "source")
        las.point_source_id = np.asarray(source, dtype=np.uint16) + 1
    write_las(path, las, overwrite=overwrite)


def write_points(path: str | Path, points_world: np.ndarray, *, overwrite: bool = False) -> None:
    """Write bare points in the format of ``path``'s extension (LAS/LAZ, PLY, PCD, XYZ/TXT), atomically."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in LAS_SUFFIXES:
        write_points_las(path, points_world, overwrite=overwrite)
    elif suffix in MESH_SUFFIXES:
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_world, dtype=np.float64)))
        with atomic_path(path, overwrite=overwrite) as tmp:
            real_tmp = tmp.with_name(tmp.name + suffix)
            if not o3d.io.write_point_cloud(str(real_tmp), pcd):
                raise InputError(path, "open3d could not write the point cloud")
            os.replace(real_tmp, tmp)
    elif suffix in (".xyz", ".txt"):
        with atomic_path(path, overwrite=overwrite) as tmp:
            np.savetxt(tmp, points_world, fmt="%.5f")
    else:
        raise InputError(path, f"cannot write points as {suffix!r}; use .laz, .las, .ply, .pcd, .xyz or .txt")
