"""prune-data split: per-tree files from row scans, streamed, and its refusals."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import laspy
import numpy as np
import pytest
from typer.testing import CliRunner

from prune_data.cli import app
from prune_data.split import SOURCE_INDEX, SplitConfig, split_rows
from tests.prune_data.row_data import ORIGIN, cylinder, ground, tree, write_row

runner = CliRunner()


def _row(rng, *, pruned: bool = False):
    """Two trees 1 m apart, B's falling branch ending on A's level one past the middle, a post beside the row and a
    wire through both trunks."""
    a = tree(rng, 0.0, branches=((1.3, 180.0, 0.5), (1.5, 90.0, 0.5), (0.7, 270.0, 0.5)))
    a_long = cylinder(rng, [0.0, 0.0, 1.0], [0.75, 0.0, 1.0], 0.012)
    b = tree(rng, 1.0, branches=((1.3, 0.0, 0.5), (1.5, 90.0, 0.5), (0.7, 270.0, 0.5)))
    b_long = cylinder(rng, [1.0, 0.024, 1.5], [0.63, 0.024, 0.98], 0.012)
    post = cylinder(rng, [0.5, 0.35, -0.02], [0.5, 0.35, 2.4], 0.04)
    wire = cylinder(rng, [-0.8, 0.0, 1.6], [1.8, 0.0, 1.6], 0.002, spacing_m=0.002)
    parts = [(ground(rng, -1.0, 2.0), 0), (a, 1), (a_long, 1), (b, 2), (post, 0), (wire, 0)]
    if not pruned:
        parts.append((b_long, 2))
    return parts, a_long


def _split(tmp_path: Path, after_shift=(0.2, 0.1, 0.0), **kw):
    rng = np.random.default_rng(0)
    parts, a_long = _row(rng)
    before_pts, truth = write_row(tmp_path / "before.laz", parts)
    after_parts, _ = _row(np.random.default_rng(1), pruned=True)
    write_row(tmp_path / "after.laz", after_parts, shift=after_shift)
    summary = split_rows(tmp_path / "before.laz", tmp_path / "after.laz", tmp_path / "trees", SplitConfig(chunk_points=20_000, **kw))
    return summary, before_pts, truth, a_long


def _owned(folder: Path) -> dict[str, np.ndarray]:
    return {d.name: np.asarray(laspy.read(d / "before.laz")[SOURCE_INDEX]).astype(np.int64)
            for d in sorted(folder.iterdir()) if d.is_dir()}


def test_split_gives_wood_to_the_tree_it_grows_from(tmp_path):
    summary, pts, truth, a_long = _split(tmp_path)
    assert [t["tree_id"] for t in summary.trees] == ["t000", "t001"]
    assert len(summary.posts) == 1 and abs(summary.posts[0]["position_world"][1] - ORIGIN[1] - 0.35) < 0.05
    owned = _owned(tmp_path / "trees")
    assigned = np.zeros(len(truth), np.int64)
    for k, tid in enumerate(["t000", "t001"]):
        assigned[owned[tid]] = k + 1
    wood = truth > 0
    # the lowest 12 cm of a trunk go with the ground
    assert (assigned[wood & (pts[:, 2] > 0.12)] == truth[wood & (pts[:, 2] > 0.12)]).mean() > 0.98
    # A's branch past the middle lies nearer B's trunk, touches B's branch at x = 0.65 m, and is A's
    tip = (truth == 1) & (pts[:, 0] > 0.55) & (np.abs(pts[:, 2] - 1.0) < 0.02) & (pts[:, 1] < 0.012)
    assert tip.sum() > 100 and (assigned[tip] == 1).mean() > 0.95
    # nothing of the post, the ground or the wire farther than 10 cm from wood is in a tree
    from scipy.spatial import cKDTree

    far = ~wood & (cKDTree(pts[wood]).query(pts, k=1)[0] > 0.1)
    assert far.sum() > 10_000 and (assigned[far] > 0).mean() < 0.001


def test_split_after_in_the_before_frame_with_the_same_ids(tmp_path):
    summary, pts, truth, _ = _split(tmp_path)
    T = np.asarray(summary.T_before_after)
    assert np.abs(T[:3, 3] - [-0.2, -0.1, 0.0] - (np.eye(3) - T[:3, :3]) @ ORIGIN).max() < 0.01
    from scipy.spatial import cKDTree

    for tid, k in (("t000", 1), ("t001", 2)):
        after = laspy.read(tmp_path / "trees" / tid / "after.laz")
        moved = np.column_stack([after.x, after.y, after.z]) - ORIGIN
        d, _ = cKDTree(pts[truth == k]).query(moved)
        assert np.median(d) < 0.005, tid
    meta = json.loads((tmp_path / "trees" / "t001" / "meta.json").read_text())
    assert meta["source"] == "split row scan" and "after_moved_by" in meta


def test_each_tree_gets_the_rows_scan_positions_moved_with_its_points(tmp_path):
    from prune_data.io import write_scanners

    positions = np.asarray(ORIGIN) + np.array([[0.5, -3.0, 1.5], [0.5, 3.0, 1.5]])
    write_scanners(tmp_path / "before.scanners.json", positions)
    # the after campaign stands where the before one stood, and its file is shifted like its points
    write_scanners(tmp_path / "after.scanners.json", positions + [0.2, 0.1, 0.0])
    summary, *_ = _split(tmp_path)
    T = np.asarray(summary.T_before_after)
    for tid in ("t000", "t001"):
        folder = tmp_path / "trees" / tid
        before = json.loads((folder / "before.scanners.json").read_text())["positions_m"]
        after = np.asarray(json.loads((folder / "after.scanners.json").read_text())["positions_m"])
        np.testing.assert_allclose(before, positions)
        np.testing.assert_allclose(after, (positions + [0.2, 0.1, 0.0]) @ T[:3, :3].T + T[:3, 3], atol=1e-9)
        assert np.abs(after - positions).max() < 0.02


def test_split_streams_the_same_as_one_chunk(tmp_path):
    (tmp_path / "a").mkdir()
    a, *_ = _split(tmp_path / "a")
    rng = np.random.default_rng(0)
    (tmp_path / "b").mkdir()
    write_row(tmp_path / "b" / "before.laz", _row(rng)[0])
    b = split_rows(tmp_path / "b" / "before.laz", None, tmp_path / "b" / "trees", SplitConfig(chunk_points=10_000_000))
    assert [t["points_before"] for t in a.trees] == [t["points_before"] for t in b.trees]


def test_split_cli_refusals(tmp_path):
    rng = np.random.default_rng(0)
    write_row(tmp_path / "flat.laz", [(ground(rng, 0.0, 3.0), 0), (rng.normal([1.0, 0.0, 1.5], 0.1, (3000, 3)), 0)])
    res = runner.invoke(app, ["split", str(tmp_path / "flat.laz"), "--out", str(tmp_path / "o1")])
    assert res.exit_code == 1 and "no trunk found" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o1").exists()

    parts, _ = _row(rng)
    write_row(tmp_path / "row.laz", parts)
    write_row(tmp_path / "far.laz", parts, shift=(40.0, 0.0, 0.0))
    res = runner.invoke(app, ["split", str(tmp_path / "row.laz"), str(tmp_path / "far.laz"), "--out", str(tmp_path / "o2")])
    assert res.exit_code == 1 and "does not overlap the before row" in res.output
    assert not (tmp_path / "o2").exists()

    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    res = runner.invoke(app, ["split", str(tmp_path / "row.laz"), "--out", str(tmp_path / "mine"), "--overwrite"])
    assert res.exit_code == 1 and (tmp_path / "mine" / "notes.txt").read_text() == "keep"

    res = runner.invoke(app, ["split", str(tmp_path / "row.laz"), "--out", str(tmp_path / "o3")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["split", str(tmp_path / "row.laz"), "--out", str(tmp_path / "o3"), "--overwrite"])
    assert res.exit_code == 0, res.output


def test_split_names_trunks_it_merged(tmp_path):
    rng = np.random.default_rng(0)
    twin = [cylinder(rng, [x, 0, -0.02], [x, 0, 1.5], 0.02) for x in (0.0, 0.07)]
    arms = [cylinder(rng, [x, 0, h], [x + s * 0.6, 0, h + 0.1], 0.01) for x, s in ((0.0, -1), (0.07, 1)) for h in (0.8, 1.1, 1.4)]
    write_row(tmp_path / "twin.laz", [(ground(rng, -1.0, 1.0), 0), *((p, 1) for p in twin + arms)])
    res = runner.invoke(app, ["split", str(tmp_path / "twin.laz"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "o" / "split.json").read_text())
    assert len(summary["trees"]) == 1 and len(summary["merged"]) == 1 and "t000" in summary["merged"][0]
    assert "merged" in res.output


def _write_copc(path: Path, pts_world: np.ndarray) -> None:
    import copclib
    cfg = copclib.CopcConfigWriter(6, copclib.Vector3(0.0001, 0.0001, 0.0001), copclib.Vector3(*np.floor(pts_world.min(0))))
    h = cfg.las_header
    h.min, h.max = copclib.Vector3(*pts_world.min(0)), copclib.Vector3(*pts_world.max(0))
    centre = 0.5 * (pts_world.min(0) + pts_world.max(0))
    cfg.copc_info.center_x, cfg.copc_info.center_y, cfg.copc_info.center_z = centre
    cfg.copc_info.halfsize = float((pts_world.max(0) - pts_world.min(0)).max()) / 2 + 0.01
    cfg.copc_info.spacing = 0.1
    writer = copclib.FileWriter(str(path), cfg)
    points = copclib.Points(writer.copc_config.las_header)
    for p in pts_world:
        q = points.CreatePoint()
        q.x, q.y, q.z = p
        points.AddPoint(q)
    writer.AddNode(copclib.VoxelKey.RootKey(), points)
    writer.Close()


def test_split_reads_copc_and_refuses_a_broken_hierarchy(tmp_path):
    rng = np.random.default_rng(0)
    parts, _ = _row(rng)
    pts = np.concatenate([p for p, _ in parts]) + ORIGIN
    _write_copc(tmp_path / "row.copc.laz", pts)
    res = runner.invoke(app, ["split", str(tmp_path / "row.copc.laz"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert len(json.loads((tmp_path / "o" / "split.json").read_text())["trees"]) == 2

    broken = tmp_path / "broken.copc.laz"
    data = bytearray((tmp_path / "row.copc.laz").read_bytes())
    with laspy.CopcReader.open(str(tmp_path / "row.copc.laz")) as r:
        at = int(r.copc_info.hierarchy_root_offset)
    struct.pack_into("<Q", data, at + 16, len(data) * 10)  # the root entry's chunk offset, past the end of the file
    broken.write_bytes(bytes(data))
    res = runner.invoke(app, ["split", str(broken), "--out", str(tmp_path / "o2")])
    assert res.exit_code == 1 and "COPC hierarchy is broken" in res.output and "broken.copc.laz" in res.output
    assert not (tmp_path / "o2").exists()


def test_label_refuses_a_file_larger_than_memory(tmp_path, monkeypatch):
    import prune_data.io as io

    rng = np.random.default_rng(0)
    write_row(tmp_path / "row.laz", _row(rng)[0])
    write_row(tmp_path / "row_after.laz", _row(rng, pruned=True)[0])
    monkeypatch.setattr(io, "available_memory_bytes", lambda: 1_000_000)
    res = runner.invoke(app, ["label", str(tmp_path / "row.laz"), str(tmp_path / "row_after.laz")])
    assert res.exit_code == 1 and "more than the 0.0 GB of memory free" in res.output and "prune-data split" in res.output
    # split streams the same file within that memory
    res = runner.invoke(app, ["split", str(tmp_path / "row.laz"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output


def _block(root: Path) -> Path:
    rows = root / "rows"
    for k in range(2):
        (rows / f"r{k}").mkdir(parents=True)
        parts, _ = _row(np.random.default_rng(10 + k))
        write_row(rows / f"r{k}" / "before.laz", parts)
        after_parts, _ = _row(np.random.default_rng(20 + k), pruned=True)
        write_row(rows / f"r{k}" / "after.laz", after_parts, shift=(0.1, 0.05, 0.0))
    return rows


def test_a_block_splits_row_by_row_in_parallel_as_each_row_alone(tmp_path):
    from prune_data.dataset_io import find_block_pairs

    rows = _block(tmp_path)
    r = runner.invoke(app, ["split", str(rows), "--out", str(tmp_path / "split"), "--workers", "2", "--chunk-points", "20000"])
    assert r.exit_code == 0, r.output
    assert "in 2 rows" in r.output
    for k in range(2):
        alone = tmp_path / f"alone{k}"
        split_rows(rows / f"r{k}" / "before.laz", rows / f"r{k}" / "after.laz", alone,
                   SplitConfig(chunk_points=20_000, prefix=f"r{k}_t"))
        in_block = _owned(tmp_path / "split" / f"r{k}")
        assert list(in_block) == [f"r{k}_t000", f"r{k}_t001"]
        for tid, idx in _owned(alone).items():
            np.testing.assert_array_equal(in_block[tid], idx)
    # dataset build takes the block folder as its rows, in order
    pairs = find_block_pairs([tmp_path / "split"])
    assert [p[0] for p in pairs] == ["r0_t000", "r0_t001", "r1_t000", "r1_t001"]


def test_a_block_with_a_row_that_cannot_split_writes_nothing(tmp_path):
    rows = _block(tmp_path)
    (rows / "r2").mkdir()
    write_row(rows / "r2" / "before.laz", [(ground(np.random.default_rng(3), -1.0, 2.0), 0)])
    r = runner.invoke(app, ["split", str(rows), "--out", str(tmp_path / "split"), "--workers", "2"])
    assert r.exit_code == 1 and "row r2 refused, nothing written" in r.output and "no trunk found" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "split").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging folder left
    r = runner.invoke(app, ["split", str(rows), str(rows / "r0" / "after.laz"), "--out", str(tmp_path / "split")])
    assert r.exit_code == 1 and "give no AFTER" in r.output
    r = runner.invoke(app, ["split", str(rows / "r0" / "before.laz"), "--out", str(tmp_path / "split"), "--workers", "2"])
    assert r.exit_code == 1 and "the rows of a block" in r.output


def test_a_prefix_that_makes_invalid_tree_ids_is_refused_before_any_work(tmp_path):
    from prune_data.errors import ConfigError

    with pytest.raises(ConfigError, match="invalid"):
        SplitConfig(prefix="r0/")
    r = runner.invoke(app, ["split", str(tmp_path / "missing.laz"), "--out", str(tmp_path / "trees"), "--prefix", "a b"])
    assert r.exit_code == 1 and "invalid" in r.output and "Traceback" not in r.output
