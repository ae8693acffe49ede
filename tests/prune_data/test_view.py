import numpy as np
from typer.testing import CliRunner

from prune_data.cli import app
from prune_data.dataset_io import build_dataset
from prune_data.io import read_cloud
from prune_data.label import LabelConfig
from prune_data.synth.pairs import make_pair, write_pair

runner = CliRunner()


def _entities(rrd) -> dict[str, dict[str, list]]:
    """Entity path -> {component column: its first row}, read back from the file."""
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(str(rrd)).stream():
        batch = chunk.to_record_batch()
        out.setdefault(str(chunk.entity_path), {}).update(
            {n: batch.column(n).to_pylist()[0] for n in batch.schema.names if ":" in n})
    return out


def test_view_of_a_labelled_cloud_shows_labels_distance_after_skeleton_and_cuts(tmp_path):
    write_pair(make_pair(2, density_per_m2=12000.0), tmp_path / "t")
    before, after = tmp_path / "t" / "before.laz", tmp_path / "t" / "after.laz"
    assert runner.invoke(app, ["label", str(before), str(after)]).exit_code == 0
    labelled = tmp_path / "t" / "before.labels.laz"
    rrd = tmp_path / "tree.rrd"
    r = runner.invoke(app, ["view", str(labelled), "--save", str(rrd)])
    assert r.exit_code == 0, r.output
    e = _entities(rrd)
    labels = np.asarray(read_cloud(labelled).las.prune_label)
    for name, value in (("removed", 1), ("kept", 0), ("not_tree", 255)):
        assert len(e[f"/labels/{name}"]["Points3D:positions"]) == int((labels == value).sum()) > 0
    assert len(e["/change/distance"]["Points3D:positions"]) == int((labels != 255).sum())
    assert len(set(e["/change/distance"]["Points3D:colors"])) > 10  # a colour map, not one colour
    n_after = read_cloud(after).n_points
    assert len(e["/after"]["Points3D:positions"]) == n_after
    # the after scan is aligned: its points lie on the before scan's
    from scipy.spatial import cKDTree

    d, _ = cKDTree(read_cloud(labelled).points_local).query(np.asarray(e["/after"]["Points3D:positions"]), k=1)
    assert np.median(d) < 0.01
    assert len(e["/skeleton"]["LineStrips3D:strips"]) > 10 and max(e["/skeleton"]["LineStrips3D:radii"]) > 0.005
    assert len(e["/cuts"]["Arrows3D:vectors"]) >= 1
    assert "prune-data view" in e["/meta"]["TextDocument:text"][0]
    # a second save is refused without --overwrite, replaces its own recording with it
    r = runner.invoke(app, ["view", str(labelled), "--save", str(rrd)])
    assert r.exit_code == 1 and "--overwrite" in r.output
    assert runner.invoke(app, ["view", str(labelled), "--save", str(rrd), "--overwrite"]).exit_code == 0
    # a recording this command did not write is never replaced
    import rerun as rr

    other = tmp_path / "other.rrd"
    rec = rr.RecordingStream("someone-else")
    rec.save(str(other))
    rec.log("points", rr.Points3D([[0, 0, 0]]))
    rec.flush()
    rec.disconnect()
    r = runner.invoke(app, ["view", str(labelled), "--save", str(other), "--overwrite"])
    assert r.exit_code == 1 and "not a view recording this toolchain wrote" in " ".join(r.output.split())
    # a cloud without labels, a missing display, --tree with a cloud: one line each
    r = runner.invoke(app, ["view", str(before), "--save", str(tmp_path / "x.rrd")])
    assert r.exit_code == 1 and "has no prune_label dimension" in r.output and not (tmp_path / "x.rrd").exists()
    r = runner.invoke(app, ["view", str(labelled)], env={"DISPLAY": "", "WAYLAND_DISPLAY": ""})
    assert r.exit_code == 1 and "--serve-web --bind 127.0.0.1" in " ".join(r.output.split())
    r = runner.invoke(app, ["view", str(labelled), "--tree", "t", "--save", str(tmp_path / "x.rrd")])
    assert r.exit_code == 1 and "drop --tree" in r.output
    assert "Traceback" not in r.output


def test_view_of_a_dataset_tree(tmp_path):
    src = tmp_path / "src"
    write_pair(make_pair(1, density_per_m2=12000.0), src / "tree1")
    ds = tmp_path / "trees.lance"
    build_dataset(src, ds, LabelConfig())
    rrd = tmp_path / "t1.rrd"
    r = runner.invoke(app, ["view", f"{ds}@1", "--tree", "tree1", "--save", str(rrd)])
    assert r.exit_code == 0, r.output
    e = _entities(rrd)
    from prune_data.dataset import read_tree

    row = read_tree(ds, "tree1")
    assert len(e["/labels/removed"]["Points3D:positions"]) == int((row["before_label"] == 1).sum())
    assert len(e["/after"]["Points3D:positions"]) == len(row["after_xyz"])
    assert len(e["/cuts"]["Arrows3D:vectors"]) == len(row["cuts"])
    assert len(e["/skeleton"]["LineStrips3D:strips"]) == int((row["skeleton_parent"] >= 0).sum())
    r = runner.invoke(app, ["view", str(ds), "--save", str(tmp_path / "x.rrd")])
    assert r.exit_code == 1 and "needs --tree ID" in r.output
    r = runner.invoke(app, ["view", str(ds), "--tree", "nope", "--save", str(tmp_path / "x.rrd")])
    assert r.exit_code == 1 and "no tree 'nope'" in r.output and not (tmp_path / "x.rrd").exists()
