import numpy as np
import pytest

from prune_data.cuts import CutMethod, define_cuts, vertex_labels
from prune_data.errors import ReconstructionError
from prune_data.skeleton import cylinder_distance
from prune_data.synth.mesh import sample_surface, skeleton_mesh
from prune_data.synth.orchard import SynthConfig, TreeSpec, _grow
from prune_data.treegraph import Skeleton


def _labelled_surface(grown, rng, n=80000):
    """Points on the true mesh, labelled by whether their edge is removed."""
    mesh = skeleton_mesh(grown.skeleton)
    pts, tri = sample_surface(mesh, n, rng)
    return pts, grown.removed[mesh.edge[tri]].astype(np.uint8)


def test_algorithm1_on_a_chain():
    xyz = np.array([[0, 0, z] for z in np.arange(0, 1.01, 0.1)], float)
    skel = Skeleton(xyz, np.arange(-1, 10), np.full(11, 0.01))
    pts = np.array([[0.01, 0, z] for z in np.arange(0, 1.0, 0.01)])
    labels = (pts[:, 2] > 0.55).astype(np.uint8)
    (cut,) = define_cuts(skel, pts, labels, method=CutMethod.ALGORITHM1)
    np.testing.assert_allclose(cut.position_m, [0, 0, 0.6])
    np.testing.assert_allclose(cut.normal, [0, 0, 1])
    (refined,) = define_cuts(skel, pts, labels)
    assert abs(refined.position_m[2] - 0.555) < 0.01


@pytest.mark.parametrize("index", [0, 1, 2])
def test_cuts_on_a_true_skeleton_find_the_true_cuts(index):
    grown = _grow(SynthConfig(), TreeSpec("t", 0, index, "2d" if index != 1 else "spindle", "elshof"))
    pts, labels = _labelled_surface(grown, np.random.default_rng(index))
    truth = np.array([c.position_m for c in grown.cuts])
    for method in CutMethod:
        cuts = np.array([c.position_m for c in define_cuts(grown.skeleton, pts, labels, method=method)])
        d = np.linalg.norm(cuts[:, None] - truth[None], axis=2)
        recall = (d.min(axis=0) < 0.05).mean()
        precision = (d.min(axis=1) < 0.05).mean()
        if method is CutMethod.REFINED:
            # thin shoots that touch the leader along their length merge into one piece with it
            matched = d.min(axis=1)[d.min(axis=1) < 0.05]
            assert recall >= 0.7 and precision >= 0.75 and np.median(matched) < 0.01, (recall, precision)
        else:
            assert recall >= 0.8, (method, recall)


@pytest.mark.parametrize(("slant_deg", "n_points", "noise_m"), [(10.0, 30000, 0.0005), (12.0, 10000, 0.002)])
def test_a_shoot_leaving_its_parent_at_a_slant_is_cut_where_it_meets_the_parent(slant_deg, n_points, noise_m):
    # a 3 cm parent along x and a 5 mm shoot leaving it at a slant, kept up to 1.5 cm past where its
    # axis leaves the parent's surface (the stub outside the collar) and removed beyond: the shoot
    # stays within the contact distance of the parent for centimetres, and the cut must not drift
    # out along it (the contact patch's centre lay 1.2 to 2 cm out)
    d = np.array([np.cos(np.radians(slant_deg)), 0.0, np.sin(np.radians(slant_deg))])
    j = np.array([0.3, 0.0, 0.0])
    cut_t = 0.03 / np.sin(np.radians(slant_deg)) + 0.015
    xyz = np.array([[0, 0, 0], j, [0.6, 0, 0], j + cut_t * d, j + (cut_t + 0.12) * d, j + (cut_t + 0.25) * d])
    skel = Skeleton(xyz, np.array([-1, 0, 1, 1, 3, 4]), np.array([0.03, 0.03, 0.03, 0.005, 0.005, 0.004]))
    mesh = skeleton_mesh(skel, sides=16)
    pts, tri = sample_surface(mesh, n_points, np.random.default_rng(0))
    pts += np.random.default_rng(1).normal(0, noise_m, pts.shape)
    labels = np.isin(mesh.edge[tri], [4, 5]).astype(np.uint8)
    (cut,) = define_cuts(skel, pts, labels)
    assert np.linalg.norm(cut.position_m - xyz[3]) < 0.01
    assert cut.normal @ d > 0.9


@pytest.mark.parametrize(("radius_m", "bend_deg", "noise_m"), [(0.006, 0.0, 0.0), (0.005, 20.0, 0.0005), (0.003, 0.0, 0.001)])
def test_a_label_gap_inside_a_removed_branch_makes_no_second_cut(radius_m, bend_deg, noise_m):
    # a shoot removed 1.5 cm outside its parent's surface, with 2-2.5 cm of its wood labelled kept
    # half way out (a label gap): one cut at the junction, none at the gap. Where the shoot bends
    # in the gap, or is thin and noisy, the straight walk back from the far piece crosses the gap's
    # kept points on its axis: that is no junction (a walk that stopped there cut at the gap)
    d = np.array([np.cos(np.radians(45.0)), 0.0, np.sin(np.radians(45.0))])
    bent = np.array([np.cos(np.radians(45.0 + bend_deg)), 0.0, np.sin(np.radians(45.0 + bend_deg))])
    j = np.array([0.3, 0.0, 0.0])
    cut_t, gap_t, gap_m = 0.03 / np.sin(np.radians(45.0)) + 0.015, 0.1, 0.025 if bend_deg == 0 else 0.02
    bend = j + (cut_t + gap_t + gap_m / 2) * d
    xyz = np.array([[0, 0, 0], j, [0.6, 0, 0], j + cut_t * d, bend, bend + 0.2 * bent])
    skel = Skeleton(xyz, np.array([-1, 0, 1, 1, 3, 4]), np.array([0.03, 0.03, 0.03, radius_m, radius_m, radius_m]))
    mesh = skeleton_mesh(skel, sides=16)
    pts, tri = sample_surface(mesh, 30000, np.random.default_rng(0))
    # the pieces' end caps lie inside the wood, where no scanner sees
    outside = cylinder_distance(skel, pts) > -0.1 * radius_m
    pts, tri = pts[outside], tri[outside]
    pts += np.random.default_rng(1).normal(0, noise_m, pts.shape)
    t = (pts - j) @ d
    shoot = np.isin(mesh.edge[tri], [4, 5])
    labels = (shoot & ~((t > cut_t + gap_t) & (t < cut_t + gap_t + gap_m))).astype(np.uint8)
    (cut,) = define_cuts(skel, pts, labels)
    assert np.linalg.norm(cut.position_m - xyz[3]) < 0.01


def test_no_labels_is_an_error():
    skel = Skeleton(np.array([[0, 0, 0], [0, 0, 1.0]]), np.array([-1, 0]), np.array([0.01, 0.01]))
    with pytest.raises(ReconstructionError, match="labelled 0 or 1"):
        vertex_labels(skel, np.zeros((3, 3)), np.full(3, 255, np.uint8))


def test_model_and_cuts_commands(tmp_path):
    import pyarrow.parquet as pq
    from typer.testing import CliRunner

    from prune_data.cli import app
    from prune_data.dataset_io import read_adtree_ply
    from prune_data.io import PointCloud, write_labelled_laz
    from prune_data.treegraph import read_skeleton_parquet

    grown = _grow(SynthConfig(), TreeSpec("t", 0, 1, "spindle", "elshof"))
    pts, labels = _labelled_surface(grown, np.random.default_rng(0), n=60000)
    # a UTM-scale origin, where float32 steps are 0.5 m: every output must keep the input's coordinates
    origin, low = np.array([512345.0, 5801234.0, 120.0]), pts.min(axis=0)
    write_labelled_laz(tmp_path / "t.laz", PointCloud(pts - low, origin, tmp_path / "t.laz"), labels, np.zeros(len(pts), np.float32))
    runner = CliRunner()
    r = runner.invoke(app, ["model", str(tmp_path / "t.laz"), "-o", str(tmp_path / "m"), "--mesh", str(tmp_path / "mesh.ply")])
    assert r.exit_code == 0, r.output
    skel = read_skeleton_parquet(tmp_path / "m.parquet")
    ply = read_adtree_ply(tmp_path / "m.ply")
    assert ply.n_vertices == skel.n_vertices
    np.testing.assert_allclose(np.sort(ply.xyz_m, axis=0), np.sort(skel.xyz_m, axis=0), rtol=0, atol=1e-6)
    assert np.abs(skel.xyz_m - (pts.mean(axis=0) - low + origin)).max() < 5.0  # world coordinates, not local
    import plyfile

    mesh_v = plyfile.PlyData.read(str(tmp_path / "mesh.ply"))["vertex"].data
    mesh_xyz = np.column_stack([mesh_v[a] for a in "xyz"])
    lo, hi = skel.xyz_m.min(axis=0) - skel.radius_m.max(), skel.xyz_m.max(axis=0) + skel.radius_m.max()
    assert (mesh_xyz >= lo - 1e-6).all() and (mesh_xyz <= hi + 1e-6).all()  # the mesh in the skeleton's frame
    r = runner.invoke(app, ["cuts", str(tmp_path / "t.laz"), "-o", str(tmp_path / "c.parquet"), "--skeleton", str(tmp_path / "m.parquet")])
    assert r.exit_code == 0, r.output
    found = pq.read_table(tmp_path / "c.parquet").to_pandas()[["x", "y", "z"]].to_numpy()
    truth = np.array([c.position_m for c in grown.cuts]) - low + origin
    d = np.linalg.norm(found[:, None] - truth[None], axis=2)
    assert (d.min(axis=0) < 0.05).mean() >= 0.75
    r = runner.invoke(app, ["cuts", str(tmp_path / "t.laz"), "-o", str(tmp_path / "c.parquet")])
    assert r.exit_code == 1 and "exists" in r.output
    r = runner.invoke(app, ["cuts", str(tmp_path / "t.laz"), "-o", str(tmp_path / "c2.parquet"), "--method", "magic"])
    assert r.exit_code == 1 and "algorithm1, refined" in r.output


def test_propose_cuts_on_a_skeleton(tmp_path):
    import pyarrow.parquet as pq
    from typer.testing import CliRunner

    from prune_data.cli import app
    from prune_data.synth.tree import VARIETIES, make_tree
    from prune_data.treegraph import write_skeleton_parquet

    skel = make_tree(np.random.default_rng(2), "spindle", VARIETIES["elshof"])
    write_skeleton_parquet(skel, tmp_path / "s.parquet")
    r = CliRunner().invoke(app, ["propose-cuts", str(tmp_path / "s.parquet"), "--structure", "spindle", "-o", str(tmp_path / "p.parquet")])
    assert r.exit_code == 0, r.output
    table = pq.read_table(tmp_path / "p.parquet").to_pandas()
    from prune_data.synth.rules import RuleConfig, propose_cuts

    expected = propose_cuts(skel, RuleConfig.for_structure("spindle"))
    assert len(table) == len(expected) > 0 and all(s.startswith("rule:") for s in table.source)
    # radii pass through float32 in the Parquet: positions agree to well below a millimetre
    np.testing.assert_allclose(table[["x", "y", "z"]].to_numpy(), [c.position_m for c in expected], atol=1e-4)


def _cylinder_points(a, b, r0, r1, spacing_m, rng):
    """Points on the surface of a tapered cylinder from a to b, about ``spacing_m`` apart."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = np.linalg.norm(axis)
    axis /= length
    u = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    n = int(2 * np.pi * max(r0, r1) * length / spacing_m**2)
    t, phi = rng.random(n), rng.random(n) * 2 * np.pi
    r = r0 + (r1 - r0) * t
    return a + np.outer(t * length, axis) + (r * np.cos(phi))[:, None] * u + (r * np.sin(phi))[:, None] * w


def _labelled_parts(kept: list, removed: list) -> tuple[np.ndarray, np.ndarray]:
    """The parts' points stacked, kept ones first, and their labels (0 kept, 1 removed)."""
    kept, removed = np.vstack(kept), np.vstack(removed)
    return np.vstack([kept, removed]), np.r_[np.zeros(len(kept), np.uint8), np.ones(len(removed), np.uint8)]


def _shoot_resting_on_a_branch(rng, *, junction_gap_m=0.0, tip_rests=True):
    """A kept leader (r 2 cm) with a kept stub, a removed shoot from 1.5 cm outside it whose
    thin tip rests on a second kept branch 30 cm away (or ends in the air 2 cm short of it);
    optionally no points near the junction."""
    leader = _cylinder_points([0, 0, 0.5], [0, 0, 1.5], 0.02, 0.02, 0.003, rng)
    stub = _cylinder_points([0.02, 0, 1.0], [0.035, 0, 1.0], 0.005, 0.005, 0.003, rng)
    shoot = _cylinder_points([0.035, 0, 1.0], [0.30, 0, 1.0], 0.005, 0.002, 0.003, rng)
    shoot = shoot[shoot[:, 0] > 0.035 + junction_gap_m]
    x_other = 0.312 if tip_rests else 0.332
    other = _cylinder_points([x_other, -0.3, 0.7], [x_other, 0.3, 1.3], 0.01, 0.01, 0.003, rng)
    kept = np.vstack([leader, stub, other])
    pts = np.vstack([kept, shoot])
    labels = np.r_[np.zeros(len(kept), np.uint8), np.ones(len(shoot), np.uint8)]
    skel = Skeleton(np.array([[0, 0, 0.5], [0, 0, 1.0], [0.035, 0, 1.0], [0.3, 0, 1.0]]), np.array([-1, 0, 1, 2]),
                    np.array([0.02, 0.02, 0.005, 0.002]))
    return skel, pts, labels


def test_a_shoot_resting_on_another_branch_gets_one_cut_at_its_junction():
    skel, pts, labels = _shoot_resting_on_a_branch(np.random.default_rng(0))
    (cut,) = define_cuts(skel, pts, labels)
    assert abs(cut.position_m[0] - 0.035) < 0.01 and abs(cut.position_m[2] - 1.0) < 0.01, cut.position_m
    assert cut.normal[0] > 0.95
    assert 0.003 < cut.radius_m < 0.007


def test_a_junction_seen_only_from_afar_is_still_found():
    skel, pts, labels = _shoot_resting_on_a_branch(np.random.default_rng(1), junction_gap_m=0.012, tip_rests=False)
    (cut,) = define_cuts(skel, pts, labels)
    assert abs(cut.position_m[0] - 0.035) < 0.02 and cut.normal[0] > 0.95, cut.position_m


def test_a_shoot_lying_along_a_kept_branch_is_cut_at_its_base():
    """A removed shoot (r 5 mm to 2 mm) lying against a kept branch (r 1 cm) its whole length:
    every contact has removed points on both sides, but the shoot's base end, against its stub,
    is its cut."""
    rng = np.random.default_rng(2)
    leader = _cylinder_points([0, 0, 0.5], [0, 0, 1.5], 0.02, 0.02, 0.003, rng)
    branch = _cylinder_points([0.0, 0.0, 1.0], [0.5, 0.0, 1.0], 0.01, 0.01, 0.003, rng)
    stub = _cylinder_points([0.015, 0.015, 1.0], [0.035, 0.015, 1.0], 0.005, 0.005, 0.003, rng)
    shoot = _cylinder_points([0.035, 0.015, 1.0], [0.30, 0.015, 1.0], 0.005, 0.002, 0.003, rng)
    kept = np.vstack([leader, branch, stub])
    kept = kept[np.linalg.norm(kept[:, :2], axis=1) > 0.019]  # no points inside the leader
    pts, labels = _labelled_parts([kept], [shoot])
    skel = Skeleton(np.array([[0, 0, 0.5], [0, 0, 1.0], [0.5, 0, 1.0], [0.035, 0.015, 1.0], [0.3, 0.015, 1.0]]),
                    np.array([-1, 0, 1, 1, 3]), np.array([0.02, 0.02, 0.01, 0.005, 0.002]))
    (cut,) = define_cuts(skel, pts, labels)
    assert np.linalg.norm(cut.position_m - [0.035, 0.015, 1.0]) < 0.01, cut.position_m
    assert cut.normal[0] > 0.95
    assert 0.003 < cut.radius_m < 0.007


def test_a_shoot_whose_resting_tip_looks_thicker_is_cut_where_the_wood_from_the_root_enters_it():
    """A removed shoot widening from 3 mm at its stub to 6 mm at a tip pressed against a thick kept
    limb (r 3 cm), which the leader carries from 40 cm higher: both ends touch kept wood and the tip
    looks the thicker, but the tree's wood reaches the tip only through the shoot (its way round by
    the limb is longer), so the base is where the shoot leaves the tree."""
    rng = np.random.default_rng(3)
    leader = _cylinder_points([0, 0, 0.5], [0, 0, 1.5], 0.02, 0.02, 0.003, rng)
    stub = _cylinder_points([0.02, 0, 1.0], [0.035, 0, 1.0], 0.003, 0.003, 0.003, rng)
    upper = _cylinder_points([0.0, 0, 1.4], [0.33, 0, 1.4], 0.01, 0.01, 0.003, rng)
    hanging = _cylinder_points([0.33, 0, 1.4], [0.33, 0, 0.9], 0.03, 0.03, 0.003, rng)
    shoot = _cylinder_points([0.035, 0, 1.0], [0.30, 0, 1.0], 0.003, 0.006, 0.003, rng)
    kept = np.vstack([leader, stub, upper, hanging])
    pts = np.vstack([kept, shoot])
    labels = np.r_[np.zeros(len(kept), np.uint8), np.ones(len(shoot), np.uint8)]
    skel = Skeleton(np.array([[0, 0, 0.5], [0, 0, 1.0], [0.035, 0, 1.0], [0.3, 0, 1.0]]), np.array([-1, 0, 1, 2]),
                    np.array([0.02, 0.02, 0.003, 0.006]))
    (cut,) = define_cuts(skel, pts, labels)
    assert abs(cut.position_m[0] - 0.035) < 0.01 and abs(cut.position_m[2] - 1.0) < 0.01, cut.position_m
    assert cut.normal[0] > 0.95


def _leader_and_stub(rng, radius_m):
    """A kept leader (r 2 cm, z 0.5-1.5 m) without points inside it, and a kept stub (``radius_m``)
    from it along x at z = 1 m, 1.5 cm long: where a removed branch starts."""
    leader = _cylinder_points([0, 0, 0.5], [0, 0, 1.5], 0.02, 0.02, 0.003, rng)
    stub = _cylinder_points([0.02, 0, 1.0], [0.035, 0, 1.0], radius_m, radius_m, 0.003, rng)
    return leader[np.linalg.norm(leader[:, :2], axis=1) > 0.019], stub


def _limb_with_a_side_shoot(rng):
    """A removed limb (r 8 mm) from a kept stub on the leader, and a removed side shoot (r 4 mm)
    whose first 3 cm, rising from the limb 21 cm out, are labelled kept (a label gap) before it
    turns along y: the shoot's axis runs back past the gap into the air, not into the limb."""
    leader, stub = _leader_and_stub(rng, 0.008)
    limb = _cylinder_points([0.035, 0, 1.0], [0.40, 0, 1.0], 0.008, 0.006, 0.003, rng)
    gap = _cylinder_points([0.25, 0, 1.008], [0.25, 0, 1.04], 0.004, 0.004, 0.003, rng)
    shoot = _cylinder_points([0.25, 0.0, 1.04], [0.25, 0.12, 1.04], 0.004, 0.003, 0.003, rng)
    kept = np.vstack([leader, stub, gap])
    limb = limb[np.linalg.norm(limb[:, [0, 1]] - [0.25, 0.0], axis=1) > 0.004]  # nor inside the gap's wood
    pts, labels = _labelled_parts([kept], [limb, shoot])
    skel = Skeleton(np.array([[0, 0, 0.5], [0, 0, 1.0], [0.035, 0, 1.0], [0.25, 0, 1.0], [0.4, 0, 1.0], [0.25, 0, 1.04],
                              [0.25, 0.12, 1.04]]), np.array([-1, 0, 1, 2, 3, 3, 5]),
                    np.array([0.02, 0.02, 0.008, 0.007, 0.006, 0.004, 0.003]))
    return skel, pts, labels


def test_a_side_shoot_the_wood_reaches_only_along_its_removed_limb_gets_no_cut_of_its_own():
    # the shoot's end touches kept points (the gap) and nothing removed lies behind it on its axis,
    # but the tree's wood reaches it only along the limb: the limb's cut removes it (before this
    # rule the shoot had a cut of its own at the gap, 26 cm from any true cut)
    for seed in range(4):
        skel, pts, labels = _limb_with_a_side_shoot(np.random.default_rng(seed))
        (cut,) = define_cuts(skel, pts, labels)
        assert np.linalg.norm(cut.position_m - [0.035, 0, 1.0]) < 0.01, (seed, cut.position_m)
        assert cut.normal[0] > 0.95


def test_two_shoots_one_above_the_other_get_a_cut_each():
    """Two removed shoots (r 4 mm) leaving the leader 3 cm apart on one side, each from its own
    1.5 cm stub: the root's path to the upper one can pass a 1 cm voxel holding a few of the lower
    one's points among the leader's, which is no way along the lower shoot. (Counting any voxel with
    a point of another piece lost the upper cut on 2 of these 12 draws.)"""
    for seed in range(12):
        rng = np.random.default_rng(seed)
        leader = _cylinder_points([0, 0, 0.5], [0, 0, 1.5], 0.02, 0.02, 0.003, rng)
        kept, shoots, bases = [leader[np.linalg.norm(leader[:, :2], axis=1) > 0.019]], [], []
        for z in (1.0, 1.03):
            kept.append(_cylinder_points([0.019, 0, z], [0.035, 0, z], 0.004, 0.004, 0.003, rng))
            shoots.append(_cylinder_points([0.035, 0, z], [0.25, 0, z], 0.004, 0.002, 0.003, rng))
            bases.append([0.035, 0, z])
        pts, labels = _labelled_parts(kept, shoots)
        skel = Skeleton(np.array([[0, 0, 0.5], [0, 0, 1.0], bases[0], [0.25, 0, 1.0], [0, 0, 1.03], bases[1], [0.25, 0, 1.03]]),
                        np.array([-1, 0, 1, 2, 1, 4, 5]), np.array([0.02, 0.02, 0.004, 0.002, 0.02, 0.004, 0.002]))
        found = np.array([c.position_m for c in define_cuts(skel, pts, labels)])
        assert len(found) == 2, (seed, found)
        assert all(np.linalg.norm(found - b, axis=1).min() < 0.01 for b in bases), (seed, found)


@pytest.mark.parametrize("seed", range(6))
def test_a_shoot_whose_junction_the_scan_saw_from_one_side_is_cut_there_not_at_a_tip_pressed_into_the_leader(seed):
    """A removed shoot (r 6 mm) from a kept stub that bends back and presses its thinner tip (4 mm)
    into the leader 16 cm higher, where the tree's wood reaches it from outside too: both ends are
    entries. The scan saw the junction from one side only (the shoot's first centimetre missing
    below y = 0), so fewer of the base's points touch the stub than of the tip's the leader; the
    base, the thicker, is still the cut."""
    rng = np.random.default_rng(seed)
    leader = _cylinder_points([0, 0, 0.5], [0, 0, 1.5], 0.02, 0.02, 0.003, rng)
    stub = _cylinder_points([0.02, 0, 1.0], [0.035, 0, 1.0], 0.006, 0.006, 0.003, rng)
    out = _cylinder_points([0.035, 0, 1.0], [0.20, 0, 1.08], 0.006, 0.005, 0.003, rng)
    back = _cylinder_points([0.20, 0, 1.08], [0.016, 0, 1.16], 0.005, 0.004, 0.003, rng)
    out = out[~((out[:, 0] < 0.045) & (out[:, 1] < 0))]
    kept = np.vstack([leader, stub])
    kept = kept[np.linalg.norm(kept[:, :2], axis=1) > 0.019]  # no points inside the leader
    back = back[np.linalg.norm(back[:, :2], axis=1) > 0.0205]
    pts, labels = _labelled_parts([kept], [out, back])
    skel = Skeleton(np.array([[0, 0, 0.5], [0, 0, 1.0], [0.035, 0, 1.0], [0.2, 0, 1.08], [0.02, 0, 1.16]]),
                    np.array([-1, 0, 1, 2, 3]), np.array([0.02, 0.02, 0.006, 0.005, 0.004]))
    (cut,) = define_cuts(skel, pts, labels)
    assert np.linalg.norm(cut.position_m - [0.035, 0, 1.0]) < 0.01, cut.position_m


@pytest.mark.parametrize(("radius_m", "one_side"), [(0.013, False), (0.016, True)])
def test_a_thick_limb_is_cut_across_its_axis(radius_m, one_side):
    """A removed limb of 13 or 16 mm from its stub on a leader (r 4 cm), seen all round or from one
    side: the 4 cm window at its base is hardly longer than it is wide, so its principal axis leans
    (25-88 degrees on these draws before the axis came from the surface normals there)."""
    direction = np.array([0.395, 0.0, 0.1]) / np.linalg.norm([0.395, 0.0, 0.1])
    for seed in range(4):
        rng = np.random.default_rng(seed)
        leader = _cylinder_points([0, 0, 0.5], [0, 0, 1.5], 0.04, 0.04, 0.004, rng)
        stub = _cylinder_points([0.038, 0, 1.0], [0.055, 0, 1.0], radius_m, radius_m, 0.004, rng)
        limb = _cylinder_points([0.055, 0, 1.0], [0.45, 0, 1.1], radius_m, 0.6 * radius_m, 0.004, rng)
        kept = np.vstack([leader, stub])
        kept = kept[np.linalg.norm(kept[:, :2], axis=1) > 0.039]  # no points inside the leader
        if one_side:
            limb = limb[limb[:, 1] > -0.3 * radius_m]
        pts, labels = _labelled_parts([kept], [limb])
        pts = pts + rng.normal(0.0, 0.001, pts.shape)
        skel = Skeleton(np.array([[0, 0, 0.5], [0, 0, 1.0], [0.055, 0, 1.0], [0.45, 0, 1.1]]), np.array([-1, 0, 1, 2]),
                        np.array([0.04, 0.04, radius_m, 0.6 * radius_m]))
        (cut,) = define_cuts(skel, pts, labels)
        assert np.degrees(np.arccos(min(1.0, cut.normal @ direction))) < 10.0, (seed, cut.normal)
        assert np.linalg.norm(cut.position_m - [0.055, 0, 1.0]) < 0.015, (seed, cut.position_m)
        assert 0.6 * radius_m < cut.radius_m < 1.2 * radius_m, (seed, cut.radius_m)


def test_a_piece_of_a_removed_limb_where_the_limb_rests_on_kept_wood_gets_no_cut_of_its_own():
    """A removed limb (r 6 mm) from its stub on the leader, under a kept lateral (r 8 mm) 10 cm above
    it: one of its shoots rests its tip on the lateral, another (6 cm nearer the leader) was seen only
    above a gap, so its piece ends on the lateral and nowhere else. The root reaches that piece along
    the lateral, not the limb, and nothing removed lies behind it on its axis; but it touches the
    lateral within 8 cm of where the larger limb rests on it (before this rule it got a cut there)."""
    for seed in range(4):
        rng = np.random.default_rng(seed)
        leader, stub = _leader_and_stub(rng, 0.006)
        lateral = _cylinder_points([0.02, 0, 1.10], [0.40, 0, 1.10], 0.008, 0.008, 0.003, rng)
        limb = _cylinder_points([0.035, 0, 1.0], [0.40, 0, 1.0], 0.006, 0.004, 0.003, rng)
        resting = _cylinder_points([0.32, 0, 1.0], [0.32, 0, 1.092], 0.003, 0.003, 0.003, rng)
        parted = _cylinder_points([0.26, 0, 1.0], [0.26, 0, 1.092], 0.003, 0.003, 0.003, rng)
        kept = np.vstack([leader, stub, lateral])
        limb = limb[~((np.abs(limb[:, 0] - 0.32) < 0.003) & (limb[:, 2] > 1.0))]  # nor where the shoot leaves it
        pts, labels = _labelled_parts([kept], [limb, resting[resting[:, 2] > 1.006], parted[parted[:, 2] > 1.04]])
        skel = Skeleton(np.array([[0, 0, 0.5], [0, 0, 1.0], [0.035, 0, 1.0], [0.4, 0, 1.0], [0, 0, 1.1], [0.4, 0, 1.1]]),
                        np.array([-1, 0, 1, 2, 1, 4]), np.array([0.02, 0.02, 0.006, 0.004, 0.008, 0.008]))
        (cut,) = define_cuts(skel, pts, labels)
        assert np.linalg.norm(cut.position_m - [0.035, 0, 1.0]) < 0.01, (seed, cut.position_m)


def _ring_cylinder(a, b, radius_m, spacing_m):
    """Points on a cylinder from a to b in rings ``spacing_m`` apart, about ``spacing_m`` apart
    round each ring: a scan's regular spacing, so that links of so many spacings are exact."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = (b - a) / np.linalg.norm(b - a)
    u = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    t = np.arange(0.5, np.linalg.norm(b - a) / spacing_m) * spacing_m
    around = max(round(2 * np.pi * radius_m / spacing_m), 3)
    phi = np.arange(around) * 2 * np.pi / around
    t, phi = np.repeat(t, len(phi)), np.tile(phi, len(t))
    return a + np.outer(t, axis) + (radius_m * np.cos(phi))[:, None] * u + (radius_m * np.sin(phi))[:, None] * w


@pytest.mark.parametrize("seed", range(4))
def test_two_removed_shoots_that_cross_each_other_get_a_cut_each(seed):
    """Two removed shoots (r 5 mm) from their stubs on the leader, 2.2 cm apart in height and a
    quarter turn apart round it: the upper one crosses over the lower one 15 cm out, their surfaces
    1.25 cm apart there. Scanned at a spacing of about 3.3 mm, that is within the pieces' link of 4
    spacings, so the two shoots make one piece, which has one cut; linked within the contact
    distance of 3 spacings they part, and each is a removed branch with its own cut (before the
    second-branch rule: one cut, at one of the two junctions)."""
    rng = np.random.default_rng(seed)
    z_low, z_high = 1.0, 1.0 + 0.01 + 0.0125
    base_low, base_high = np.array([0.035, 0.0, z_low]), np.array([0.0, 0.035, z_high])
    over = np.array([0.15, -0.035, 0.0]) / np.linalg.norm([0.15, -0.035, 0.0])  # passes over (0.15, 0, z_high)
    kept = [_ring_cylinder([0, 0, 0.8], [0, 0, 1.2], 0.02, 0.004),
            _ring_cylinder([0.02, 0, z_low], base_low, 0.005, 0.004), _ring_cylinder([0, 0.02, z_high], base_high, 0.005, 0.004)]
    shoots = [_ring_cylinder(base_low, [0.30, 0, z_low], 0.005, 0.004), _ring_cylinder(base_high, base_high + 0.3 * over, 0.005, 0.004)]
    pts, labels = _labelled_parts(kept, shoots)
    pts += rng.normal(0.0, 0.0005, pts.shape)
    skel = Skeleton(np.array([[0, 0, 0.8], [0, 0, z_low], base_low, [0.3, 0, z_low], [0, 0, z_high], base_high,
                              base_high + 0.3 * over]), np.array([-1, 0, 1, 2, 1, 4, 5]),
                    np.array([0.02, 0.02, 0.005, 0.005, 0.02, 0.005, 0.005]))
    found = np.array([c.position_m for c in define_cuts(skel, pts, labels)])
    assert len(found) == 2, found
    assert all(np.linalg.norm(found - base, axis=1).min() < 0.01 for base in (base_low, base_high)), found
