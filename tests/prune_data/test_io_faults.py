"""Property-based faults of the cloud readers: truncated and corrupted files of every format.

Whatever the bytes, ``read_cloud`` either refuses them with an :class:`InputError` naming the file,
or gives finite points; a file with a header that counts its points (PLY, PCD, LAS, LAZ) is never
read as fewer or more points than it says, and never padded with made-up points.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prune_data.errors import InputError
from prune_data.io import read_cloud, write_points

N = 300
COUNTED = (".ply", ".pcd", ".las", ".laz")
FORMATS = COUNTED + (".xyz",)
SETTINGS = settings(max_examples=25, derandomize=True, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("formats")
    points = np.random.default_rng(0).uniform([1000, 2000, 0], [1003, 2002, 3], (N, 3))
    out = {}
    for suffix in FORMATS:
        write_points(root / f"whole{suffix}", points)
        out[suffix] = (root / f"whole{suffix}").read_bytes()
    ascii_ply = "ply\nformat ascii 1.0\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
    out[".ply-ascii"] = (ascii_ply.format(N) + "".join(f"{x} {y} {z}\n" for x, y, z in points)).encode()
    return root, points, out


def _read(root, name, data):
    suffix = name.split("-")[0]
    path = root / f"probe{suffix}"
    path.write_bytes(data)
    try:
        return read_cloud(path)
    except InputError as exc:
        assert str(path) in str(exc)
        return None


@SETTINGS
@given(name=st.sampled_from(sorted(FORMATS) + [".ply-ascii"]), share=st.floats(0.0, 0.999))
def test_a_truncated_file_is_refused_or_read_whole(files, name, share):
    root, points, data = files
    cut = data[name][: int(len(data[name]) * share)]
    cloud = _read(root, name, cut)
    if cloud is None:
        return
    assert np.isfinite(cloud.points_world).all()
    if name.split("-")[0] in COUNTED:
        # only a cut inside the last ASCII number can go unnoticed; the count never can
        assert cloud.n_points == N
        if name != ".ply-ascii":
            np.testing.assert_allclose(cloud.points_world, points, atol=1e-3)


@SETTINGS
@given(name=st.sampled_from(sorted(FORMATS) + [".ply-ascii"]), at=st.floats(0.0, 0.999),
       garbage=st.binary(min_size=1, max_size=64))
def test_a_corrupted_file_is_refused_or_gives_finite_points(files, name, at, garbage):
    root, points, data = files
    raw = bytearray(data[name])
    k = int(len(raw) * at)
    raw[k:k + len(garbage)] = garbage
    cloud = _read(root, name, bytes(raw))
    if cloud is not None:
        assert np.isfinite(cloud.points_world).all() and cloud.n_points > 0
        if name.split("-")[0] in COUNTED and len(raw) == len(data[name]):
            assert cloud.n_points == N


@SETTINGS
@given(count=st.integers(N + 1, 2**40))
def test_a_ply_header_that_claims_more_points_is_refused(files, count):
    root, _, data = files
    raw = data[".ply"].replace(f"element vertex {N}\n".encode(), f"element vertex {count}\n".encode())
    assert _read(root, ".ply", raw) is None
