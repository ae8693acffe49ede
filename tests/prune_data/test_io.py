from pathlib import Path

import json
import laspy
import numpy as np
import pytest
from PIL import Image

from prune_data.errors import InputError, OutputExistsError
from prune_data.io import (
    Intrinsics, depth_to_points, labelled_las, read_cloud, write_labelled_laz, write_points, write_points_las,
)


def _points(n=500, offset=(0.0, 0.0, 0.0), seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 3, (n, 3)) + np.asarray(offset)


@pytest.mark.parametrize("suffix", [".las", ".laz", ".ply", ".pcd", ".xyz", ".txt"])
def test_round_trip_formats(tmp_path, suffix):
    pts = _points()
    path = tmp_path / f"c{suffix}"
    write_points(path, pts)
    cloud = read_cloud(path)
    assert cloud.n_points == len(pts)
    tol = 1e-4 if suffix in (".las", ".laz", ".xyz", ".txt") else 1e-9
    np.testing.assert_allclose(cloud.points_world, pts, atol=tol)


def test_georeferenced_las_keeps_submillimetre_precision(tmp_path):
    pts = _points(offset=(512345.0, 5801234.0, 42.0))
    write_points_las(tmp_path / "geo.laz", pts)
    cloud = read_cloud(tmp_path / "geo.laz")
    assert np.abs(cloud.points_local).max() < 10.0  # local frame, not 1e6
    np.testing.assert_allclose(cloud.points_world, pts, atol=6e-5)
    assert cloud.points_local.dtype == np.float64


def test_text_with_comments_commas_and_crlf(tmp_path):
    path = tmp_path / "t.xyz"
    path.write_bytes(b"# x y z\r\n1.0,2.0,3.0\r\n4 5 6 99\r\n# trailing\r\n7;8;9\r\n")
    cloud = read_cloud(path)
    np.testing.assert_allclose(cloud.points_world, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])


def test_labelled_laz_keeps_input_format_scales_offsets_and_dims(tmp_path):
    header = laspy.LasHeader(version="1.2", point_format=3)
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([100000.0, 200000.0, 0.0])
    las = laspy.LasData(header)
    pts = _points(offset=(100000.0, 200000.0, 0.0))
    las.x, las.y, las.z = pts.T
    las.intensity = np.arange(len(pts), dtype=np.uint16)
    las.write(tmp_path / "in.las")
    cloud = read_cloud(tmp_path / "in.las")
    labels = np.zeros(cloud.n_points, np.uint8)
    labels[:10] = 1
    labels[-5:] = 255
    dist = np.linspace(0, 1, cloud.n_points).astype(np.float32)
    write_labelled_laz(tmp_path / "out.laz", cloud, labels, dist)
    out = laspy.read(tmp_path / "out.laz")
    assert out.header.version.minor == 4
    assert out.header.point_format.id == 3
    np.testing.assert_allclose(out.header.scales, header.scales)
    np.testing.assert_allclose(out.header.offsets, header.offsets)
    np.testing.assert_array_equal(out.prune_label, labels)
    np.testing.assert_allclose(out.change_distance, dist)
    np.testing.assert_array_equal(out.intensity, las.intensity)
    np.testing.assert_allclose(out.xyz, las.xyz)
    # relabelling a labelled file replaces the dimensions instead of adding twins
    again = labelled_las(read_cloud(tmp_path / "out.laz"), labels[::-1].copy(), dist)
    assert list(again.point_format.extra_dimension_names).count("prune_label") == 1


def test_new_las_uses_fine_scale(tmp_path):
    write_points_las(tmp_path / "n.las", _points())
    assert np.allclose(laspy.read(tmp_path / "n.las").header.scales, 1e-4)


def test_write_refuses_to_overwrite_and_leaves_no_temp(tmp_path):
    path = tmp_path / "a.laz"
    write_points(path, _points())
    before = path.read_bytes()
    with pytest.raises(OutputExistsError):
        write_points(path, _points(seed=1))
    assert path.read_bytes() == before
    write_points(path, _points(seed=1), overwrite=True)
    assert path.read_bytes() != before
    assert [p.name for p in tmp_path.iterdir()] == ["a.laz"]


def _bad(tmp_path: Path, name: str, data: bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    "name,data,message",
    [
        ("e.las", b"", "empty"),
        ("e.xyz", b"# only a comment\n", "no points"),
        ("junk.laz", b"not a laz file at all" * 20, "corrupt"),
        ("junk.ply", b"ply\nformat nonsense\n", "corrupt PLY"),
        ("nan.xyz", b"1 2 3\nnan 2 3\n1 inf 3\n", "2 points with NaN"),
        ("short.xyz", b"1 2\n3 4\n", "columns"),
        ("words.txt", b"a b c\n", "not a valid"),
        ("c.obj", b"v 1 2 3\n", "unknown extension"),
    ],
)
def test_bad_inputs_name_the_file(tmp_path, name, data, message):
    path = _bad(tmp_path, name, data)
    with pytest.raises(InputError, match=message) as info:
        read_cloud(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_cloud(tmp_path / "nope.laz")


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_truncated_las(tmp_path, suffix):
    path = tmp_path / f"full{suffix}"
    write_points(path, _points(5000))
    data = path.read_bytes()
    cut = _bad(tmp_path, f"cut{suffix}", data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated"):
        read_cloud(cut)


def test_las_with_no_points(tmp_path):
    las = laspy.LasData(laspy.LasHeader(version="1.4", point_format=6))
    las.write(tmp_path / "zero.las")
    with pytest.raises(InputError, match="no points"):
        read_cloud(tmp_path / "zero.las")


def test_nan_in_ply(tmp_path):
    pts = _points(20)
    pts[3, 1] = np.nan
    write_points(tmp_path / "n.ply", pts)
    with pytest.raises(InputError, match="NaN"):
        read_cloud(tmp_path / "n.ply")


def _write_depth(tmp_path, depth_mm, intr):
    Image.fromarray(depth_mm.astype(np.uint16)).save(tmp_path / "d.png")
    (tmp_path / "d.json").write_text(json.dumps(intr))
    return tmp_path / "d.png"


def test_tof_depth_png_back_projects_a_plane(tmp_path):
    intr = {"fx": 500.0, "fy": 500.0, "cx": 31.5, "cy": 23.5, "width": 64, "height": 48, "depth_scale": 1000.0}
    depth = np.full((48, 64), 1500, np.uint16)
    depth[0, 0] = 0  # no measurement
    png = _write_depth(tmp_path, depth, intr)
    cloud = read_cloud(png)  # intrinsics found beside the PNG as d.json
    assert cloud.n_points == 48 * 64 - 1
    pts = cloud.points_world
    np.testing.assert_allclose(pts[:, 2], 1.5)
    # the pixel at (u, v) = (63, 47) lies at x = (63 - 31.5) * 1.5 / 500
    np.testing.assert_allclose(pts[:, 0].max(), (63 - 31.5) * 1.5 / 500)
    np.testing.assert_allclose(pts[:, 1].min(), (0 - 23.5) * 1.5 / 500)


def test_tof_errors(tmp_path):
    intr = {"fx": 500.0, "fy": 500.0, "cx": 10, "cy": 10, "width": 20, "height": 20}
    png = _write_depth(tmp_path, np.zeros((20, 20)), intr)
    with pytest.raises(InputError, match="no valid"):
        read_cloud(png)
    png = _write_depth(tmp_path, np.ones((10, 20)), intr)
    with pytest.raises(InputError, match="intrinsics say 20x20"):
        read_cloud(png)
    (tmp_path / "d.json").write_text(json.dumps({"fx": 1}))
    with pytest.raises(InputError, match="lack fy"):
        read_cloud(png)
    Image.fromarray(np.zeros((20, 20, 3), np.uint8)).save(tmp_path / "rgb.png")
    with pytest.raises(InputError, match="16-bit"):
        read_cloud(tmp_path / "rgb.png", intrinsics=_intr_file(tmp_path))
    (tmp_path / "trunc.png").write_bytes((tmp_path / "d.png").read_bytes()[:30])
    with pytest.raises(InputError, match="corrupt PNG"):
        read_cloud(tmp_path / "trunc.png", intrinsics=_intr_file(tmp_path))
    with pytest.raises(InputError, match="needs intrinsics"):
        read_cloud(_copy(tmp_path / "d.png", tmp_path / "sub" / "x.png"))


def _intr_file(tmp_path):
    path = tmp_path / "good.json"
    path.write_text(json.dumps({"fx": 500.0, "fy": 500.0, "cx": 10, "cy": 10, "width": 20, "height": 20}))
    return path


def _copy(src, dst):
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(src.read_bytes())
    return dst


def test_depth_to_points_shape_is_checked():
    intr = Intrinsics(fx=1, fy=1, cx=0, cy=0, width=4, height=3)
    with pytest.raises(ValueError, match="intrinsics say"):
        depth_to_points(np.ones((4, 4)), intr)


def _scan_with_sources(tmp_path, sources, positions):
    from prune_data.io import write_scanners

    points = _points(len(sources), offset=(155000.0, 463000.0, 0.0))
    path = tmp_path / "after.laz"
    write_points_las(path, points, source=np.asarray(sources))
    if positions is not None:
        write_scanners(tmp_path / "after.scanners.json", positions)
    return path, points


def test_a_scan_with_positions_knows_where_each_point_was_measured_from(tmp_path):
    from prune_data.io import with_scan_rays

    positions = np.array([[155001.0, 462990.0, 1.5], [155001.0, 463010.0, 1.5]])
    path, _ = _scan_with_sources(tmp_path, [0, 1, 1, 0] * 25, positions)
    cloud = with_scan_rays(read_cloud(path))
    np.testing.assert_array_equal(cloud.scan_source, [0, 1, 1, 0] * 25)
    np.testing.assert_allclose(cloud.scan_positions_local + cloud.origin, positions)
    # no sidecar: no rays
    (tmp_path / "after.scanners.json").unlink()
    assert with_scan_rays(read_cloud(path)).scan_source is None


@pytest.mark.parametrize("sidecar, message", [
    ("not json", "is not a scanners sidecar"),
    ('{"positions_m": [[1, 2]]}', "non-empty list of [x, y, z]"),
    ('{"positions_m": [[1, 2, NaN]]}', "NaN or infinite"),
])
def test_a_bad_scanners_sidecar_is_named(tmp_path, sidecar, message):
    from prune_data.io import with_scan_rays

    path, _ = _scan_with_sources(tmp_path, [0] * 10, None)
    (tmp_path / "after.scanners.json").write_text(sidecar)
    with pytest.raises(InputError, match="after.scanners.json") as err:
        with_scan_rays(read_cloud(path))
    assert message in str(err.value)


def test_a_point_source_naming_no_position_is_refused(tmp_path):
    from prune_data.io import with_scan_rays

    path, _ = _scan_with_sources(tmp_path, [0, 2], np.array([[0.0, 0, 0], [1.0, 0, 0]]))
    with pytest.raises(InputError, match="point_source_id 3 names no scan position"):
        with_scan_rays(read_cloud(path))
