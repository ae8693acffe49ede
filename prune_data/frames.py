"""Rigid transforms between frames (camera, scanner, robot/world).

Takes a transform file (a 4x4 matrix as JSON or ``.npy``, or a calibration
JSON/YAML with a translation and a quaternion) and gives a validated float64
``T_target_source`` (4, 4) that moves points from the file's source frame into
the target frame; applies it to a :class:`~prune_data.io.PointCloud` without
losing precision on georeferenced coordinates.

Usage::

    T_world_camera = load_transform("calib.yaml")
    cloud_world = apply_transform(cloud_camera, T_world_camera)
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from prune_data.errors import TransformError
from prune_data.geometry import check_shape
from prune_data.io import PointCloud, local_origin

RIGID_TOL = 1e-5


def check_rigid(T: np.ndarray, *, source: str | Path = "transform") -> np.ndarray:
    """Return ``T`` as (4, 4) float64 if it is a proper rigid transform, else raise TransformError."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise TransformError(source, f"expected a 4x4 matrix, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise TransformError(source, "matrix has NaN or infinite entries")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=RIGID_TOL):
        raise TransformError(source, f"last row must be 0 0 0 1, got {T[3].tolist()}")
    R = T[:3, :3]
    orth = np.abs(R.T @ R - np.eye(3)).max()
    if orth > RIGID_TOL:
        raise TransformError(source, f"rotation part is not orthonormal (max |R^T R - I| = {orth:.2g}); scale or shear is not allowed")
    if np.linalg.det(R) < 0:
        raise TransformError(source, "rotation part is a reflection (determinant -1)")
    return T


def _numbers(value: Any, source: Path, what: str) -> np.ndarray:
    """``value`` as a flat float64 array; anything that is not numbers is a TransformError."""
    if isinstance(value, (str, bytes, bool)) or value is None:
        raise TransformError(source, f"{what} must be numbers, got {value!r}")
    try:
        return np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise TransformError(source, f"{what} must be numbers, got {value!r}") from exc


def _xyz(value: Any, source: Path, what: str) -> np.ndarray:
    if isinstance(value, dict):
        try:
            return _numbers([value["x"], value["y"], value["z"]], source, what)
        except KeyError as exc:
            raise TransformError(source, f"{what} needs keys x, y, z") from exc
    arr = _numbers(value, source, what)
    if arr.shape != (3,):
        raise TransformError(source, f"{what} must have 3 values, got {arr.size}")
    return arr


def _quat_xyzw(data: dict[str, Any], source: Path) -> np.ndarray:
    if "quaternion_xyzw" in data:
        q = _numbers(data["quaternion_xyzw"], source, "quaternion_xyzw")
    elif "quaternion_wxyz" in data:
        q = _numbers(data["quaternion_wxyz"], source, "quaternion_wxyz")
        if q.shape != (4,):
            raise TransformError(source, "quaternion must have 4 finite values")
        q = q[[1, 2, 3, 0]]
    else:
        value = data.get("rotation", data.get("quaternion", data.get("orientation")))
        if not isinstance(value, dict) or not {"x", "y", "z", "w"} <= set(value):
            raise TransformError(
                source,
                "rotation must be a mapping with x, y, z, w, or a list under quaternion_xyzw or quaternion_wxyz",
            )
        q = _numbers([value["x"], value["y"], value["z"], value["w"]], source, "rotation")
    if q.shape != (4,) or not np.isfinite(q).all():
        raise TransformError(source, "quaternion must have 4 finite values")
    norm = np.linalg.norm(q)
    if abs(norm - 1.0) > 1e-3:
        raise TransformError(source, f"quaternion is not unit length (norm {norm:.4f})")
    return q / norm


def transform_from_data(data: Any, *, source: str | Path = "transform") -> np.ndarray:
    """Build a 4x4 from parsed JSON/YAML: a matrix (4x4 or flat 16), ``matrix``/``T`` key, or translation + quaternion.

    Raises
    ------
    TransformError
        Anything else, with what is wrong in one line.
    """
    try:
        return _transform_from_data(data, Path(source))
    except TransformError:
        raise
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise TransformError(source, f"malformed transform ({type(exc).__name__}: {exc})") from exc


def _transform_from_data(data: Any, source: Path) -> np.ndarray:
    if isinstance(data, dict):
        if "transformation" in data and isinstance(data["transformation"], dict):
            t = data["transformation"]
            if {"qx", "qy", "qz", "qw"} <= set(t):
                data = {
                    "translation": {k: t[k] for k in ("x", "y", "z")},
                    "rotation": {"x": t["qx"], "y": t["qy"], "z": t["qz"], "w": t["qw"]},
                }
            else:
                data = t
        for key in ("matrix", "T", "transform"):
            if key in data:
                return _transform_from_data(data[key], source)
        if "translation" not in data:
            raise TransformError(source, "expected a 4x4 matrix, a 'matrix' key, or 'translation' with a quaternion")
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(_quat_xyzw(data, source)).as_matrix()
        T[:3, 3] = _xyz(data["translation"], source, "translation")
        return check_rigid(T, source=source)
    try:
        arr = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TransformError(source, f"matrix entries must be numbers ({exc})") from exc
    if arr.size == 16:
        arr = arr.reshape(4, 4)
    return check_rigid(arr, source=source)


def load_transform(path: str | Path) -> np.ndarray:
    """Read a rigid transform file (``.json``, ``.npy``, ``.yaml``/``.yml``) as (4, 4) float64."""
    path = Path(path)
    if not path.exists():
        raise TransformError(path, "no such transform file")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise TransformError(path, f"not a readable .npy file ({exc})") from exc
        return check_rigid(arr, source=path)
    if suffix == ".json":
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise TransformError(path, f"is not valid JSON ({exc})") from exc
        return transform_from_data(data, source=path)
    if suffix in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(path.read_text())
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            raise TransformError(path, f"is not valid YAML ({exc})") from exc
        return transform_from_data(data, source=path)
    raise TransformError(path, f"unknown transform format {suffix!r}; expected .json, .npy, .yaml or .yml")


def apply_transform(cloud: PointCloud, T_target_source: np.ndarray) -> PointCloud:
    """Move ``cloud`` into the target frame; the result gets a fresh whole-metre local origin.

    Computed as ``R p_local + (R origin + t - new_origin)`` so that large origins
    never meet small offsets in one float64 sum.
    """
    T = check_rigid(T_target_source)
    R, t = T[:3, :3], T[:3, 3]
    origin_moved = R @ cloud.origin + t
    lo = (cloud.points_local @ R.T).min(axis=0) + origin_moved
    new_origin = local_origin(lo[None, :])
    points_local = cloud.points_local @ R.T + (origin_moved - new_origin)
    positions = cloud.scan_positions_local
    if positions is not None:
        positions = positions @ R.T + (origin_moved - new_origin)
    return replace(cloud.with_points(points_local, new_origin), scan_positions_local=positions)


def transform_points(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points."""
    check_shape(points, (None, 3), "points")
    return points @ T[:3, :3].T + T[:3, 3]
