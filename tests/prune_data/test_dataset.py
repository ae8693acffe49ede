import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import laspy
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from prune_data.cli import app
from prune_data.dataset import DatasetError, diff, log, open_dataset, read_tree, summary, tag, verify
from prune_data.dataset_io import build_dataset, cylinders_to_skeleton, model_record, read_adtree_ply, read_cylinders
from prune_data.errors import ConfigError, InputError
from prune_data.io import read_cloud
from prune_data.label import LabelConfig, label_pair
from prune_data.synth.pairs import make_pair, write_pair

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def pairs_dir(tmp_path):
    """A plain layout: <tree_id>/before.laz, after.laz, meta.json for three small trees."""
    src = tmp_path / "campaign"
    for k in range(3):
        d = src / f"tree{k}"
        write_pair(make_pair(k, density_per_m2=12000.0), d)
        (d / "meta.json").write_text(json.dumps({"structure": "spindle", "variety": "elshof", "row": "1", "source": "tls",
                                                 "captured_before": "2022-01-26", "captured_after": "2022-03-01"}))
    return src


def test_build_show_and_read_back(pairs_dir, tmp_path):
    ds = tmp_path / "trees.lance"
    version, skipped = build_dataset(pairs_dir, ds, LabelConfig())
    assert version == 1 and not skipped
    rows = {r["tree_id"]: r for r in summary(ds).to_pylist()}
    assert set(rows) == {"tree0", "tree1", "tree2"} and rows["tree1"]["structure"] == "spindle"
    row = read_tree(f"{ds}@1", "tree1")
    before = read_cloud(pairs_dir / "tree1" / "before.laz")
    np.testing.assert_allclose(row["before_xyz"] + row["origin"], before.points_world, atol=6e-5)
    expected = label_pair(before, read_cloud(pairs_dir / "tree1" / "after.laz"), LabelConfig()).labels
    np.testing.assert_array_equal(row["before_label"], expected)
    assert str(row["captured_after"]) == "2022-03-01" and np.asarray(row["T_before_after"]).shape == (16,)
    assert verify(ds) == (3, [])
    props = log(ds)[0]["properties"]
    assert props["tool"].startswith("prune-data") and props["config_sha256"] and props["prune_schema_version"] == "1"
    with pytest.raises(DatasetError, match="exists"):
        build_dataset(pairs_dir, ds, LabelConfig())


def _rows(ds: Path) -> list[dict]:
    table = open_dataset(ds).to_table()
    return table.to_pylist()


def test_parallel_builds_of_a_block_write_the_sequential_dataset(pairs_dir, tmp_path):
    """Two folders (two rows of a block), labelled by 2 local workers and by 2 Ray tasks: the
    same rows, in the folders' order, as one worker; the bar counts every pair of both."""
    second = tmp_path / "row2"
    second.mkdir()
    (pairs_dir / "tree2").rename(second / "tree2")
    write_pair(make_pair(5, density_per_m2=12000.0), second / "tree5")
    runs = {}
    for name, workers, executor in (("seq", 1, "local"), ("local", 2, "local"), ("ray", 2, "ray")):
        seen: list[str] = []
        version, skipped = build_dataset([pairs_dir, second], tmp_path / f"{name}.lance", LabelConfig(), workers=workers,
                                         executor=executor, progress=seen.append)
        assert version == 1 and not skipped and seen == ["tree0", "tree1", "tree2", "tree5"]
        runs[name] = _rows(tmp_path / f"{name}.lance")
    for name in ("local", "ray"):
        assert [r["tree_id"] for r in runs[name]] == ["tree0", "tree1", "tree2", "tree5"]
        for a, b in zip(map(dict, runs[name]), map(dict, runs["seq"])):
            hash_a, hash_b = json.loads(a.pop("column_sha256")), json.loads(b.pop("column_sha256"))
            a.pop("content_sha256"), b.pop("content_sha256")  # hashes of the columns above
            assert hash_a.keys() == hash_b.keys()
            for key in a:
                va, vb = np.asarray(a[key]), np.asarray(b[key])
                if key in hash_a and va.dtype.kind != "f":
                    assert hash_a[key] == hash_b[key], (name, key)
                if va.dtype.kind == "f":  # one thread per worker against two: sums rounded in another order
                    np.testing.assert_allclose(va, vb, rtol=0, atol=1e-9, err_msg=f"{name} {key}")
                else:
                    assert np.array_equal(va, vb), (name, key)


def test_a_block_with_one_tree_id_twice_is_refused(pairs_dir, tmp_path):
    other = tmp_path / "row2"
    (other / "tree1").mkdir(parents=True)
    write_pair(make_pair(7, density_per_m2=12000.0), other / "tree1")
    r = runner.invoke(app, ["dataset", "build", str(pairs_dir), str(other), "--out", str(tmp_path / "ds.lance"), "--workers", "2"])
    assert r.exit_code == 1 and "'tree1' is in both" in r.output and "--prefix" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "ds.lance").exists()
    r = runner.invoke(app, ["dataset", "build", str(pairs_dir), "--out", str(tmp_path / "ds.lance"), "--ray-address", "auto"])
    assert r.exit_code == 1 and "--ray-address needs --executor ray" in r.output


def test_versions_tags_diff_and_label_into_dataset(pairs_dir, tmp_path):
    ds = tmp_path / "trees.lance"
    build_dataset(pairs_dir, ds, LabelConfig())
    assert tag(ds, "v1.0", None) == 1
    before_v1 = read_tree(f"{ds}@v1.0", "tree0")["before_label"]
    d = pairs_dir / "tree0"
    r = runner.invoke(app, ["label", str(d / "before.laz"), str(d / "after.laz"), "-o", str(tmp_path / "t0.laz"),
                            "--method", "radius", "--dataset", str(ds), "--tree-id", "tree0"])
    assert r.exit_code == 0, r.output
    extra = tmp_path / "new" / "tree9"
    write_pair(make_pair(9, density_per_m2=12000.0), extra)
    r = runner.invoke(app, ["label", str(extra / "before.laz"), str(extra / "after.laz"), "--dataset", str(ds)])
    assert r.exit_code == 0, r.output
    entries = log(ds)
    assert [e["version"] for e in entries] == [1, 2, 3] and entries[0]["tags"] == ["v1.0"]
    assert "label tree0" in entries[1]["message"] and "tree9" in entries[2]["message"]
    change = diff(f"{ds}@1", f"{ds}@3")
    assert change["added"] == ["tree9"] and change["removed"] == []
    assert "before_label" in change["changed"]["tree0"] and "label_config" in change["changed"]["tree0"]
    assert "before_x" not in change["changed"]["tree0"]
    # the old version is untouched
    np.testing.assert_array_equal(read_tree(f"{ds}@v1.0", "tree0")["before_label"], before_v1)
    assert summary(f"{ds}@1").num_rows == 3 and summary(ds).num_rows == 4
    with pytest.raises(DatasetError, match="tag 'v1.0' exists"):
        tag(ds, "v1.0", 2)


def test_export_round_trip(pairs_dir, tmp_path):
    ds = tmp_path / "trees.lance"
    build_dataset(pairs_dir, ds, LabelConfig())
    r = runner.invoke(app, ["dataset", "import-model", str(_qsm_file(tmp_path)), "--tree-id", "model1", "--dataset", str(ds)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "export"
    r = runner.invoke(app, ["dataset", "export", f"{ds}@2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    las = laspy.read(out / "tree2" / "before.laz")
    np.testing.assert_array_equal(las.prune_label, read_tree(ds, "tree2")["before_label"])
    assert np.isnan(las.change_distance).all()  # not stored in the dataset: unknown, never a made-up 0
    trees = pq.read_table(out / "trees.parquet").to_pandas()
    assert sorted(trees.tree_id) == ["model1", "tree0", "tree1", "tree2"]
    skel = pq.read_table(out / "skeletons.parquet").to_pandas()
    assert set(skel.tree_id) == {"model1", "tree0", "tree1", "tree2"} and (skel.tree_id == "model1").sum() == 4
    cuts = pq.read_table(out / "cuts.parquet").to_pandas()
    assert set(cuts.tree_id) <= {"tree0", "tree1", "tree2"} and (cuts.source == "refined").all()
    r = runner.invoke(app, ["dataset", "export", str(ds), "--out", str(out)])
    assert r.exit_code == 1 and "exists" in r.output


def test_bad_references(pairs_dir, tmp_path):
    ds = tmp_path / "trees.lance"
    build_dataset(pairs_dir, ds, LabelConfig())
    with pytest.raises(DatasetError, match="unknown version or tag 7"):
        open_dataset(f"{ds}@7")
    with pytest.raises(DatasetError, match="unknown version or tag 'nope'"):
        open_dataset(f"{ds}@nope")
    with pytest.raises(DatasetError, match="not a Lance dataset"):
        open_dataset(tmp_path)
    with pytest.raises(DatasetError, match="no such dataset"):
        open_dataset(tmp_path / "missing.lance")
    with pytest.raises(ConfigError, match="invalid"):
        read_tree(ds, "../../etc")
    for bad in ("../x", "a/b", "a b", ".."):
        with pytest.raises(ConfigError):
            model_record(_qsm_file(tmp_path), bad, meta={})


def test_newer_schema_is_refused(tmp_path):
    import lance
    import pyarrow as pa

    t = pa.table({"tree_id": ["a"]}).replace_schema_metadata({"prune_schema_version": "99"})
    lance.write_dataset(t, str(tmp_path / "future.lance"))
    with pytest.raises(DatasetError, match="newer schema"):
        open_dataset(tmp_path / "future.lance")


def test_verify_finds_tampered_rows(pairs_dir, tmp_path):
    import lance

    ds = tmp_path / "trees.lance"
    build_dataset(pairs_dir, ds, LabelConfig())
    table = open_dataset(ds).to_table(filter="tree_id = 'tree1'")
    labels = table["before_label"].to_pylist()
    labels[0][0] = 1 - labels[0][0]
    import pyarrow as pa

    tampered = table.set_column(table.schema.get_field_index("before_label"), "before_label",
                                pa.array(labels, pa.list_(pa.uint8()))).replace_schema_metadata(table.schema.metadata)
    lance.write_dataset(tampered, str(ds), mode="append")
    n, problems = verify(ds)
    assert n == 4 and any("tree1" in p and "before_label" in p for p in problems)
    assert verify(f"{ds}@1") == (3, [])
    r = runner.invoke(app, ["dataset", "verify", str(ds)])
    assert r.exit_code == 1


def _run(args):
    return subprocess.Popen([sys.executable, "-m", "prune_data.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_killed_build_leaves_the_previous_version(pairs_dir, tmp_path):
    ds = tmp_path / "trees.lance"
    build_dataset(pairs_dir, ds, LabelConfig())
    big = tmp_path / "big"
    for k in range(10):
        write_pair(make_pair(20 + k, density_per_m2=40000.0), big / f"b{k}")
    data_files = set((ds / "data").iterdir())
    proc = _run(["dataset", "build", str(big), "--out", str(ds), "--overwrite"])
    # kill it once it has written rows of the new version, well before ten pairs are labelled and committed
    t0 = time.monotonic()
    while set((ds / "data").iterdir()) == data_files and proc.poll() is None:
        assert time.monotonic() - t0 < 120
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode != 0, "the build finished before it could be killed"
    assert open_dataset(ds).version == 1
    assert sorted(summary(ds)["tree_id"].to_pylist()) == ["tree0", "tree1", "tree2"]
    assert verify(ds) == (3, [])


def test_two_writers_both_land_or_one_conflicts(pairs_dir, tmp_path):
    ds = tmp_path / "trees.lance"
    build_dataset(pairs_dir, ds, LabelConfig())
    procs = []
    for k in (0, 1):
        d = pairs_dir / f"tree{k}"
        procs.append(_run(["label", str(d / "before.laz"), str(d / "after.laz"), "-o", str(tmp_path / f"o{k}.laz"),
                           "--method", "radius", "--dataset", str(ds), "--tree-id", f"new{k}"]))
    results = [(p.wait(), p.stderr.read()) for p in procs]
    landed = set(summary(ds)["tree_id"].to_pylist()) & {"new0", "new1"}
    for k, (rc, stderr) in enumerate(results):
        if rc == 0:
            assert f"new{k}" in landed
        else:
            assert "another writer committed first" in stderr and f"new{k}" not in landed
    assert landed, results
    assert verify(ds)[1] == []


def test_a_write_from_a_stale_version_lands_whole_or_not_at_all(pairs_dir, tmp_path):
    """Two writers that read the same version, forced to overlap: the second commits on top of
    the version it read after the first has committed."""
    from prune_data.dataset import TreeRecord, upsert, write_records
    from prune_data.errors import DatasetConflictError

    ds = tmp_path / "trees.lance"
    build_dataset(pairs_dir, ds, LabelConfig())
    stale = open_dataset(ds)

    def rec(tid, z):
        return TreeRecord(tid, np.zeros(3), np.full((4, 3), z))

    write_records(ds, [rec("first", 1.0)], message="first", properties={"tool": "test"})
    try:
        upsert(ds, stale, [rec("second", 2.0)], message="second", properties={"tool": "test"})
    except DatasetConflictError:
        assert "second" not in summary(ds)["tree_id"].to_pylist()
    else:
        assert {"first", "second"} <= set(summary(ds)["tree_id"].to_pylist())
    # the same tree replaced by both: never a row half of each
    stale = open_dataset(ds)
    write_records(ds, [rec("first", 3.0)], message="again", properties={"tool": "test"})
    try:
        upsert(ds, stale, [rec("first", 4.0)], message="again", properties={"tool": "test"})
    except DatasetConflictError:
        pass
    assert summary(ds)["tree_id"].to_pylist().count("first") == 1
    assert read_tree(ds, "first")["before_xyz"][0, 2] in (3.0, 4.0)
    assert verify(ds)[1] == []


def _qsm_file(tmp_path):
    path = tmp_path / "model.txt"
    path.write_text("3\n0 0 0 0 0 0.5 0.03\n0 0 0.5 0 0 0.5 0.02\n0 0 0.5 0.3 0 0.1 0.01\n0\n")
    return path


def test_cylinder_models(tmp_path):
    skel = cylinders_to_skeleton(*read_cylinders(_qsm_file(tmp_path)))
    assert skel.n_vertices == 4
    np.testing.assert_allclose(skel.xyz_m[0], [0, 0, 0])
    ends = {tuple(np.round(p, 6)) for p in skel.xyz_m[1:]}
    assert ends == {(0, 0, 0.5), (0, 0, 1.0), (0.3, 0, 0.6)}
    # both upper cylinders hang from the end of the first
    first_end = int(np.flatnonzero(np.isclose(skel.xyz_m[:, 2], 0.5) & np.isclose(skel.xyz_m[:, 0], 0))[0])
    assert sorted(skel.xyz_m[np.flatnonzero(skel.parent == first_end), 2].round(6)) == [0.6, 1.0]
    csv = tmp_path / "treeqsm.csv"
    csv.write_text("radius,length,start_x,start_y,start_z,axis_x,axis_y,axis_z,parent\n0.03,0.5,0,0,0,0,0,1,0\n0.02,0.5,0,0,0.5,0,0,1,1\n")
    skel = cylinders_to_skeleton(*read_cylinders(csv))
    assert skel.n_vertices == 3 and list(skel.parent) == [-1, 0, 1]
    # a lateral starting part way up its parent (no parents in the CearLab format) splits it there
    (tmp_path / "mid.txt").write_text("3\n0 0 0 0 0 1.0 0.03\n0.01 0 0.4 0.3 0 0.1 0.01\n0 0 1.0 0 0 0.5 0.02\n")
    skel = cylinders_to_skeleton(*read_cylinders(tmp_path / "mid.txt"))
    assert skel.n_vertices == 5
    lateral_tip = int(np.argmax(skel.xyz_m[:, 0]))
    np.testing.assert_allclose(skel.xyz_m[skel.parent[lateral_tip]], [0, 0, 0.4])
    assert skel.subtree_length_m[0] == pytest.approx(1.5 + np.hypot(0.31, 0.1))
    csv.write_text("radius,length,start_x,start_y,start_z,axis_x,axis_y,axis_z,parent\n0.03,1.0,0,0,0,0,0,1,0\n"
                   "0.01,0.3,0,0,0.25,1,0,0,1\n")
    skel = cylinders_to_skeleton(*read_cylinders(csv))
    assert skel.n_vertices == 4
    np.testing.assert_allclose(skel.xyz_m[skel.parent[np.argmax(skel.xyz_m[:, 0])]], [0, 0, 0.25])
    (tmp_path / "bad.txt").write_text("5\n1 2 3\n")
    with pytest.raises(InputError, match="cylinder"):
        read_cylinders(tmp_path / "bad.txt")


def test_adtree_skeleton_ply(tmp_path):
    # two chains: 0-1-2 and a branch 1-3 written as its own chain starting at a copy of vertex 1
    # AdTree's own `-s` skeletons carry radius 0 at most vertices: the tip's here
    verts = np.array([[0, 0, 0, 0.03], [0, 0, 1, 0.02], [0, 0, 2, 0.0], [0, 0, 1, 0.01], [1, 0, 1.5, 0.005]], np.float32)
    edges = [(0, 1), (1, 2), (3, 4)]
    header = ("ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
              "property float radius\nelement edge 3\nproperty list uint32 int vertex_indices\nend_header\n").encode()
    body = verts.tobytes() + b"".join(struct.pack("<Iii", 2, a, b) for a, b in edges)
    (tmp_path / "s.ply").write_bytes(header + body)
    skel = read_adtree_ply(tmp_path / "s.ply")
    assert skel.n_vertices == 4
    branch = int(np.flatnonzero(np.isclose(skel.xyz_m[:, 0], 1))[0])
    np.testing.assert_allclose(skel.xyz_m[skel.parent[branch]], [0, 0, 1])
    assert skel.radius_m[skel.parent[branch]] == pytest.approx(0.02)


def test_add_annotated_las_and_ply(tmp_path):
    import open3d as o3d

    ds = tmp_path / "trees.lance"
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, (500, 3))
    header = laspy.LasHeader(version="1.4", point_format=6)
    header.scales = [1e-4] * 3
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts.T
    las.classification = (pts[:, 2] > 0.8).astype(np.uint8) * 4
    las.write(tmp_path / "a.laz")
    r = runner.invoke(app, ["dataset", "add-annotated", str(tmp_path / "a.laz"), "--tree-id", "ann1",
                            "--label-field", "classification", "--dataset", str(ds)])
    assert r.exit_code == 0, r.output
    np.testing.assert_array_equal(read_tree(ds, "ann1")["before_label"], (pts[:, 2] > 0.8).astype(np.uint8))
    pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts.astype(np.float32)))
    pcd.point["cut"] = o3d.core.Tensor((pts[:, 0] > 0.5).astype(np.float32)[:, None])
    o3d.t.io.write_point_cloud(str(tmp_path / "b.ply"), pcd)
    r = runner.invoke(app, ["dataset", "add-annotated", str(tmp_path / "b.ply"), "--tree-id", "ann2", "--label-field", "cut", "--dataset", str(ds)])
    assert r.exit_code == 0, r.output
    assert read_tree(ds, "ann2")["before_label"].sum() == (pts[:, 0] > 0.5).sum()
    r = runner.invoke(app, ["dataset", "add-annotated", str(tmp_path / "a.laz"), "--tree-id", "ann3", "--label-field", "nope", "--dataset", str(ds)])
    assert r.exit_code == 1 and "classification" in r.output
    assert [e["version"] for e in log(ds)] == [1, 2]


def test_import_model_with_proposed_cuts(tmp_path):
    # a 1.5 m leader (r 3 cm) with a low lateral, a thick one and a thin one, each starting part way up
    model = tmp_path / "spindle.txt"
    model.write_text("4\n0 0 0 0 0 1.5 0.03\n0 0 0.2 0.4 0 0.05 0.008\n0 0 0.8 0 0.4 0.05 0.015\n0 0 1.0 -0.4 0 0.05 0.004\n")
    ds = tmp_path / "models.lance"
    r = runner.invoke(app, ["dataset", "import-model", str(model), "--tree-id", "m1", "--structure", "spindle",
                            "--propose-cuts", "--dataset", str(ds)])
    assert r.exit_code == 0, r.output
    row = read_tree(ds, "m1")
    cuts = sorted(row["cuts"], key=lambda c: c["position"][2])
    assert [c["source"] for c in cuts] == ["rule:low_lateral", "rule:thick_lateral"]
    # just outside the collar: the leader's radius plus 1.5 cm from the junction, along the lateral
    np.testing.assert_allclose(np.asarray(cuts[0]["position"]) + row["origin"], [0.045, 0, 0.2056], atol=2e-3)
    assert cuts[1]["normal"][1] > 0.99
    r = runner.invoke(app, ["dataset", "import-model", str(model), "--tree-id", "m2", "--propose-cuts", "--dataset", str(ds)])
    assert r.exit_code == 1 and "--structure 2d or spindle" in r.output


def test_the_schema_is_declared_once_and_the_docs_list_it():
    """Writer, reader and verify derive from prune_data.schema.FEATURES; the docs' table names each."""
    from prune_data.schema import FEATURES, decode_row, encode_row, schema

    assert [c for f in FEATURES for c in f.columns] == schema().names
    rng = np.random.default_rng(0)
    values = {"tree_id": "t", "origin": [1.0, 2.0, 3.0], "before_xyz": rng.uniform(0, 1, (5, 3)),
              "before_label": np.array([0, 1, 1, 255, 0], np.uint8), "cuts": [
                  {"position": [0.1, 0.2, 0.3], "normal": [1, 0, 0], "radius": 0.01, "vertex": 2, "source": "x"}],
              "source_sha256": {"a": "b"}, "captured_before": "2022-01-26"}
    table = pa.table(encode_row(values))
    back = decode_row(table.append_column("column_sha256", pa.array([None], pa.string()))
                      .append_column("content_sha256", pa.array([None], pa.string())), 0)
    np.testing.assert_allclose(back["before_xyz"], values["before_xyz"], atol=0.5e-4)
    np.testing.assert_array_equal(back["before_label"], values["before_label"])
    assert back["cuts"][0]["vertex"] == 2 and back["after_xyz"] is None and str(back["captured_before"]) == "2022-01-26"
    doc = (ROOT / "docs" / "dataset.md").read_text()
    for f in FEATURES:
        assert f.name.split("_xyz")[0] in doc, f.name


def test_an_executor_whose_extra_is_missing_is_one_line(pairs_dir, tmp_path, monkeypatch):
    from prune_data import extras

    # a module that no environment has stands for an install without the ray extra
    monkeypatch.setitem(extras.EXTRAS, "ray", ("prune_toolchain_absent_module",))
    r = runner.invoke(app, ["dataset", "build", str(pairs_dir), "--out", str(tmp_path / "ds.lance"), "--workers", "2",
                            "--executor", "ray"])
    assert r.exit_code == 1, r.output
    assert "--executor ray needs the 'ray' extra: pip install 'prune-toolchain[ray]'" in " ".join(r.output.split())
    assert "Traceback" not in r.output and not (tmp_path / "ds.lance").exists()


def test_optimize_compacts_and_keeps_every_tagged_version(pairs_dir, tmp_path):
    ds = tmp_path / "trees.lance"
    build_dataset(pairs_dir, ds, LabelConfig())
    tag(ds, "v1.0", None)
    for k in (8, 9):  # each label into the dataset is an upsert: a fragment of its own
        extra = tmp_path / "new" / f"tree{k}"
        write_pair(make_pair(k, density_per_m2=12000.0), extra)
        r = runner.invoke(app, ["label", str(extra / "before.laz"), str(extra / "after.laz"), "--dataset", str(ds)])
        assert r.exit_code == 0, r.output
    rows_v1 = summary(f"{ds}@v1.0").to_pylist()
    rows_latest = summary(ds).to_pylist()
    fragments = len(open_dataset(ds).get_fragments())
    assert fragments >= 3
    r = runner.invoke(app, ["dataset", "optimize", str(ds), "--older-than", "0", "--dry-run"])
    assert r.exit_code == 0 and "would remove versions 2" in r.output, r.output
    assert [e["version"] for e in log(ds)] == [1, 2, 3]
    r = runner.invoke(app, ["dataset", "optimize", str(ds), "--older-than", "0"])
    assert r.exit_code == 0, r.output
    latest = open_dataset(ds).version  # compaction's own commits come after version 3
    assert f"version {latest}, fragments {fragments} -> 1" in r.output
    assert "removed versions 2, 3 " in r.output
    entries = log(ds)
    assert [e["version"] for e in entries] == [1, latest] and entries[0]["tags"] == ["v1.0"]
    assert entries[1]["message"] == "compaction (dataset optimize)"
    # the tagged version and the latest read back whole and verify; the removed ones are gone
    assert summary(f"{ds}@v1.0").to_pylist() == rows_v1 and summary(ds).to_pylist() == rows_latest
    assert verify(f"{ds}@v1.0")[1] == [] and verify(ds)[1] == []
    r = runner.invoke(app, ["dataset", "show", f"{ds}@2"])
    assert r.exit_code == 1 and "Traceback" not in r.output
    # versions younger than --older-than stay
    r = runner.invoke(app, ["dataset", "optimize", str(ds)])
    assert r.exit_code == 0 and "removed versions none" in r.output, r.output
    r = runner.invoke(app, ["dataset", "optimize", f"{ds}@v1.0"])
    assert r.exit_code == 1 and "'@' names a version to read" in r.output
