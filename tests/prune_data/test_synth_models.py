"""The simulator on real tree geometry: trees read from cylinder models (``synth --models``)."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from prune_data.cli import app
from prune_data.dataset_io import read_model
from prune_data.errors import InputError
from prune_data.synth.models import kinds_by_order, posed_model, prune_model
from prune_data.synth.orchard import SynthConfig, layout, synthesize, trees_of
from prune_data.synth.rules import Rule, RuleConfig, propose_cuts
from prune_data.synth.sensors import TLSConfig
from prune_data.treegraph import read_skeleton_parquet
from tests.prune_data.model_data import model_cylinders, write_model


@pytest.fixture(scope="module")
def model_orchard(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("models")
    a = write_model(tmp / "tree_a.txt")
    rows = model_cylinders()
    rows[:, :3] *= 1.2
    rows[:, 3:6] *= 1.2
    b = write_model(tmp / "tree_b.txt", rows)
    config = SynthConfig(models=(str(a), str(b)), variants=2, workers=1, scan_positions=2,
                         tls=TLSConfig(angular_step_deg=0.25), max_cuts=4)
    return config, synthesize(config, tmp / "orchard"), tmp / "orchard"


def test_posed_model_keeps_the_wood_and_names_kinds(tmp_path):
    skel = read_model(write_model(tmp_path / "m.txt"))
    posed = posed_model(skel, yaw_deg=40.0, tilt_deg=3.0, tilt_azimuth_deg=10.0)
    np.testing.assert_allclose(posed.xyz_m[0], 0.0, atol=1e-12)
    assert posed.subtree_length_m[0] == pytest.approx(skel.subtree_length_m[0])
    # the stem tilts by the tilt, no more
    top = posed.xyz_m[np.argmax(posed.xyz_m[:, 2])]
    assert np.degrees(np.arccos(top[2] / np.linalg.norm(top))) == pytest.approx(3.0, abs=0.5)
    kinds = kinds_by_order(posed)
    assert set(kinds.tolist()) == {0, 1, 2}


def test_pruning_a_model_takes_rules_and_random_subtrees_never_nested(tmp_path):
    skel = posed_model(read_model(write_model(tmp_path / "m.txt")), yaw_deg=0.0, tilt_deg=0.0, tilt_azimuth_deg=0.0)
    for seed in range(5):
        cuts = prune_model(skel, np.random.default_rng(seed), max_cuts=6, random_cuts=2)
        assert len(cuts) <= 6
        assert sum(c.rule is Rule.RANDOM for c in cuts) <= 2
        assert {Rule.WATER_SPROUT, Rule.RANDOM} <= {c.rule for c in cuts}
        subtrees = [set(skel.subtree(c.vertex).tolist()) for c in cuts]
        for i, si in enumerate(subtrees):
            for j, sj in enumerate(subtrees):
                assert i == j or not (si & sj), "two cuts on one subtree"
        # nothing thicker than a hand pruner's reach, no scaffold
        assert all(c.radius_m <= 0.015 for c in cuts)


def test_model_orchard_layout_gives_every_model_in_every_row(model_orchard):
    config, manifest, _ = model_orchard
    assert config.trees == 4 and len(manifest["trees"]) == 4
    rows = layout(config)
    assert [len(r) for r in rows] == [4, 4]  # two trees and a virtual neighbour at each end
    trees = trees_of(rows)
    assert sorted(s.variety for s in trees) == ["tree_a", "tree_a", "tree_b", "tree_b"]
    assert len({s.tree_id for s in trees}) == 4
    for row in rows:
        x = [s.x_m for s in row]
        assert x == sorted(x) and min(np.diff(x)) > 0.5


def test_model_orchard_truth_matches_the_model(model_orchard):
    _, manifest, folder = model_orchard
    for meta in manifest["trees"]:
        tree = folder / meta["tree_id"]
        assert meta["structure"] == "model" and meta["source"] == "synthetic from model"
        assert len(meta["model"]["sha256"]) == 64
        truth = pq.read_table(tree / "truth" / "before_points.parquet").to_pandas()
        on_tree = truth.part == 0
        assert (truth.label[on_tree] == 1).sum() > 20 and (truth.label[on_tree] == 0).sum() > 200
        assert (truth.part == 5).any(), "the neighbours' wood is in the scan"
        skel = read_skeleton_parquet(tree / "truth" / "skeleton.parquet")
        model = read_model(tree.parent.parent / f"{meta['variety']}.txt")
        assert skel.subtree_length_m[0] == pytest.approx(model.subtree_length_m[0], rel=1e-6)
        cuts = pq.read_table(tree / "truth" / "cuts.parquet").to_pandas()
        assert len(cuts) == meta["cuts"] >= 1 and list(cuts.rule) == meta["cut_rules"]
        removed = pq.read_table(tree / "truth" / "skeleton.parquet").column("removed").to_numpy()
        assert removed.any() and not removed.all()


def test_model_orchard_repeats(model_orchard, tmp_path):
    config, manifest, folder = model_orchard
    again = synthesize(config, tmp_path / "again")
    first = manifest["trees"][0]["tree_id"]
    assert (folder / first / "before.laz").read_bytes() == (tmp_path / "again" / first / "before.laz").read_bytes()
    assert [t["cut_rules"] for t in again["trees"]] == [t["cut_rules"] for t in manifest["trees"]]


def test_synth_cli_reads_a_folder_of_models_and_refuses_bad_ones(tmp_path):
    models = tmp_path / "models"
    models.mkdir()
    write_model(models / "one.txt")
    (models / "LICENSE").write_text("not a model")
    runner = CliRunner()
    res = runner.invoke(app, ["synth", "--models", str(models), "--variants", "1", "--workers", "1", "--out",
                              str(tmp_path / "o"), "--angular-step", "0.4"])
    assert res.exit_code == 0, res.output
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert [t["variety"] for t in manifest["trees"]] == ["one"]
    bad = models / "two.txt"
    rows = model_cylinders()
    rows[2, 6] = np.nan
    write_model(bad, rows)
    res = runner.invoke(app, ["synth", "--models", str(models), "--out", str(tmp_path / "o2")])
    assert res.exit_code == 1
    assert "two.txt" in res.output and "NaN" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o2").exists()
    res = runner.invoke(app, ["synth", "--models", str(tmp_path / "nothing"), "--out", str(tmp_path / "o3")])
    assert res.exit_code == 1 and "no such file or folder" in res.output


def test_model_readers_refuse_what_is_not_one_tree(tmp_path):
    rows = model_cylinders()
    far = rows.copy()
    far[-1, :3] += [3.0, 0.0, 0.0]  # a shoot floating 3 m away
    with pytest.raises(InputError, match="not one connected tree"):
        read_model(write_model(tmp_path / "far.txt", far))
    zero = rows.copy()
    zero[4, 6] = 0.0
    with pytest.raises(InputError, match="radius of zero"):
        read_model(write_model(tmp_path / "zero.txt", zero))
    csv = tmp_path / "two_roots.csv"
    csv.write_text("radius,length,start_x,start_y,start_z,axis_x,axis_y,axis_z,parent\n0.03,0.5,0,0,0,0,0,1,0\n"
                   "0.02,0.5,2,0,0,0,0,1,0\n")
    with pytest.raises(InputError, match="2 cylinders have no parent"):
        read_model(csv)
    (tmp_path / "tree.obj").write_text("v 0 0 0\n")
    with pytest.raises(InputError, match="suffix must be one of"):
        read_model(tmp_path / "tree.obj")


def test_model_root_is_the_stem_not_a_twig_hanging_below_it(tmp_path):
    rows = model_cylinders()
    # a twig from the first lateral droops 2 cm below the stem's base, its second piece starting
    # lower than any other cylinder
    droop = np.array([[0.35, 0.0, 0.55, 0.0, 0.0, -0.57, 0.005], [0.35, 0.0, -0.02, 0.1, 0.0, -0.01, 0.005]])
    skel = read_model(write_model(tmp_path / "droop.txt", np.vstack([rows, droop])))
    np.testing.assert_allclose(skel.xyz_m[0], [0.0, 0.0, 0.0], atol=1e-9)
    assert skel.radius_m[0] == pytest.approx(0.03)


def test_model_commands_name_a_model_that_is_not_one_tree(tmp_path):
    rows = model_cylinders()
    rows[-1, :3] += [3.0, 0.0, 0.0]
    far = write_model(tmp_path / "far.txt", rows)
    runner = CliRunner()
    for args in (["propose-cuts", str(far), "--structure", "spindle", "-o", str(tmp_path / "c.parquet")],
                 ["synth", "--models", str(far), "--out", str(tmp_path / "o")]):
        res = runner.invoke(app, args)
        assert res.exit_code == 1, res.output
        assert "far.txt" in res.output and "not one connected tree" in res.output and "Traceback" not in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["far.txt"]


def test_propose_cuts_for_a_model_uses_the_young_wood_rules(tmp_path):
    model = write_model(tmp_path / "m.txt")
    runner = CliRunner()
    out = tmp_path / "c.parquet"
    res = runner.invoke(app, ["propose-cuts", str(model), "--structure", "model", "-o", str(out)])
    assert res.exit_code == 0, res.output
    rules = set(pq.read_table(out).column("source").to_pylist())
    assert rules and rules <= {"rule:water_sprout", "rule:crowded", "rule:inward", "rule:crossing"}
    res = runner.invoke(app, ["propose-cuts", str(model), "--structure", "vase", "-o", str(tmp_path / "d.parquet")])
    assert res.exit_code == 1 and "2d, spindle, model" in res.output


def test_a_tof_frame_of_a_wide_model_is_taken_from_outside_its_crown(tmp_path):
    rows = model_cylinders()
    rows[:, [0, 1, 3, 4]] *= 4.0  # laterals 3 m long: the crown reaches past the procedural camera distance
    model = write_model(tmp_path / "wide.txt", rows)
    manifest = synthesize(SynthConfig(models=(str(model),), variants=1, workers=1, sensor="tof", max_cuts=2), tmp_path / "o")
    meta = manifest["trees"][0]
    tree = tmp_path / "o" / meta["tree_id"]
    skel = read_skeleton_parquet(tree / "truth" / "skeleton.parquet")
    cam = np.asarray(json.loads((tree / "before_T_world_camera.json").read_text())["matrix"])[:3, 3]
    assert cam[1] < skel.xyz_m[:, 1].min() - 1.0


def test_no_rule_cuts_a_shoot_that_ends_inside_its_collar(tmp_path):
    rows = model_cylinders()
    lateral = rows[3]  # the first lateral's first piece: start, axis (0.4 m), radius
    back = -lateral[3:5] / np.linalg.norm(lateral[3:5])
    # a 1.5 cm shoot halfway along it, growing back towards the stem: inward, but it ends within
    # the lateral's radius plus the collar, so a cut outside its collar would remove no wood
    short = [*(lateral[:3] + 0.5 * lateral[3:6]), *(0.015 * back), 0.0, 0.005]
    skel = posed_model(read_model(write_model(tmp_path / "m.txt", np.vstack([rows, short]))),
                       yaw_deg=0.0, tilt_deg=0.0, tilt_azimuth_deg=0.0)
    branches = skel.branches()
    tips = np.array([skel.xyz_m[b.vertices[-1]] for b in branches])
    short_branch = int(np.argmin(np.linalg.norm(tips - (np.array(short[:3]) + np.array(short[3:6])), axis=1)))
    cuts = propose_cuts(skel, RuleConfig.for_structure("model", max_cuts=10**6))
    assert cuts
    assert short_branch not in [c.branch for c in cuts]
    for c in cuts:  # every cut has wood beyond it on its branch
        assert np.linalg.norm(c.position_m - tips[c.branch]) > 1e-3, c
    for seed in range(5):
        for c in prune_model(skel, np.random.default_rng(seed), max_cuts=20, random_cuts=3):
            assert c.branch != short_branch and np.linalg.norm(c.position_m - tips[c.branch]) > 1e-3, c
