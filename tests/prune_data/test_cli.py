import json

import laspy
import numpy as np
import pytest
from typer.testing import CliRunner

from prune_data.cli import app

runner = CliRunner()


def test_make_example_then_label(tmp_path):
    r = runner.invoke(app, ["make-example", str(tmp_path / "ex"), "--density", "15000"])
    assert r.exit_code == 0, r.output
    before, after = tmp_path / "ex" / "before.laz", tmp_path / "ex" / "after.laz"
    r = runner.invoke(app, ["label", str(before), str(after)])
    assert r.exit_code == 0, r.output
    assert "removed (1)" in r.output and "registration" in r.output
    out = tmp_path / "ex" / "before.labels.laz"
    assert set(np.unique(laspy.read(out).prune_label)) <= {0, 1, 255}
    # a second run refuses to overwrite, with one line and exit 1
    r = runner.invoke(app, ["label", str(before), str(after)])
    assert r.exit_code == 1
    assert "output exists" in r.output and "--overwrite" in r.output


def test_label_options_and_config_reuse(tmp_path):
    runner.invoke(app, ["make-example", str(tmp_path), "--density", "15000", "--seed", "3", "--format", "ply"])
    out = tmp_path / "r.laz"
    r = runner.invoke(app, ["label", str(tmp_path / "before.ply"), str(tmp_path / "after.ply"), "-o", str(out),
                            "--method", "radius", "--radius", "0.04", "--seed", "2", "--no-rays", "--json"])
    assert r.exit_code == 0, r.output
    side = json.loads(r.output)
    assert side["config"]["change"]["method"] == "radius" and side["config"]["change"]["radius_m"] == 0.04
    assert side["config"]["change"]["rays"] is False and side["change"]["after_scan_positions"] == 0
    assert side["config"]["seed"] == 2
    # the sidecar is a config: the same run again, with one option changed
    r = runner.invoke(app, ["label", str(tmp_path / "before.ply"), str(tmp_path / "after.ply"), "-o", str(tmp_path / "r2.laz"),
                            "--config", str(tmp_path / "r.laz.json"), "--method", "region", "--json"])
    assert r.exit_code == 0, r.output
    side2 = json.loads(r.output)
    assert side2["config"]["change"]["method"] == "region" and side2["config"]["change"]["radius_m"] == 0.04


def test_invalid_choice_lists_the_valid_ones(tmp_path):
    r = runner.invoke(app, ["label", "a.laz", "b.laz", "--method", "magic"])
    assert r.exit_code == 1  # a usage error is bad input: one line, exit 1
    assert "region" in r.output and "radius" in r.output


def test_a_bad_scanners_sidecar_is_one_line(tmp_path):
    runner.invoke(app, ["make-example", str(tmp_path), "--density", "15000", "--seed", "3"])
    (tmp_path / "after.scanners.json").write_text("{not json")
    r = runner.invoke(app, ["label", str(tmp_path / "before.laz"), str(tmp_path / "after.laz")])
    _one_red_line(r, "after.scanners.json", "not a scanners sidecar")


def test_the_summary_says_why_a_sidecar_gave_no_rays(tmp_path):
    from prune_data.io import write_scanners

    runner.invoke(app, ["make-example", str(tmp_path), "--density", "15000", "--seed", "3"])
    r = runner.invoke(app, ["label", str(tmp_path / "before.laz"), str(tmp_path / "after.laz")])
    assert r.exit_code == 0, r.output
    assert "none in the file" in r.output
    # positions, but points that name none of them (point_source_id 0): labelled without the rays,
    # and the summary says which file lacks what
    write_scanners(tmp_path / "after.scanners.json", np.array([[0.0, -2.0, 1.5]]))
    r = runner.invoke(app, ["label", str(tmp_path / "before.laz"), str(tmp_path / "after.laz"), "--overwrite"])
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    assert "after.scanners.json is there" in text and "point_source_id" in text
    r = runner.invoke(app, ["label", str(tmp_path / "before.laz"), str(tmp_path / "after.laz"), "--overwrite", "--no-rays"])
    assert r.exit_code == 0 and "not used" in r.output


def _one_red_line(result, *needles):
    assert result.exit_code == 1, result.output
    lines = [ln for ln in result.output.strip().splitlines() if ln.strip()]
    text = " ".join(lines)
    assert text.startswith("error:"), result.output
    for n in needles:
        assert n in text, (n, result.output)


@pytest.mark.parametrize(
    "name,data,needle",
    [
        ("empty.laz", b"", "empty"),
        ("trunc.laz", None, "truncated"),
        ("nan.xyz", b"0 0 0\nnan 1 1\n", "NaN"),
        ("x.obj", b"v 0 0 0\n", "unknown extension"),
        ("missing.laz", "skip", "no such file"),
    ],
)
def test_bad_before_file(tmp_path, name, data, needle):
    runner.invoke(app, ["make-example", str(tmp_path), "--density", "15000"])
    bad = tmp_path / name
    if data is None:
        raw = (tmp_path / "before.laz").read_bytes()
        bad.write_bytes(raw[: len(raw) // 3])
    elif data != "skip":
        bad.write_bytes(data)
    r = runner.invoke(app, ["label", str(bad), str(tmp_path / "after.laz"), "-o", str(tmp_path / "o.laz")])
    _one_red_line(r, name, needle)
    assert not (tmp_path / "o.laz").exists()


def test_bad_transform_and_crop(tmp_path):
    runner.invoke(app, ["make-example", str(tmp_path), "--density", "15000"])
    (tmp_path / "T.json").write_text(json.dumps(np.diag([1.0, 2.0, 1.0, 1.0]).tolist()))
    args = ["label", str(tmp_path / "before.laz"), str(tmp_path / "after.laz"), "-o", str(tmp_path / "o.laz")]
    _one_red_line(runner.invoke(app, [*args, "--transform", str(tmp_path / "T.json")]), "T.json", "orthonormal")
    _one_red_line(runner.invoke(app, [*args, "--crop", "1,2,3"]), "--crop")
    assert not (tmp_path / "o.laz").exists()


def test_non_overlapping_cli(tmp_path):
    runner.invoke(app, ["make-example", str(tmp_path / "a"), "--density", "15000"])
    from prune_data.io import read_cloud, write_points

    write_points(tmp_path / "far.laz", read_cloud(tmp_path / "a" / "after.laz").points_world + [0, 30.0, 0])
    r = runner.invoke(app, ["label", str(tmp_path / "a" / "before.laz"), str(tmp_path / "far.laz")])
    _one_red_line(r, "do not overlap")


def test_make_example_refuses_existing_files(tmp_path):
    assert runner.invoke(app, ["make-example", str(tmp_path), "--density", "15000"]).exit_code == 0
    r = runner.invoke(app, ["make-example", str(tmp_path), "--density", "15000"])
    _one_red_line(r, "output exists")
    _one_red_line(runner.invoke(app, ["make-example", str(tmp_path / "n"), "--density", "-1"]), "--density")


def test_help_shows_examples():
    r = runner.invoke(app, ["label", "--help"])
    assert r.exit_code == 0 and "prune-data label before.laz after.laz" in r.output


def test_a_message_with_a_long_path_is_one_line(tmp_path):
    """Rich wraps at the terminal's width (80 columns without one): a message naming a long path
    broke onto a second line, and a caller reading the line lost the rest of it."""
    from prune_data.synth.tree import VARIETIES, make_tree
    from prune_data.treegraph import write_skeleton_parquet

    deep = tmp_path / ("a_folder_with_a_long_name_" * 4)
    deep.mkdir()
    write_skeleton_parquet(make_tree(np.random.default_rng(2), "spindle", VARIETIES["elshof"]), deep / "s.parquet")
    out = deep / "proposed_cuts.parquet"
    r = runner.invoke(app, ["propose-cuts", str(deep / "s.parquet"), "--structure", "spindle", "-o", str(out)], env={"COLUMNS": "80"})
    assert r.exit_code == 0, r.output
    (line,) = [l for l in r.output.splitlines() if "cuts proposed" in l]
    assert line.endswith(f"written to {out}")
