"""The fault suite of ``prune-data``: every command refuses bad, aliasing and adversarial input
with one line and exit 1, leaves no file behind and changes no input or unrelated file."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import laspy
import numpy as np
import pytest
import typer

from prune_data.cli import app
from prune_data.cli_console import OneLineErrors
from prune_data.dataset import open_dataset, summary, verify
from prune_data.dataset_io import build_dataset
from prune_data.io import write_points
from prune_data.label import LabelConfig
from prune_data.synth.pairs import make_pair, write_pair
from tests.faults import invoke, refused, snapshot

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A pair, a labelled cloud and a two-version dataset with a tag, made once; tests copy what they change."""
    root = tmp_path_factory.mktemp("faults")
    pair = write_pair(make_pair(1, density_per_m2=12000.0), root / "src" / "t1")
    write_pair(make_pair(2, density_per_m2=12000.0), root / "src" / "t2")
    assert invoke(app, ["label", pair["before"], pair["after"], "-o", root / "lab.laz"]).exit_code == 0
    build_dataset(root / "src", root / "ds.lance", LabelConfig())
    assert invoke(app, ["dataset", "tag", root / "ds.lance", "v1.0"]).exit_code == 0
    return root


@pytest.fixture
def w(world, tmp_path):
    """A private copy of the shared world."""
    shutil.copytree(world, tmp_path / "w")
    return tmp_path / "w"


def _pair(w):
    return w / "src" / "t1" / "before.laz", w / "src" / "t1" / "after.laz"


# --- outputs that alias an input, the working folder or a parent ---------------------------------

def test_export_onto_its_own_dataset_is_refused(w):
    before = snapshot(w)
    refused(invoke(app, ["dataset", "export", f"{w}/ds.lance@1", "--out", w / "ds.lance", "--overwrite"]), "is an input")
    refused(invoke(app, ["dataset", "export", f"{w}/ds.lance@1", "--out", w / "ds.lance" / "data", "--overwrite"]),
            "inside the input folder")
    refused(invoke(app, ["dataset", "export", f"{w}/ds.lance", "--out", w, "--overwrite"]), "holds the input")
    assert snapshot(w) == before
    assert verify(w / "ds.lance")[1] == [] and open_dataset(f"{w}/ds.lance@v1.0").version == 1


def test_export_to_the_working_folder_or_a_parent_is_refused(w, monkeypatch):
    sub = w / "sub"
    sub.mkdir()
    (w / "unrelated.txt").write_text("keep")
    before = snapshot(w)
    monkeypatch.chdir(sub)
    for out in ("..", ".", str(w.parent)):
        refused(invoke(app, ["dataset", "export", f"{w}/ds.lance@1", "--out", out, "--overwrite"]), "working folder")
    assert snapshot(w) == before


def test_export_overwrite_replaces_only_an_earlier_export(w):
    user = w / "mine"
    user.mkdir()
    (user / "thesis.tex").write_text("keep")
    before = snapshot(w)
    refused(invoke(app, ["dataset", "export", f"{w}/ds.lance", "--out", user, "--overwrite"]), "not made by this toolchain")
    assert snapshot(w) == before
    assert invoke(app, ["dataset", "export", f"{w}/ds.lance@1", "--out", w / "exp"]).exit_code == 0
    assert invoke(app, ["dataset", "export", f"{w}/ds.lance", "--out", w / "exp", "--overwrite"]).exit_code == 0
    (w / "exp" / "notes.md").write_text("mine")
    refused(invoke(app, ["dataset", "export", f"{w}/ds.lance", "--out", w / "exp", "--overwrite"]), "notes.md")
    assert (w / "exp" / "notes.md").read_text() == "mine"


def test_synth_refuses_the_working_folder_a_foreign_folder_and_a_file(w, monkeypatch):
    (w / "f.txt").write_text("x")
    before = snapshot(w)
    monkeypatch.chdir(w)
    refused(invoke(app, ["synth", "--out", ".", "--overwrite", "--trees", "1"]), "working folder")
    refused(invoke(app, ["synth", "--out", "src", "--overwrite", "--trees", "1"]), "not made by this toolchain")
    refused(invoke(app, ["synth", "--out", "f.txt", "--trees", "1"]), "not a folder")
    refused(invoke(app, ["make-example", "src", "--overwrite"]), "not made by this toolchain")
    assert snapshot(w) == before


def test_label_never_writes_onto_an_input(w):
    b, a = _pair(w)
    cfg = w / "c.laz.json"
    cfg.write_text(json.dumps({"seed": 3}))
    before = snapshot(w)
    refused(invoke(app, ["label", b, a, "-o", a, "--overwrite"]), "is an input")
    refused(invoke(app, ["label", b, a, "-o", b, "--overwrite"]), "is an input")
    # the sidecar of -o c.laz would be c.laz.json, the config given
    refused(invoke(app, ["label", b, a, "-o", w / "c.laz", "--config", cfg, "--overwrite"]), "is an input")
    assert snapshot(w) == before


def test_label_output_has_a_cloud_extension_and_replaces_only_a_labelled_cloud(w):
    b, a = _pair(w)
    (w / "notes.laz").write_bytes(b"my own file")
    before = snapshot(w)
    refused(invoke(app, ["label", b, a, "-o", w / "out.ply"]), "written as .laz or .las")
    refused(invoke(app, ["label", b, a, "-o", w / "notes.laz", "--overwrite"]), "not a labelled cloud")
    refused(invoke(app, ["label", b, a, "-o", w / "src"]), "written as .laz or .las")
    assert snapshot(w) == before
    assert invoke(app, ["label", b, a, "-o", w / "lab.laz", "--overwrite"]).exit_code == 0


def test_model_cuts_and_propose_cuts_never_write_onto_an_input(w):
    lab = w / "lab.laz"
    las = laspy.read(lab)
    write_points(w / "tree.ply", np.column_stack([las.x, las.y, las.z]))
    before = snapshot(w)
    # STEM.ply of -o tree is the input cloud itself
    refused(invoke(app, ["model", w / "tree.ply", "-o", w / "tree", "--overwrite"]), "tree.ply", "is an input")
    refused(invoke(app, ["model", lab, "-o", w / "m", "--mesh", w / "m.ply"]), "the skeleton PLY's own path")
    refused(invoke(app, ["model", lab, "-o", w / "m", "--mesh", w / "m.stl"]), "written as .ply or .obj")
    refused(invoke(app, ["cuts", lab, "-o", lab, "--overwrite"]), "written as .parquet")
    refused(invoke(app, ["propose-cuts", lab, "--structure", "2d", "-o", w / "x.txt"]), "written as .parquet")
    assert snapshot(w) == before


# --- validation at the door ---------------------------------------------------------------------

@pytest.mark.parametrize("config,needle", [
    ({"force": "false"}, "force: Input should be a valid boolean"),
    ({"seed": 1.5}, "seed: Input should be a valid integer"),
    ({"change": {"radius_m": "0.05"}}, "change.radius_m: Input should be a valid number"),
    ({"change": {"radius_m": -1}}, "radius_m must be positive"),
    ({"segment": {"ground": "magic"}}, "'ransac', 'height' or 'none'"),
    ({"register": {"min_fitness": 1e9}}, "min_fitness must lie in [0, 1]"),
    ({"colour": "red"}, "unknown key(s) colour"),
    ({"segment": {"cluster_eps": 1}}, "unknown key(s) segment.cluster_eps"),
    ([1, 2, 3], "must be an object"),
])
def test_config_files_are_typed_and_ranged(w, config, needle):
    b, a = _pair(w)
    (w / "c.json").write_text(json.dumps(config))
    before = snapshot(w)
    refused(invoke(app, ["label", b, a, "-o", w / "o.laz", "--config", w / "c.json"]), "c.json", needle)
    refused(invoke(app, ["dataset", "build", w / "src", "--out", w / "n.lance", "--config", w / "c.json"]), needle)
    assert snapshot(w) == before


def test_a_nan_in_a_config_and_options_out_of_range_are_refused(w):
    b, a = _pair(w)
    (w / "c.json").write_text('{"change": {"radius_m": NaN}}')
    refused(invoke(app, ["label", b, a, "-o", w / "o.laz", "--config", w / "c.json"]), "finite number")
    refused(invoke(app, ["label", b, a, "-o", w / "o.laz", "--radius", "-0.1"]), "radius_m must be positive")
    refused(invoke(app, ["label", b, a, "-o", w / "o.laz", "--radius", "abc"]), "--radius", "valid number")
    refused(invoke(app, ["label", b, a, "-o", w / "o.laz", "--method", "magic"]), "region", "radius")
    refused(invoke(app, ["synth", "--out", w / "s", "--trees", "0"]), "--trees")
    refused(invoke(app, ["synth", "--out", w / "s", "--workers", "0"]), "--workers")
    refused(invoke(app, ["make-example", w / "e", "--density", "nan"]), "--density")
    assert not (w / "o.laz").exists() and not (w / "s").exists() and not (w / "e").exists()


def test_identical_before_and_after_are_refused(w):
    b, a = _pair(w)
    shutil.copy(b, w / "copy.laz")
    las = laspy.read(b)
    write_points(w / "same.las", np.column_stack([las.x, las.y, las.z]))
    before = snapshot(w)
    refused(invoke(app, ["label", b, b, "-o", w / "o.laz"]), "same file")
    refused(invoke(app, ["label", b, w / "copy.laz", "-o", w / "o.laz"]), "byte-identical")
    refused(invoke(app, ["label", b, w / "same.las", "-o", w / "o.laz"]), "same points")
    assert snapshot(w) == before
    shutil.copy(b, w / "src" / "t2" / "after.laz")
    shutil.copy(b, w / "src" / "t2" / "before.laz")
    refused(invoke(app, ["dataset", "build", w / "src", "--out", w / "n.lance"]), "t2", "byte-identical")
    assert not (w / "n.lance").exists()


def test_truncated_files_of_every_format_are_refused(w):
    b, a = _pair(w)
    las = laspy.read(b)
    points = np.column_stack([las.x, las.y, las.z])
    for suffix in (".ply", ".pcd", ".las", ".laz", ".xyz"):
        whole = w / f"whole{suffix}"
        write_points(whole, points)
        data = whole.read_bytes()
        cut = w / f"cut{suffix}"
        cut.write_bytes(data[: len(data) * 2 // 3 + 1])
        before = snapshot(w)
        refused(invoke(app, ["label", cut, a, "-o", w / "o.laz"]), str(cut))
        assert snapshot(w) == before, suffix


def test_a_header_that_claims_more_points_than_the_file_holds_is_refused(w):
    ply = w / "big.ply"
    ply.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\n"
                    b"property float y\nproperty float z\nend_header\n" + b"\0" * 120)
    refused(invoke(app, ["label", ply, _pair(w)[1], "-o", w / "o.laz"]), "big.ply")
    las = w / "big.las"
    write_points(las, np.random.default_rng(0).uniform(0, 1, (50, 3)))
    raw = bytearray(las.read_bytes())
    raw[247:255] = (10**12).to_bytes(8, "little")  # LAS 1.4's 64-bit point count
    raw[107:111] = (0).to_bytes(4, "little")
    las.write_bytes(bytes(raw))
    refused(invoke(app, ["label", las, _pair(w)[1], "-o", w / "o.laz"]), "big.las", "truncated")


def test_outputs_are_checked_before_any_input_is_read(w):
    b, a = _pair(w)
    refused(invoke(app, ["label", w / "missing.laz", a, "-o", w / "nope" / "o.laz"]), "nope", "does not exist")
    if os.path.isdir("/sys/kernel"):
        refused(invoke(app, ["label", w / "missing.laz", a, "-o", "/sys/kernel/o.laz"]), "cannot write in folder")
        refused(invoke(app, ["synth", "--out", "/sys/kernel/orchard", "--trees", "1"]), "cannot write in folder")


@pytest.mark.parametrize("tree_id,needle", [
    ("a\n", "is invalid"), ("x" * 5000, "5000 characters"), ("..", "is invalid"), ("a/b", "is invalid"),
    ("a b", "is invalid"),
])
def test_tree_ids_are_whole_strings_of_bounded_length(w, tree_id, needle):
    b, a = _pair(w)
    before = snapshot(w)
    refused(invoke(app, ["label", b, a, "-o", w / "o.laz", "--dataset", w / "ds.lance", "--tree-id", tree_id]), needle)
    model = w / "m.txt"
    model.write_text("2\n0 0 0 0 0 0.5 0.03\n0 0 0.5 0 0 0.5 0.02\n")
    refused(invoke(app, ["dataset", "import-model", model, "--tree-id", tree_id, "--dataset", w / "ds.lance"]), needle)
    model.unlink()
    assert snapshot(w) == before


def test_a_write_names_a_dataset_path_not_a_version(w):
    b, a = _pair(w)
    refused(invoke(app, ["label", b, a, "-o", w / "o.laz", "--dataset", f"{w}/new.lance@v1.0", "--tree-id", "t9"]),
            "drop the '@")
    assert not any(p.name.startswith("new.lance") for p in w.iterdir()) and not (w / "o.laz").exists()


@pytest.mark.parametrize("name,text,needle", [
    ("nan.txt", "2\n0 0 0 0 0 0.5 nan\n0 0 0.5 0 0 0.5 0.02\n", "NaN"),
    ("zero.txt", "2\n0 0 0 0 0 0.5 0\n0 0 0.5 0 0 0.5 0.02\n", "radius of zero"),
    ("short.txt", "5\n0 0 0 0 0 0.5 0.02\n", "5 cylinders, 1 lines"),
    ("words.txt", "2\n0 0 0 0 0 0.5 a\n0 0 0.5 0 0 0.5 0.02\n", "line 2 is not numbers"),
    ("bad.csv", "radius,length,start_x,start_y,start_z,axis_x,axis_y,axis_z,parent\n0.1,1,0,0,0,0,0,1,x\n", "not numbers"),
    ("cols.csv", "radius,length\n0.1,1\n", "lacks columns"),
    ("trunc.ply", "ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
                  "property float z\nproperty float radius\nelement edge 1\nproperty list uint32 int vertex_indices\n"
                  "end_header\nabc", "not an AdTree skeleton PLY"),
])
def test_bad_models_are_one_line(w, name, text, needle):
    (w / name).write_text(text)
    before = snapshot(w)
    refused(invoke(app, ["dataset", "import-model", w / name, "--tree-id", "m", "--dataset", w / "ds.lance"]), name, needle)
    refused(invoke(app, ["propose-cuts", w / name, "--structure", "2d", "-o", w / "c.parquet"]), name)
    assert snapshot(w) == before


@pytest.mark.parametrize("text,needle", [
    ('{"translation": [1, 2, 3], "quaternion_xyzw": [0, 0, 1]}', "4 finite values"),
    ('{"translation": "abc", "quaternion_xyzw": [0, 0, 0, 1]}', "translation must be numbers"),
    ('{"transformation": {"x": 1, "qx": 0, "qy": 0, "qz": 0, "qw": 1}}', "malformed transform"),
    ('[[1, 0], [0, 1]]', "expected a 4x4 matrix"),
    ('[[1, 0, 0, 0], [0, 1, 0]]', "matrix entries must be numbers"),
    ('{"matrix": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}', "not orthonormal"),
])
def test_malformed_transforms_are_one_line(w, text, needle):
    b, a = _pair(w)
    (w / "T.json").write_text(text)
    refused(invoke(app, ["label", b, a, "-o", w / "o.laz", "--transform", w / "T.json"]), "T.json", needle)
    assert not (w / "o.laz").exists()


def test_a_non_parquet_skeleton_is_one_line(w):
    (w / "s.parquet").write_text("not parquet")
    refused(invoke(app, ["cuts", w / "lab.laz", "--skeleton", w / "s.parquet", "-o", w / "c.parquet"]), "not a Parquet table")
    assert not (w / "c.parquet").exists()


# --- recovery ------------------------------------------------------------------------------------

def test_a_half_written_first_build_is_recognised_and_overwrite_clears_it(w):
    half = w / "half.lance"
    (half / "data").mkdir(parents=True)
    (half / "data" / "0001.lance").write_bytes(b"partial")
    (half / "_transactions").mkdir()
    refused(invoke(app, ["dataset", "build", w / "src", "--out", half]), "half-written", "--overwrite")
    refused(invoke(app, ["label", *_pair(w), "-o", w / "o.laz", "--dataset", half]), "half-written")
    assert invoke(app, ["dataset", "build", w / "src", "--out", half, "--overwrite"]).exit_code == 0
    assert verify(half)[1] == [] and len(summary(half)) == 2


def test_build_overwrite_never_writes_an_old_schema_over_a_newer_dataset(w, tmp_path):
    import lance
    import pyarrow as pa

    newer = w / "newer.lance"
    lance.write_dataset(pa.table({"tree_id": ["a"]}).replace_schema_metadata({"prune_schema_version": "99"}), str(newer))
    before = snapshot(w)
    refused(invoke(app, ["dataset", "build", w / "src", "--out", newer, "--overwrite"]), "newer schema")
    # and a failed dataset commit leaves neither the labelled cloud nor its sidecar
    refused(invoke(app, ["label", *_pair(w), "-o", w / "o.laz", "--dataset", newer, "--tree-id", "t9"]), "newer schema")
    assert snapshot(w) == before


def _damage(w, how):
    ds = w / "ds.lance"
    if how == "missing data":
        next((ds / "data").iterdir()).unlink()
    elif how == "truncated data":
        for f in (ds / "data").iterdir():
            f.write_bytes(f.read_bytes()[:64])
    elif how == "garbage tag":
        (ds / "_refs" / "tags" / "v1.0.json").write_text("{garbage")
    elif how == "garbage manifest":
        for f in (ds / "_versions").glob("*.manifest"):
            f.write_bytes(b"x")
    return ds


@pytest.mark.parametrize("how,needle", [
    ("missing data", "data/"), ("truncated data", "data/"), ("garbage tag", "_refs/tags/v1.0.json"),
    ("garbage manifest", "_versions/"),
])
def test_verify_and_log_name_the_damaged_file(w, how, needle):
    ds = _damage(w, how)
    r = invoke(app, ["dataset", "verify", ds])
    assert r.exit_code == 1 and "Traceback" not in r.output and needle in r.output, r.output
    if how != "truncated data":  # log reads no rows
        r = invoke(app, ["dataset", "log", ds])
        assert r.exit_code == 1 and "Traceback" not in r.output and needle in r.output, r.output
        assert r.output.strip().splitlines()[-1].startswith("error:")


def _cli(args, **kw):
    return subprocess.Popen([sys.executable, "-c", "from prune_data.cli import app; app()", *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _wait_for(predicate, timeout_s=120.0):
    t0 = time.monotonic()
    while not predicate():
        assert time.monotonic() - t0 < timeout_s, "timed out waiting"
        time.sleep(0.05)


def test_a_killed_first_build_leaves_nothing_and_the_next_build_clears_its_stage(w):
    out = w / "killed.lance"
    big = w / "big"
    for k in range(6):
        write_pair(make_pair(30 + k, density_per_m2=25000.0), big / f"b{k}")

    def stage_has_data():
        return any(p.name.startswith(".killed.lance.partial-") and any((p / "data").glob("*"))
                   for p in w.iterdir()) if w.exists() else False

    proc = _cli(["dataset", "build", big, "--out", out])
    _wait_for(lambda: stage_has_data() or proc.poll() is not None)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the build ended before it could be killed"
    assert not out.exists()
    refused(invoke(app, ["dataset", "verify", out]), "no such dataset")
    shutil.rmtree(big)
    assert invoke(app, ["dataset", "build", w / "src", "--out", out]).exit_code == 0
    assert not [p for p in w.iterdir() if ".partial-" in p.name]


def test_a_killed_synth_leaves_the_earlier_orchard_and_no_partial_one(w):
    out = w / "orchard"
    assert invoke(app, ["synth", "--out", out, "--trees", "1", "--angular-step", "0.6", "--workers", "1"]).exit_code == 0
    before = snapshot(out)

    def stage_has_a_tree():
        return any(p.name.startswith(".orchard.partial-") and any(q.is_dir() for q in p.iterdir()) for p in w.iterdir())

    proc = _cli(["synth", "--out", out, "--trees", "3", "--angular-step", "0.6", "--workers", "1", "--overwrite"])
    _wait_for(lambda: stage_has_a_tree() or proc.poll() is not None)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "synth ended before it could be killed"
    assert snapshot(out) == before
    assert invoke(app, ["synth", "--out", out, "--trees", "1", "--angular-step", "0.6", "--workers", "1",
                        "--overwrite"]).exit_code == 0
    assert not [p for p in w.iterdir() if ".partial-" in p.name]


# --- errors nobody foresaw ----------------------------------------------------------------------

def test_an_unforeseen_error_is_one_line_exit_2_and_a_log(tmp_path, monkeypatch):
    monkeypatch.setenv("PRUNE_CACHE", str(tmp_path / "cache"))
    probe = typer.Typer(cls=OneLineErrors)

    @probe.command()
    def boom() -> None:
        raise KeyError("a bug")

    @probe.command()
    def other() -> None:
        pass

    r = invoke(probe, ["boom"])
    assert r.exit_code == 2 and "Traceback" not in r.output
    line = r.output.strip()
    assert line.startswith("internal error: KeyError: 'a bug'") and "\n" not in line
    log = Path(line.split("the traceback is in ")[1].split(";")[0])
    assert log.parent == tmp_path / "cache" / "logs" and "Traceback" in log.read_text()


# --- every command with a missing, an empty and a wrong-format input -------------------------------

def _inputs(w):
    (w / "empty.laz").write_bytes(b"")
    (w / "png.laz").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    (w / "notds").mkdir()
    (w / "empty.txt").write_text("")
    return {"missing": w / "missing.laz", "empty": w / "empty.laz", "wrong": w / "png.laz"}


COMMANDS = [
    ("label", lambda w, x: ["label", x, w / "src" / "t1" / "after.laz", "-o", w / "o.laz"]),
    ("label after", lambda w, x: ["label", w / "src" / "t1" / "before.laz", x, "-o", w / "o.laz"]),
    ("model", lambda w, x: ["model", x, "-o", w / "m"]),
    ("cuts", lambda w, x: ["cuts", x, "-o", w / "c.parquet"]),
    ("propose-cuts", lambda w, x: ["propose-cuts", x, "--structure", "2d", "-o", w / "c.parquet"]),
    ("add-annotated", lambda w, x: ["dataset", "add-annotated", x, "--tree-id", "a", "--label-field", "classification",
                                    "--dataset", w / "new.lance"]),
    ("import-model", lambda w, x: ["dataset", "import-model", x.with_suffix(".txt"), "--tree-id", "a",
                                   "--dataset", w / "new.lance"]),
    ("build", lambda w, x: ["dataset", "build", x.with_suffix(""), "--out", w / "new.lance"]),
    ("show", lambda w, x: ["dataset", "show", x.with_suffix("")]),
    ("log", lambda w, x: ["dataset", "log", x.with_suffix("")]),
    ("verify", lambda w, x: ["dataset", "verify", x.with_suffix("")]),
    ("diff", lambda w, x: ["dataset", "diff", x.with_suffix(""), w / "ds.lance"]),
    ("tag", lambda w, x: ["dataset", "tag", x.with_suffix(""), "v9"]),
    ("export", lambda w, x: ["dataset", "export", x.with_suffix(""), "--out", w / "exp"]),
    ("config", lambda w, x: ["label", *_pair(w), "-o", w / "o.laz", "--config", x]),
    ("transform", lambda w, x: ["label", *_pair(w), "-o", w / "o.laz", "--transform", x.with_suffix(".json")]),
]


@pytest.mark.parametrize("kind", ["missing", "empty", "wrong"])
@pytest.mark.parametrize("name,args", COMMANDS, ids=[c[0] for c in COMMANDS])
def test_every_command_refuses_missing_empty_and_wrong_inputs(w, name, args, kind):
    given = _inputs(w)[kind]
    if kind != "missing":  # the .txt, .json and folder forms of the same fault
        given.with_suffix(".txt").write_bytes(given.read_bytes())
        given.with_suffix(".json").write_bytes(given.read_bytes())
        given.with_suffix("").mkdir(exist_ok=True)
        if kind == "wrong":
            (given.with_suffix("") / "junk.bin").write_bytes(b"\0" * 16)
    before = snapshot(w)
    refused(invoke(app, args(w, given)))
    assert snapshot(w) == before


def test_a_depth_frame_without_a_transform_is_refused(w):
    """Its points are in the camera frame (z forward): segmentation and registration need z up."""
    from PIL import Image

    Image.fromarray(np.full((8, 8), 1500, np.uint16)).save(w / "d.png")
    (w / "d.json").write_text(json.dumps({"fx": 5, "fy": 5, "cx": 4, "cy": 4, "width": 8, "height": 8}))
    refused(invoke(app, ["label", w / "d.png", w / "src" / "t1" / "after.laz", "-o", w / "o.laz"]), "d.png", "--transform")
    assert not (w / "o.laz").exists()


def test_too_few_points_to_reconstruct_name_the_file(w):
    write_points(w / "few.xyz", np.random.default_rng(0).uniform(0, 1, (12, 3)))
    refused(invoke(app, ["model", w / "few.xyz", "-o", w / "m"]), "few.xyz", "too few to reconstruct")
    assert not (w / "m.parquet").exists()
