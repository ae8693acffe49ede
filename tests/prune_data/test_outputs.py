"""The ownership rule of --overwrite (prune_data.outputs), on folders and files the tests make."""

import json
import os

import pytest

from prune_data.errors import NotOwnedError, OutputError, OutputExistsError
from prune_data.outputs import MARKER, Kind, check_dir_output, check_file_output, read_marker, staged_dir
from tests.faults import snapshot


def _make(path, kind=Kind.ORCHARD, names=("a.txt", "sub/b.txt"), overwrite=False):
    with staged_dir(path, kind, overwrite=overwrite) as stage:
        for name in names:
            (stage / name).parent.mkdir(parents=True, exist_ok=True)
            (stage / name).write_text(name)
    return path


def test_a_folder_output_appears_whole_with_a_marker_listing_its_files(tmp_path):
    out = _make(tmp_path / "o")
    marker = read_marker(out)
    assert marker["kind"] == Kind.ORCHARD.value and marker["state"] == "complete"
    assert marker["files"] == ["a.txt", "sub/b.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]  # no staging folder left


def test_a_failed_write_leaves_the_earlier_output_as_it_was(tmp_path):
    out = _make(tmp_path / "o")
    before = snapshot(tmp_path)
    with pytest.raises(RuntimeError), staged_dir(out, Kind.ORCHARD, overwrite=True) as stage:
        (stage / "a.txt").write_text("new")
        raise RuntimeError("the pipeline failed half way")
    assert snapshot(tmp_path) == before


def test_overwrite_replaces_only_the_same_kind_of_own_output(tmp_path):
    out = _make(tmp_path / "o")
    with pytest.raises(OutputExistsError):
        _make(out)
    _make(out, names=("c.txt",), overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "c.txt"]
    with pytest.raises(NotOwnedError, match="not a dataset export"):
        _make(out, kind=Kind.EXPORT, overwrite=True)
    (out / "notes.txt").write_text("mine")
    before = snapshot(tmp_path)
    with pytest.raises(NotOwnedError, match="notes.txt"):
        _make(out, overwrite=True)
    assert snapshot(tmp_path) == before


def test_a_folder_the_toolchain_did_not_make_is_never_replaced(tmp_path):
    user = tmp_path / "photos"
    user.mkdir()
    (user / "x.jpg").write_bytes(b"\xff\xd8")
    before = snapshot(tmp_path)
    with pytest.raises(NotOwnedError, match="not made by this toolchain"):
        _make(user, overwrite=True)
    # a forged marker of another kind does not pass either
    (user / MARKER).write_text(json.dumps({"tool": "prune-toolchain", "kind": "report", "files": ["x.jpg"]}))
    with pytest.raises(NotOwnedError, match="a report, not a simulated orchard"):
        _make(user, overwrite=True)
    (user / MARKER).unlink()
    assert snapshot(tmp_path) == before


def test_the_working_folder_its_parents_home_and_root_are_refused(tmp_path, monkeypatch):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    for path in (".", "..", "../..", str(tmp_path), "/", os.path.expanduser("~")):
        with pytest.raises(NotOwnedError, match="working folder|root folder|home folder"):
            check_dir_output(path, Kind.EXPORT, overwrite=True)


def test_outputs_never_alias_their_inputs(tmp_path):
    src = tmp_path / "src"
    (src / "t").mkdir(parents=True)
    (src / "t" / "before.laz").write_bytes(b"x")
    with pytest.raises(NotOwnedError, match="is an input"):
        check_file_output(src / "t" / "before.laz", Kind.LABELLED_CLOUD, overwrite=True, inputs=[src / "t" / "before.laz"])
    os.symlink(src / "t" / "before.laz", tmp_path / "link.laz")
    with pytest.raises(NotOwnedError, match="is an input"):
        check_file_output(tmp_path / "link.laz", Kind.LABELLED_CLOUD, overwrite=True, inputs=[src / "t" / "before.laz"])
    with pytest.raises(NotOwnedError, match="holds the input"):
        check_dir_output(tmp_path, Kind.EXPORT, overwrite=True, inputs=[src])
    with pytest.raises(NotOwnedError, match="inside the input folder"):
        check_dir_output(src / "out", Kind.EXPORT, overwrite=True, inputs=[src])


def test_file_outputs_have_their_formats_extension_and_a_writable_folder(tmp_path):
    with pytest.raises(OutputError, match=r"written as \.laz or \.las, not '\.ply'"):
        check_file_output(tmp_path / "x.ply", Kind.LABELLED_CLOUD, overwrite=False)
    with pytest.raises(OutputError, match="does not exist"):
        check_file_output(tmp_path / "nope" / "x.laz", Kind.LABELLED_CLOUD, overwrite=False)
    (tmp_path / "f").write_text("")
    with pytest.raises(OutputError, match="is not a folder"):
        check_file_output(tmp_path / "f" / "x.laz", Kind.LABELLED_CLOUD, overwrite=False)
    if os.path.isdir("/sys/kernel"):  # a folder no one may create files in, not even root
        with pytest.raises(OutputError, match="cannot write in folder /sys/kernel"):
            check_file_output("/sys/kernel/x.laz", Kind.LABELLED_CLOUD, overwrite=False)


def test_a_killed_writers_staging_folder_is_swept_by_the_next(tmp_path):
    out = tmp_path / "o"
    stale = tmp_path / ".o.partial-999999999"  # no such pid
    stale.mkdir()
    (stale / MARKER).write_text(json.dumps({"tool": "prune-toolchain", "kind": "simulated orchard", "state": "partial"}))
    foreign = tmp_path / ".o.partial-999999998"  # no marker: not ours, stays
    foreign.mkdir()
    _make(out)
    assert not stale.exists() and foreign.exists()


def test_a_file_the_toolchain_writes_into_its_own_folder_output_is_counted_as_its(tmp_path):
    from prune_data.io import write_json

    out = _make(tmp_path / "o")
    write_json(out / "sub" / "labels.json", {"x": 1}, overwrite=False)  # as `label` writes beside a scan
    assert "sub/labels.json" in read_marker(out)["files"]
    _make(out, overwrite=True)  # so the folder is still the toolchain's to replace


def test_a_file_that_appears_while_an_output_is_written_is_not_replaced(tmp_path):
    from prune_data.outputs import atomic_path

    out = tmp_path / "x.json"
    with pytest.raises(OutputExistsError), atomic_path(out, overwrite=False) as tmp:
        tmp.write_text("ours")
        out.write_text("another writer's")  # after the check, before the rename
    assert out.read_text() == "another writer's"
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]
