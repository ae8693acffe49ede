import hashlib
import json

import laspy
import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from prune_data.cli import app
from prune_data.errors import ConfigError, NotOwnedError
from prune_data.io import read_cloud
from prune_data.synth.orchard import SynthConfig, layout, synthesize
from prune_data.synth.rules import Rule, RuleConfig, propose_cuts
from prune_data.synth.sensors import TLSConfig
from prune_data.synth.tree import PIPE_EXPONENT, VARIETIES, make_tree
from prune_data.treegraph import Skeleton, read_skeleton_parquet

runner = CliRunner()
COARSE = TLSConfig(angular_step_deg=0.3)


@pytest.mark.parametrize("structure", ["2d", "spindle"])
@pytest.mark.parametrize("variety", ["elshof", "gaia"])
def test_trees_have_real_sizes(structure, variety):
    skel = make_tree(np.random.default_rng(3), structure, VARIETIES[variety])
    height = skel.xyz_m[:, 2].max()
    assert 2.0 <= height <= 3.6
    assert 0.03 <= 2 * skel.radius_m[0] <= 0.06
    laterals = [b for b in skel.branches() if b.order == 1]
    base_d = np.array([2 * skel.radius_m[b.vertices[0]] for b in laterals])
    assert len(laterals) >= 8 and 0.006 <= np.median(base_d) <= 0.03 and base_d.max() <= 0.035
    tips = [v for v in range(skel.n_vertices) if not skel.children[v]]
    tip_d = 2 * skel.radius_m[tips]
    assert tip_d.min() >= 0.0035 and abs(np.median(tip_d) - 0.004) < 5e-4  # one-year shoots, about 4 mm
    # pipe rule at every junction: the parent carries at least its children
    for v, kids in enumerate(skel.children):
        if len(kids) > 1:
            assert skel.radius_m[v] ** PIPE_EXPONENT >= sum(skel.radius_m[k] ** PIPE_EXPONENT for k in kids) * 0.999


def test_2d_laterals_lie_in_the_row_plane():
    skel = make_tree(np.random.default_rng(0), "2d", VARIETIES["elshof"])
    spindle = make_tree(np.random.default_rng(0), "spindle", VARIETIES["elshof"])
    spread = lambda s: np.abs(s.xyz_m[:, 1]).mean() / np.abs(s.xyz_m[:, 0]).mean()  # noqa: E731
    assert spread(skel) < 0.5 < spread(spindle)


def _toy(lateral_radius, lateral_z=1.0, lateral_dir=(1.0, 0.0, 0.0)):
    """A vertical leader (radius 2 cm) with one straight lateral."""
    leader = [np.array([0.0, 0.0, 0.05 * i]) for i in range(41)]
    xyz = leader[:]
    parent = [-1] + list(range(40))
    radius = [0.02] * 41
    j = int(round(lateral_z / 0.05))
    d = np.asarray(lateral_dir) / np.linalg.norm(lateral_dir)
    for k in range(1, 11):
        xyz.append(leader[j] + d * 0.04 * k)
        parent.append(j if k == 1 else len(xyz) - 2)
        radius.append(lateral_radius)
    return Skeleton(np.array(xyz), np.array(parent), np.array(radius))


def test_rules_choose_thick_low_and_vertical_branches():
    assert [c.rule for c in propose_cuts(_toy(0.012), RuleConfig.for_structure("2d"))] == [Rule.THICK_LATERAL]
    assert propose_cuts(_toy(0.006), RuleConfig.for_structure("2d")) == []
    assert [c.rule for c in propose_cuts(_toy(0.008), RuleConfig.for_structure("spindle"))] == [Rule.THICK_LATERAL]
    assert [c.rule for c in propose_cuts(_toy(0.004, lateral_z=0.3), RuleConfig.for_structure("2d"))] == [Rule.LOW_LATERAL]


def test_cut_lies_just_outside_the_collar():
    skel = _toy(0.012)
    (cut,) = propose_cuts(skel, RuleConfig.for_structure("2d", collar_m=0.015))
    np.testing.assert_allclose(cut.position_m, [0.02 + 0.015, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(cut.normal, [1.0, 0.0, 0.0], atol=1e-9)
    assert cut.radius_m == pytest.approx(0.012)


def test_layout_is_the_papers_mix():
    rows = layout(SynthConfig())
    assert [len(r) for r in rows] == [6, 5, 5, 5]
    assert [r[0].structure for r in rows] == ["2d", "2d", "2d", "spindle"]
    assert {r[0].variety for r in rows[:3]} == {"elshof", "gaia"}


@pytest.fixture(scope="module")
def orchard(tmp_path_factory):
    out = tmp_path_factory.mktemp("orchard")
    manifest = synthesize(SynthConfig(trees=2, seed=1, tls=COARSE, workers=1), out)
    return out, manifest


def test_orchard_files_and_truth_are_consistent(orchard):
    out, manifest = orchard
    assert len(manifest["trees"]) == 2
    tree_dir = out / manifest["trees"][0]["tree_id"]
    before = read_cloud(tree_dir / "before.laz")
    truth = pq.read_table(tree_dir / "truth" / "before_points.parquet").to_pandas()
    assert len(truth) == before.n_points
    skel = read_skeleton_parquet(tree_dir / "truth" / "skeleton.parquet")
    removed = pq.read_table(tree_dir / "truth" / "skeleton.parquet")["removed"].to_numpy()
    cuts = pq.read_table(tree_dir / "truth" / "cuts.parquet").to_pandas()
    assert 1 <= len(cuts) <= 10 and len(cuts) == manifest["trees"][0]["cuts"]
    # cuts lie on the skeleton: each at a vertex inserted on its branch
    dist = np.linalg.norm(skel.xyz_m[None, :, :] - cuts[["x", "y", "z"]].to_numpy()[:, None, :], axis=2).min(axis=1)
    assert dist.max() < 1e-6
    # removed points lie on removed branches: closer to a removed edge's axis than to a kept one's
    pts = before.points_world[(truth.label == 1).to_numpy() & (truth.part == 0).to_numpy()]
    assert len(pts) > 50
    def axis_distance(mask):
        v = np.flatnonzero(mask & (skel.parent >= 0))
        a, b = skel.xyz_m[skel.parent[v]], skel.xyz_m[v]
        ab = b - a
        t = np.clip(((pts[:, None, :] - a) * ab).sum(-1) / (ab * ab).sum(-1), 0, 1)
        return np.linalg.norm(pts[:, None, :] - (a + t[..., None] * ab), axis=2).min(axis=1)
    near_removed, near_kept = axis_distance(removed), axis_distance(~removed)
    assert (near_removed <= near_kept + 1e-3).mean() > 0.98
    assert np.median(near_removed) < 0.03


def test_truth_transform_aligns_after_onto_before(orchard):
    from scipy.spatial import cKDTree

    out, manifest = orchard
    tree_dir = out / manifest["trees"][1]["tree_id"]
    T = np.asarray(json.loads((tree_dir / "truth" / "T_before_after.json").read_text())["T_before_after"])
    b, a = read_cloud(tree_dir / "before.laz"), read_cloud(tree_dir / "after.laz")
    a_in_b = a.in_frame_of(b)
    T_local = T.copy()
    T_local[:3, 3] += T[:3, :3] @ b.origin - b.origin
    aligned = a_in_b @ T_local[:3, :3].T + T_local[:3, 3]
    d_aligned, _ = cKDTree(b.points_local).query(aligned[::20])
    d_raw, _ = cKDTree(b.points_local).query(a_in_b[::20])
    assert np.median(d_aligned) < 0.01 < np.median(d_raw)


def test_scan_positions_move_with_their_campaign(orchard):
    out, manifest = orchard
    meta = manifest["trees"][0]
    tree_dir = out / meta["tree_id"]
    T = np.asarray(json.loads((tree_dir / "truth" / "T_before_after.json").read_text())["T_before_after"])
    before = np.asarray(json.loads((tree_dir / "before.scanners.json").read_text())["positions_m"])
    after = np.asarray(json.loads((tree_dir / "after.scanners.json").read_text())["positions_m"])
    assert before.shape == after.shape == (4, 3)
    base = np.asarray(meta["position_world"])
    for pos in (before, after @ T[:3, :3].T + T[:3, 3]):
        # in the alleys either side of the row, at a tripod's height, in the tree's world frame
        assert (np.abs(pos[:, 1] - base[1]) > 1.2).all() and ((pos[:, 2] - base[2] > 1.2) & (pos[:, 2] - base[2] < 1.8)).all()
    assert not np.allclose(before, after)


def test_each_point_names_the_scan_position_that_measured_it(orchard):
    out, manifest = orchard
    tree_dir = out / manifest["trees"][0]["tree_id"]
    las = laspy.read(tree_dir / "before.laz")
    positions = np.asarray(json.loads((tree_dir / "before.scanners.json").read_text())["positions_m"])
    source = np.asarray(las.point_source_id).astype(int) - 1
    assert set(np.unique(source)) == set(range(len(positions)))
    step = np.radians(COARSE.angular_step_deg)
    points = np.column_stack([las.x, las.y, las.z])
    for k, position in enumerate(positions):
        # a point's azimuth from its own position lies on that position's beam grid (the range noise
        # moves it along its beam only)
        v = points[source == k] - position
        grid = np.arctan2(v[:, 1], v[:, 0]) / step
        off = (grid - grid[0] + 0.5) % 1.0 - 0.5
        assert np.abs(off).max() < 0.05


def test_every_scan_position_covers_the_whole_file(orchard):
    # each file holds the crop box (the tree's box and crop_margin_m more) at every height; a
    # position that scanned only the tree's own box left the margin to whichever positions' windows
    # reached it, other ones after than before, and wood scanned before and not after read as removed
    out, manifest = orchard
    margin = 0.2 + manifest["config"]["crop_margin_m"]
    cell_m = 0.1
    for meta in manifest["trees"]:
        tree_dir = out / meta["tree_id"]
        skel = read_skeleton_parquet(tree_dir / "truth" / "skeleton.parquet")
        lo, hi = skel.xyz_m.min(axis=0)[:2] - margin, skel.xyz_m.max(axis=0)[:2] + margin
        cells = np.ceil((hi - lo) / cell_m).astype(int)
        for phase in ("before", "after"):
            las = laspy.read(tree_dir / f"{phase}.laz")
            points = np.column_stack([las.x, las.y, las.z])
            if phase == "after":
                T = np.asarray(json.loads((tree_dir / "truth" / "T_before_after.json").read_text())["T_before_after"])
                points = points @ T[:3, :3].T + T[:3, 3]
            source = np.asarray(las.point_source_id).astype(int)
            for k in np.unique(source):
                ij = np.floor((points[source == k, :2] - lo) / cell_m).astype(int)
                ij = ij[((ij >= 0) & (ij < cells)).all(axis=1)]
                covered = len(np.unique(ij[:, 0] * cells[1] + ij[:, 1])) / cells.prod()
                assert covered > 0.97, (meta["tree_id"], phase, int(k), covered)


def test_a_scan_window_holds_every_direction_into_its_box():
    # the steepest view of a box's top is where it comes nearest, mid-side for a scanner in front of
    # a side: a window bounded by the corners' elevations missed the top of the near face there
    from prune_data.synth.mesh import TriMesh
    from prune_data.synth.sensors import PART_TREE, Scene, tls_scan

    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([2.0, 1.0, 3.0])
    face = TriMesh(np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 0.0, 3.0], [0.0, 0.0, 3.0]]),
                   np.array([[0, 1, 2], [0, 2, 3]]), np.full(2, -1))
    hits = tls_scan(Scene([(face, PART_TREE)]), np.array([1.0, -2.0, 1.5]), lo, hi,
                    TLSConfig(angular_step_deg=0.3, range_noise_m=0.0, intensity=False), np.random.default_rng(0))
    # one elevation step on the face, 2 m away in x and y, at its steepest (37 deg): dz = r dθ / cos²θ
    step_m = 2.0 * np.radians(0.3) / np.cos(np.radians(37.0)) ** 2
    middle = np.abs(hits.points[:, 0] - 1.0) < 0.05
    assert hits.points[middle, 2].max() > 3.0 - step_m
    assert hits.points[middle, 2].min() < step_m


def test_same_seed_same_files(orchard, tmp_path):
    out, manifest = orchard
    again = synthesize(SynthConfig(trees=2, seed=1, tls=COARSE, workers=2), tmp_path / "again")
    tid = manifest["trees"][0]["tree_id"]
    for rel in ("before.laz", "after.laz", "truth/before_points.parquet", "truth/cuts.parquet"):
        h = [hashlib.sha256((root / tid / rel).read_bytes()).hexdigest() for root in (out, tmp_path / "again")]
        assert h[0] == h[1], rel
    assert [t["cuts"] for t in again["trees"]] == [t["cuts"] for t in manifest["trees"]]


def test_tof_frames_read_back_as_the_label_command_reads_them(tmp_path):
    manifest = synthesize(SynthConfig(trees=1, sensor="tof", workers=1), tmp_path / "tof")
    tree_dir = tmp_path / "tof" / manifest["trees"][0]["tree_id"]
    from prune_data.label import load_input

    from_png = load_input(tree_dir / "before.png", transform=tree_dir / "before_T_world_camera.json", intrinsics=None)
    from_laz = read_cloud(tree_dir / "before.laz")
    np.testing.assert_allclose(from_png.points_world, from_laz.points_world, atol=2e-4)
    truth = pq.read_table(tree_dir / "truth" / "before_points.parquet")
    assert truth.num_rows == from_laz.n_points and (truth["part"].to_numpy() == 6).any()  # flying pixels


def test_bad_parameters(tmp_path):
    with pytest.raises(ConfigError, match="at least 1"):
        SynthConfig(trees=0)
    with pytest.raises(ConfigError, match="mixed, 2d, spindle"):
        SynthConfig(structure="bush")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep me")
    for overwrite in (False, True):  # a folder of the user's: never replaced
        with pytest.raises(NotOwnedError, match="not made by this toolchain"):
            synthesize(SynthConfig(trees=1, tls=COARSE), tmp_path / "full", overwrite=overwrite)
    assert (tmp_path / "full" / "x").read_text() == "keep me"
    r = runner.invoke(app, ["synth", "--out", str(tmp_path / "full"), "--trees", "1"])
    assert r.exit_code == 1 and "not made by this toolchain" in r.output
    r = runner.invoke(app, ["synth", "--out", str(tmp_path / "n"), "--trees", "-2"])
    assert r.exit_code == 1 and "--trees" in r.output
    r = runner.invoke(app, ["synth", "--out", str(tmp_path / "n"), "--structure", "bush"])
    assert r.exit_code == 1 and "spindle" in r.output


def test_synth_cli_writes_manifest(tmp_path):
    r = runner.invoke(app, ["synth", "--out", str(tmp_path / "o"), "--trees", "1", "--angular-step", "0.3", "--workers", "1"])
    assert r.exit_code == 0, r.output
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["config"]["tls"]["angular_step_deg"] == 0.3 and manifest["parts"]["5"] == "neighbour"
    las = laspy.read(tmp_path / "o" / manifest["trees"][0]["tree_id"] / "before.laz")
    assert las.intensity.max() > 0


def test_rows_are_scanned_whole_with_true_tree_and_label(tmp_path):
    from prune_data.synth.orchard import TRUE_LABEL, TRUE_TREE

    config = SynthConfig(trees=3, structure="spindle", rows=True, tls=TLSConfig(angular_step_deg=0.3), workers=1)
    manifest = synthesize(config, tmp_path / "o")
    row = tmp_path / "o" / "rows" / "r0"
    trees = json.loads((row / "trees.json").read_text())["trees"]
    assert [t["true_tree"] for t in trees] == [1, 2, 3] and manifest["rows"][0]["trees"] == 3
    before, after = laspy.read(row / "before.laz"), laspy.read(row / "after.laz")
    tree_of, label = np.asarray(before[TRUE_TREE]), np.asarray(before[TRUE_LABEL])
    assert set(np.unique(tree_of)) == {0, 1, 2, 3} and TRUE_LABEL not in after.point_format.extra_dimension_names
    # wood has a label 0 or 1, everything else 255; removed wood is gone after pruning
    assert (label[tree_of == 0] == 255).all() and set(np.unique(label[tree_of > 0])) <= {0, 1}
    assert (label == 1).sum() == manifest["rows"][0]["points"]["removed"] > 0
    assert len(before) == manifest["rows"][0]["points"]["before"]
    # the after campaign is moved by the recorded rigid offset: applied to the after points, they meet the before scan
    from scipy.spatial import cKDTree

    T = np.asarray(json.loads((row / "truth" / "T_before_after.json").read_text())["T_before_after"])
    a = np.column_stack([after.x, after.y, after.z])[np.asarray(after[TRUE_TREE]) > 0]
    b = np.column_stack([before.x, before.y, before.z])[tree_of > 0]
    d, _ = cKDTree(b).query(a @ T[:3, :3].T + T[:3, 3])
    assert np.median(d) < 0.01


def test_rows_need_the_tls():
    with pytest.raises(ConfigError, match="--rows scans whole rows with the TLS"):
        SynthConfig(rows=True, sensor="tof")
