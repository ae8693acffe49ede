"""Where a command may write, and what ``--overwrite`` may replace: the ownership rule.

Takes the outputs a command is asked to write (files and folders) together with the
command's inputs, and checks them before any work starts; gives staged writes that
become visible only when complete: a file through a temporary beside it
(:func:`atomic_path`), a folder built as a hidden sibling and renamed into place
(:func:`staged_dir`), with a marker that lists what it holds.

The rule (also in ``docs/decisions.md``):

1. An output is never an input of the same command, never holds or lies inside one, and
   an output folder is never the working folder, one of its parents, the home folder or ``/``.
2. An output file has an extension of its format (a labelled cloud is ``.laz``/``.las``).
3. An existing output is replaced only with ``--overwrite``, and only if this toolchain made
   it as the same kind of output: a labelled cloud has the ``prune_label`` dimension, a label
   sidecar names ``prune-data label`` as its tool, Parquet, PLY and OBJ files carry the
   toolchain's mark, a folder holds the toolchain's marker of the same kind and no file
   the marker does not list.
4. The folder an output goes into exists and takes a new file, tried before the work starts.

Usage::

    check_file_output(out, Kind.LABELLED_CLOUD, overwrite=True, inputs=[before, after])
    with staged_dir(Path("orchard"), Kind.ORCHARD, overwrite=False) as tmp:
        ...  # write everything into tmp; it becomes orchard/ on success
"""

from __future__ import annotations

import contextlib
import enum
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path

from prune_data.errors import NotOwnedError, OutputError, OutputExistsError

MARKER = ".prune-toolchain.json"
"""The file a folder output holds: the kind of output and every file the toolchain wrote there."""
MARK = "prune-toolchain"
"""The mark inside files that carry one: a Parquet metadata key, a PLY comment, an OBJ comment."""
ADOPT_DEPTH = 3
"""How many folders up a file written by the toolchain looks for a folder output to be listed in."""
STAGE = ".partial-"
"""Infix of a folder output's staging sibling: ``.<name>.partial-<pid>``."""


class Kind(str, enum.Enum):
    """The kinds of output; the value is how messages name it."""

    LABELLED_CLOUD = "labelled cloud"
    LABEL_SIDECAR = "label sidecar"
    SKELETON = "skeleton table"
    SKELETON_PLY = "skeleton PLY"
    MESH = "mesh"
    CUTS = "cuts table"
    IK_WEIGHTS = "weights file of the IK flow"
    EXAMPLE = "example pair"
    ORCHARD = "simulated orchard"
    SPLIT = "split row"
    SPLIT_BLOCK = "split block"
    EXPORT = "dataset export"
    REPORT = "report"
    VIEW_RECORDING = "view recording"


SUFFIXES: dict[Kind, tuple[str, ...]] = {
    Kind.LABELLED_CLOUD: (".laz", ".las"),
    Kind.LABEL_SIDECAR: (".json",),
    Kind.SKELETON: (".parquet",),
    Kind.SKELETON_PLY: (".ply",),
    Kind.MESH: (".ply", ".obj"),
    Kind.CUTS: (".parquet",),
    Kind.IK_WEIGHTS: (".pt",),
    Kind.VIEW_RECORDING: (".rrd",),
}


def _resolved(path: str | Path) -> Path:
    return Path(os.path.abspath(Path(path).expanduser())).resolve()


def _inside(child: Path, parent: Path) -> bool:
    """Whether ``child`` is ``parent`` or lies below it (both resolved)."""
    return child == parent or parent in child.parents


def check_not_input(path: str | Path, inputs: Iterable[str | Path]) -> None:
    """Refuse an output that is, holds or lies inside one of ``inputs`` (files or folders)."""
    out = _resolved(path)
    for given in inputs:
        if given is None:
            continue
        inp = _resolved(given)
        same = out == inp or (out.exists() and inp.exists() and os.path.samefile(out, inp))
        if same:
            raise NotOwnedError(path, f"is an input of this command ({given}); choose another output")
        if _inside(inp, out):
            raise NotOwnedError(path, f"holds the input {given}; choose another output")
        if inp.is_dir() and _inside(out, inp):
            raise NotOwnedError(path, f"lies inside the input folder {given}; choose an output outside it")


def check_folder_takes_files(path: Path, *, make_parents: bool = False) -> None:
    """The folder an output goes into exists and a new file can be made in it (tried, not guessed).

    With ``make_parents`` the folder may be missing: its nearest existing ancestor is tried instead.
    """
    parent = path.parent if str(path.parent) else Path(".")
    if make_parents:
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
    if not parent.exists():
        raise OutputError(path, f"output folder {parent} does not exist")
    if not parent.is_dir():
        raise OutputError(path, f"{parent} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.probe-")
    except OSError as exc:
        raise OutputError(path, f"cannot write in folder {parent} ({exc.strerror or exc})") from exc
    os.close(fd)
    os.unlink(probe)


def check_suffix(path: str | Path, kind: Kind) -> None:
    """Refuse an output file whose extension is not one of its format's."""
    allowed = SUFFIXES[kind]
    suffix = Path(path).suffix.lower()
    if suffix not in allowed:
        raise OutputError(path, f"a {kind.value} is written as {' or '.join(allowed)}, not {suffix or 'a name without extension'!r}")


def check_file_output(path: str | Path, kind: Kind, *, overwrite: bool, inputs: Iterable[str | Path] = ()) -> Path:
    """Check before any work that ``path`` may be written as ``kind`` (the rule of this module)."""
    path = Path(path)
    check_suffix(path, kind)
    check_not_input(path, inputs)
    if path.is_dir():
        raise OutputError(path, "is a folder; give a file name")
    if path.exists() or path.is_symlink():
        if path.is_symlink() or not made_by_toolchain(path, kind):
            raise NotOwnedError(path, f"exists and is not a {kind.value} this toolchain wrote; choose another output "
                                      "(--overwrite replaces only the toolchain's own outputs)")
        if not overwrite:
            raise OutputExistsError(path)
    check_folder_takes_files(path)
    return path


def _forbidden_folder(path: Path) -> str | None:
    out = _resolved(path)
    cwd = _resolved(Path.cwd())
    if out == Path(out.anchor):
        return "is the root folder"
    if out == _resolved(Path.home()):
        return "is the home folder"
    if _inside(cwd, out):
        return "is the working folder or one of its parents"
    return None


def _listed_files(folder: Path) -> set[str]:
    files = set()
    for root, _, names in os.walk(folder):
        for name in names:
            rel = os.path.relpath(os.path.join(root, name), folder)
            if rel != MARKER:
                files.add(rel)
    return files


def read_marker(folder: Path) -> dict | None:
    """The marker of a folder output, or None if it has none (or an unreadable one)."""
    try:
        data = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("tool") == MARK else None


def check_dir_output(path: str | Path, kind: Kind, *, overwrite: bool, inputs: Iterable[str | Path] = ()) -> Path:
    """Check before any work that the folder ``path`` may be made (or, with ``overwrite``, replaced) as ``kind``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(path, "exists and is not a folder")
    problem = _forbidden_folder(path)
    if problem:
        raise NotOwnedError(path, f"{problem}; an output folder must be a new folder (or an earlier one of this toolchain's)")
    check_not_input(path, inputs)
    if path.is_dir() and any(path.iterdir()):
        marker = read_marker(path)
        if marker is None or marker.get("kind") != kind.value:
            made = f"a {marker['kind']}" if marker else "not made by this toolchain"
            raise NotOwnedError(path, f"is {made}, not a {kind.value}; choose a new folder (--overwrite replaces only "
                                      "the toolchain's own output of the same kind)")
        foreign = sorted(_listed_files(path) - set(marker.get("files", [])))
        if foreign:
            raise NotOwnedError(path, f"holds {len(foreign)} file(s) this toolchain did not write (e.g. {foreign[0]}); "
                                      "move them out first, --overwrite replaces only what it made")
        if not overwrite:
            raise OutputExistsError(path)
    check_folder_takes_files(path, make_parents=True)
    return path


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale_stages(path: Path) -> list[Path]:
    """Remove the staging siblings of ``path`` that a killed command left (its pid gone, our marker inside)."""
    removed = []
    prefix = f".{path.name}{STAGE}"
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        return removed
    for stage in parent.iterdir():
        if not stage.name.startswith(prefix) or not stage.is_dir():
            continue
        pid = stage.name[len(prefix):]
        if pid.isdigit() and not _pid_alive(int(pid)) and read_marker(stage) is not None:
            shutil.rmtree(stage, ignore_errors=True)
            removed.append(stage)
    return removed


def stage_path(path: Path) -> Path:
    """The hidden staging sibling this process builds ``path`` in (``sweep_stale_stages`` knows the name)."""
    return path.with_name(f".{path.name}{STAGE}{os.getpid()}")


def save_marker(folder: Path, data: dict) -> None:
    """Write a folder's marker (``data`` without the ``tool`` key, which this adds) atomically."""
    tmp = folder / f"{MARKER}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps({"tool": MARK, **data}, indent=1) + "\n")
    os.replace(tmp, folder / MARKER)


def write_marker(folder: Path, kind: Kind, *, state: str, extra: dict | None = None) -> None:
    """Mark ``folder`` as an output of ``kind``, listing every file it holds now."""
    save_marker(folder, {"kind": kind.value, "state": state, "files": sorted(_listed_files(folder)), **(extra or {})})


@contextlib.contextmanager
def staged_dir(path: str | Path, kind: Kind, *, overwrite: bool, inputs: Iterable[str | Path] = (),
               extra: dict | None = None) -> Iterator[Path]:
    """Yield a hidden staging folder beside ``path``; on success it replaces ``path`` whole.

    The checks of :func:`check_dir_output` run on entry and again just before the swap (the
    folder may have changed meanwhile). On failure the staging folder goes and ``path`` is as
    it was. A staging folder a killed command left behind is removed on the next call.
    """
    path = Path(path)
    inputs = list(inputs)
    check_dir_output(path, kind, overwrite=overwrite, inputs=inputs)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale_stages(path)
    stage = stage_path(path)
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir()
    write_marker(stage, kind, state="partial")
    try:
        yield stage
        write_marker(stage, kind, state="complete", extra=extra)
        check_dir_output(path, kind, overwrite=overwrite, inputs=inputs)
        _swap_in(stage, path)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _swap_in(stage: Path, path: Path) -> None:
    """Rename ``stage`` onto ``path``; an existing ``path`` (checked to be ours) goes only after that."""
    if path.is_dir() and any(path.iterdir()):
        old = path.with_name(f".{path.name}.old-{os.getpid()}")
        os.rename(path, old)
        try:
            os.rename(stage, path)
        except OSError:
            os.rename(old, path)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(stage, path)  # onto a missing or empty folder


def made_by_toolchain(path: str | Path, kind: Kind) -> bool:
    """Whether the file ``path`` is an output of ``kind`` that this toolchain wrote."""
    path = Path(path)
    try:
        if kind is Kind.LABELLED_CLOUD:
            import laspy

            with laspy.open(path) as reader:
                return "prune_label" in reader.header.point_format.extra_dimension_names
        if kind is Kind.LABEL_SIDECAR:
            data = json.loads(path.read_text())
            return isinstance(data, dict) and data.get("tool") == "prune-data label"
        if path.suffix.lower() == ".parquet":
            import pyarrow.parquet as pq

            meta = pq.read_schema(path).metadata or {}
            return meta.get(MARK.encode()) == kind.value.encode()
        if path.suffix.lower() == ".ply":
            with open(path, "rb") as fh:
                head = fh.read(4096)
            return ply_mark(kind).encode() in head.split(b"end_header")[0]
        if path.suffix.lower() == ".obj":
            with open(path, "rb") as fh:
                return fh.readline().strip() == obj_mark(kind).encode()
        if kind is Kind.VIEW_RECORDING:
            from prune_data.view import is_view_recording

            return is_view_recording(path)
        if kind is Kind.IK_WEIGHTS:
            import torch

            blob = torch.load(path, map_location="cpu", weights_only=True)
            return isinstance(blob, dict) and {"config", "state", "card"} <= set(blob)
    except Exception:  # noqa: BLE001 - any file we cannot read as our own kind is not ours
        return False
    return False


def parquet_mark(kind: Kind) -> dict[bytes, bytes]:
    """Schema metadata that marks a Parquet file as this toolchain's ``kind``."""
    return {MARK.encode(): kind.value.encode()}


def ply_mark(kind: Kind) -> str:
    """The PLY header comment line that marks a file as this toolchain's ``kind``."""
    return f"comment {MARK} {kind.value}"


def obj_mark(kind: Kind) -> str:
    return f"# {MARK} {kind.value}"


@contextlib.contextmanager
def atomic_path(path: str | Path, *, overwrite: bool) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; fsync it and move it onto ``path`` only on success.

    Without ``overwrite`` the move is a hard link that fails if ``path`` exists by then, so a
    file that appeared meanwhile is never replaced. The temporary's name is unique per call, so
    two threads writing the same output do not collide. The ownership checks of
    :func:`check_file_output` are the command's to make before its work starts.
    """
    path = Path(path)
    if (path.exists() or path.is_symlink()) and not overwrite:
        raise OutputExistsError(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(path, f"output folder {parent} does not exist")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        yield tmp
        if tmp.exists():
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError as exc:
                raise OutputExistsError(path) from exc
            except OSError:  # a file system without hard links: the check above must do
                os.replace(tmp, path)
        adopt(path)
    finally:
        tmp.unlink(missing_ok=True)


def adopt(path: Path) -> None:
    """List a file the toolchain wrote into a folder output of its own (a labelled cloud beside an
    example pair, or in a tree folder of an orchard) in that folder's marker, so that a later
    ``--overwrite`` of the folder counts it as the toolchain's."""
    path = Path(os.path.abspath(path))
    for folder in list(path.parents)[:ADOPT_DEPTH]:
        marker = read_marker(folder)
        if marker is None:
            continue
        rel = os.path.relpath(path, folder)
        if marker.get("state") != "complete" or rel in marker.get("files", []):
            return
        marker["files"] = sorted({*marker.get("files", []), rel})
        save_marker(folder, {k: v for k, v in marker.items() if k != "tool"})
        return
