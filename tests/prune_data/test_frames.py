import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from prune_data.errors import TransformError
from prune_data.frames import apply_transform, check_rigid, load_transform, transform_points
from tests.conftest import cloud_of


def _T(yaw_deg=30.0, t=(1.0, 2.0, 3.0)):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    T[:3, 3] = t
    return T


def test_json_matrix_npy_and_flat(tmp_path):
    T = _T()
    (tmp_path / "m.json").write_text(json.dumps(T.tolist()))
    (tmp_path / "k.json").write_text(json.dumps({"matrix": T.reshape(-1).tolist()}))
    np.save(tmp_path / "m.npy", T)
    for name in ("m.json", "k.json", "m.npy"):
        np.testing.assert_allclose(load_transform(tmp_path / name), T)


def test_yaml_calibration_with_quaternion(tmp_path):
    T = _T(45.0)
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    (tmp_path / "c.yaml").write_text(
        f"translation: {{x: 1.0, y: 2.0, z: 3.0}}\nrotation: {{x: {x}, y: {y}, z: {z}, w: {w}}}\n"
    )
    (tmp_path / "h.yml").write_text(
        f"transformation:\n  x: 1.0\n  y: 2.0\n  z: 3.0\n  qx: {x}\n  qy: {y}\n  qz: {z}\n  qw: {w}\n"
    )
    (tmp_path / "w.json").write_text(json.dumps({"translation": [1, 2, 3], "quaternion_wxyz": [w, x, y, z]}))
    for name in ("c.yaml", "h.yml", "w.json"):
        np.testing.assert_allclose(load_transform(tmp_path / name), T, atol=1e-12)


@pytest.mark.parametrize(
    "content,message",
    [
        (np.diag([2.0, 2.0, 2.0, 1.0]).tolist(), "not orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]).tolist(), "reflection"),
        ([[1, 0, 0], [0, 1, 0], [0, 0, 1]], "4x4"),
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]], "last row"),
        ([[float("nan")] * 4] * 4, "NaN"),
        ({"translation": [0, 0, 0], "quaternion": [0, 0, 0, 1]}, "quaternion_xyzw or quaternion_wxyz"),
        ({"translation": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 2]}, "unit length"),
        ({"rotation": {"x": 0, "y": 0, "z": 0, "w": 1}}, "translation"),
    ],
)
def test_bad_transforms(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(content))
    with pytest.raises(TransformError, match=message) as info:
        load_transform(path)
    assert str(path) in str(info.value)


def test_bad_transform_files(tmp_path):
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(TransformError, match="not valid JSON"):
        load_transform(tmp_path / "x.json")
    (tmp_path / "x.txt").write_text("1 0 0 0")
    with pytest.raises(TransformError, match="unknown transform format"):
        load_transform(tmp_path / "x.txt")
    with pytest.raises(TransformError, match="no such"):
        load_transform(tmp_path / "missing.npy")


def test_apply_transform_keeps_precision_far_from_origin():
    rng = np.random.default_rng(0)
    points_world = rng.uniform(0, 3, (1000, 3)) + [612345.0, 5801234.0, 30.0]
    cloud = cloud_of(points_world)
    T = _T(12.0, (-612000.0, -5801000.0, -30.0))
    moved = apply_transform(cloud, T)
    expected = transform_points(points_world - cloud.origin, T) + T[:3, :3] @ cloud.origin
    np.testing.assert_allclose(moved.points_world, expected, atol=1e-8)
    assert np.abs(moved.points_local).max() < 10


def test_check_rigid_accepts_identity():
    np.testing.assert_array_equal(check_rigid(np.eye(4)), np.eye(4))


def test_scan_positions_move_with_their_cloud():
    import dataclasses

    points = np.random.default_rng(0).uniform(0, 2, (50, 3)) + [300.0, 400.0, 0.0]
    positions = np.array([[301.0, 395.0, 1.5], [299.0, 405.0, 1.6]])
    cloud = cloud_of(points)
    cloud = dataclasses.replace(cloud, scan_positions_local=positions - cloud.origin, scan_source=np.zeros(50, dtype=np.int64))
    T = _T()
    moved = apply_transform(cloud, T)
    np.testing.assert_allclose(moved.scan_positions_local + moved.origin, transform_points(positions, T), atol=1e-9)
    np.testing.assert_allclose(moved.points_world, transform_points(points, T), atol=1e-9)
