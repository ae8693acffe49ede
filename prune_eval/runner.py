"""Run a method over a dataset version: every (tree, base pose, cut) trial, in parallel, durably.

Takes a ``RunConfig``; gives ``runs/<YYYYmmdd-HHMMSS>_<method>/`` with ``config.json``,
``trials.jsonl`` (the journal: one line per finished trial, flushed and fsynced, so a killed run
loses at most the trials in flight), ``traces/`` (what the recording shows of each recorded
trial), then ``results.parquet`` and ``recording.rrd``, and ``runs/latest`` pointing at it.
``resume`` finishes a run from its journal without redoing finished trials. Trials run on local
processes (``executor="local"``) or on a Ray cluster (``executor="ray"``); each trial's seed comes
from the run seed and the trial's key, so a trial gives the same result whichever executor ran it.

Usage::

    run_dir = run(RunConfig(method="holistic", dataset=example_dataset(), bases=(0, 1)))
    run_dir = resume(Path("runs/20261213-140000_holistic"))
"""

from __future__ import annotations

import dataclasses
import enum
import fcntl
import json
import math
import os
import subprocess
import time
import zlib
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime
from functools import lru_cache
from pathlib import Path
from typing import Callable

import numpy as np

from prune_data.extras import require
from prune_data.workers import machine
from prune_eval.errors import PruneEvalError, RunStateError
from prune_eval.ik.flow import Precision
from prune_eval.contact import CONTACT_CHOICES, ContactConfig, ContactRule
from prune_eval.methods import METHODS, Failure, MethodConfig, TrialResult, TrialTrace, method_config, method_from_dict
from prune_eval.methods.config import FLAT_SETTINGS

RECORD_CHOICES = ("failures", "all", "none")
EXECUTOR_CHOICES = ("local", "ray")
RESULT_COLUMNS = ["run_id", "method", "dataset", "dataset_version", "tree_id", "base_pose", "cut_id", "reachable", "cut_on_true_wood",
                  "planning_success", "overall_success", "failure", "planning_time_s", "ik_solutions",
                  "valid_configs", "theta_rad", "cut_tilt_rad", "manipulability", "path_length_rad", "execution_time_s",
                  "final_position_error_m", "final_angle_error_rad", "max_contact_force_n", "touched_part", "reobserved_points",
                  "replanned", "ik_time_s", "cost_time_s", "precheck_time_s", "planner_time_s", "execution_wall_s",
                  "seed", "error"]
JOURNAL_KEYS = {"tree_id": str, "base_pose": int, "cut_id": int, "overall_success": bool, "reachable": bool}
"""A journal line is a trial record only if it holds these keys with these types."""
ALLOWED_ON_RESUME = ("workers", "executor", "ray_address")
"""How a run executes, not what it computes: the settings a resume may change."""


@dataclass(frozen=True)
class RunConfig:
    """Everything ``prune-eval run`` does is fixed by this config (written as ``config.json``)."""

    method: str
    dataset: str
    trees: tuple[str, ...] = ()
    bases: tuple[int, ...] = tuple(range(8))
    timeout_s: float = 30.0
    workers: int = 2
    executor: str = "local"
    ray_address: str | None = None
    record: str = "failures"
    out: str = "runs"
    seed: int = 0
    max_cuts: int = 0
    ik_weights: str | None = None
    contact: str = ContactRule.WRENCH.value
    overrides: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise PruneEvalError(f"--method must be one of {', '.join(METHODS)}; got {self.method!r}")
        if self.record not in RECORD_CHOICES:
            raise PruneEvalError(f"--record must be one of {', '.join(RECORD_CHOICES)}; got {self.record!r}")
        if self.contact not in CONTACT_CHOICES:
            raise PruneEvalError(f"--contact must be one of {', '.join(CONTACT_CHOICES)}; got {self.contact!r}")
        if self.executor not in EXECUTOR_CHOICES:
            raise PruneEvalError(f"--executor must be one of {', '.join(EXECUTOR_CHOICES)}; got {self.executor!r}")
        bad = [b for b in self.bases if not 0 <= b < 8]
        if bad or not self.bases:
            raise PruneEvalError(f"--bases must be indices 0-7, got {list(self.bases)}")
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise PruneEvalError(f"--timeout must be a positive number of seconds, got {self.timeout_s}")
        if self.workers < 1:
            raise PruneEvalError(f"--workers must be at least 1, got {self.workers}")
        if self.max_cuts < 0:
            raise PruneEvalError(f"--max-cuts must be 0 (all) or more, got {self.max_cuts}")
        if len(set(self.bases)) != len(self.bases):
            raise PruneEvalError(f"--bases names a base pose twice: {list(self.bases)}")
        from prune_data.dataset import check_tree_id

        for t in self.trees:
            check_tree_id(t)
        self.method_config()  # unknown overrides fail here

    def method_config(self) -> MethodConfig:
        """The method with the run's timeout and contact rule."""
        return method_config(self.method, **{"contact": ContactConfig(rule=ContactRule(self.contact)),
                                             "planner.timeout_s": self.timeout_s, **self.overrides})


def parse_settings(items: list[str]) -> dict:
    """``--set stage.setting=VALUE`` options as method overrides: the value read as JSON (``3``,
    ``false``, ``0.5``), else as the word it is (``analytic``)."""
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or "." not in key:
            raise PruneEvalError(f"--set takes stage.setting=VALUE (e.g. ik.mode=analytic), got {item!r}")
        try:
            out[key.strip()] = json.loads(text)
        except json.JSONDecodeError:
            out[key.strip()] = text
    return out


def trial_seed(run_seed: int, tree_id: str, base: int, cut: int) -> int:
    return zlib.crc32(f"{run_seed}/{tree_id}/{base}/{cut}".encode()) & 0x7FFFFFFF


def parse_bases(text: str) -> tuple[int, ...]:
    """``0-7``, ``0,3,5`` or ``2``."""
    try:
        out: list[int] = []
        for part in text.split(","):
            if "-" in part:
                a, b = part.split("-")
                out.extend(range(int(a), int(b) + 1))
            elif part.strip():
                out.append(int(part))
        return tuple(out)
    except ValueError as exc:
        raise PruneEvalError(f"--bases must look like 0-7 or 0,3,5; got {text!r}") from exc


@lru_cache(maxsize=16)
def _tree(ref: str, tree_id: str, leftovers: bool):
    from prune_eval.trees import load_tree

    return load_tree(ref, tree_id, with_leftovers=leftovers)


def _init_pool_worker() -> None:
    """A pool worker: ends with the run that started it, one torch thread."""
    from prune_data.workers import die_with_parent

    die_with_parent()
    _init_worker()


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def work(ref: str, tree_id: str, base: int, cut: int, config: MethodConfig, seed: int, record: str,
         ik_weights: str | None) -> tuple[dict, TrialTrace | None]:
    """One trial (runs in a worker): the result row and, when it is to be recorded, the trace."""
    from prune_eval.methods import Solvers, run_trial

    tree = _tree(ref, tree_id, config.cost.leftovers)
    result, trace = run_trial(tree, base, cut, config, Solvers.load(ik_weights), seed=seed)
    keep = record == "all" or (record == "failures" and result.reachable and not result.overall_success)
    return result.row(), (trace if keep else None)


@lru_cache(maxsize=1)
def _git_sha() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


@lru_cache(maxsize=4)
def _weights_sha(weights: str | None) -> str:
    """SHA-256 of the IK flow's weights a run uses (the shipped ones unless ``weights``)."""
    from prune_data.config import file_sha256
    from prune_eval.shipped import WEIGHTS_PATH

    return file_sha256(Path(weights) if weights else WEIGHTS_PATH)


@lru_cache(maxsize=1)
def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for dist in ("prune-toolchain", "numpy", "torch", "pybullet", "ompl", "pytracik", "frankik", "rerun-sdk", "pylance", "ray"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = None
    return out


def _write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary that is fsynced before the rename."""
    from prune_data.outputs import atomic_path

    with atomic_path(path, overwrite=True) as tmp:
        tmp.write_text(text)


def _write_json(path: Path, data: dict) -> None:
    _write_text(path, json.dumps(data, indent=2, default=str))


def trial_keys(config: RunConfig, ref: str | None = None) -> list[tuple[str, int, int]]:
    """Every (tree, base, cut) of the run, in a fixed order; ``ref`` is the pinned dataset version."""
    from prune_eval.trees import list_tree_ids

    ref = ref or config.dataset
    known = list_tree_ids(ref)
    ids = list(config.trees) if config.trees else known
    missing = [t for t in ids if t not in known]
    if missing:
        raise PruneEvalError(f"{config.dataset}: no trees {', '.join(missing)} (it has {', '.join(known)})")
    keys = []
    for tree_id in ids:
        n_cuts = len(_tree(ref, tree_id, False).cuts)
        if config.max_cuts:
            n_cuts = min(n_cuts, config.max_cuts)
        keys += [(tree_id, b, c) for b in config.bases for c in range(n_cuts)]
    return keys


_TRACE_TEXT = ("message", "contact_text")


def _save_trace(path: Path, trace: TrialTrace) -> None:
    from prune_data.outputs import atomic_path

    arrays = {k: np.asarray(v) for k, v in trace.__dict__.items() if k != "q_chosen" and v is not None}
    if trace.q_chosen is not None:
        arrays["q_chosen"] = np.asarray(trace.q_chosen)
    with atomic_path(path, overwrite=True) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def _load_trace(path: Path) -> TrialTrace:
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    for k in _TRACE_TEXT:
        if k in data:
            data[k] = str(data[k])
    for k in ("contact_depth_m", "contact_force_n"):
        if k in data:
            data[k] = float(data[k])
    known = {f.name for f in dataclasses.fields(TrialTrace)}
    return TrialTrace(**{k: v for k, v in data.items() if k in known})


@dataclass
class Journal:
    """The trials a run's journal holds, and the lines it could not take as trials."""

    rows: list[dict]
    dropped: list[tuple[int, str, str]]  # (line number, why, the line)


def _as_record(row: object) -> dict | None:
    """``row`` with its key fields in their types, or None if it is not a trial record (numbers that
    JSON wrote for numpy values pass: 1.0 for a flag, 3.0 for an index)."""
    if not isinstance(row, dict):
        return None
    out = dict(row)
    for key, typ in JOURNAL_KEYS.items():
        v = out.get(key)
        if typ is str:
            ok = isinstance(v, str)
        elif typ is bool:
            ok = isinstance(v, bool) or (isinstance(v, (int, float)) and v in (0, 1))
            v = bool(v) if ok else v
        else:
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and float(v).is_integer()
            v = int(v) if ok else v
        if not ok:
            return None
        out[key] = v
    return out


def read_journal(run_dir: Path) -> Journal:
    """Every trial record of ``trials.jsonl``, one per trial (the first); a last line that a kill cut
    short and any line that is not a trial record are dropped and named."""
    path = run_dir / "trials.jsonl"
    if not path.exists():
        return Journal([], [])
    data = path.read_bytes()
    lines = data.split(b"\n")
    rows, dropped, seen = [], [], set()
    for i, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        text = raw.decode("utf-8", "replace")
        last_cut_short = i == len(lines) and not data.endswith(b"\n")
        try:
            row = _as_record(json.loads(text))
        except json.JSONDecodeError:
            row = None
        if row is None:
            dropped.append((i, "cut short by a kill" if last_cut_short else "not a trial record", text))
            continue
        key = (row["tree_id"], row["base_pose"], row["cut_id"])
        if key in seen:
            dropped.append((i, "a second record of a trial", text))
            continue
        seen.add(key)
        rows.append(row)
    return Journal(rows, dropped)


def _repair_journal(run_dir: Path, journal: Journal) -> None:
    """Rewrite ``trials.jsonl`` with its trial records only; the dropped lines go to ``trials.dropped.jsonl``."""
    if not journal.dropped:
        return
    with open(run_dir / "trials.dropped.jsonl", "a") as fh:
        for line, why, text in journal.dropped:
            fh.write(json.dumps({"line": line, "why": why, "text": text}) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    _write_text(run_dir / "trials.jsonl", "".join(json.dumps(r, default=float) + "\n" for r in journal.rows))


@contextmanager
def locked(run_dir: Path):
    """Hold the run folder's lock, or fail at once when another prune-eval holds it."""
    fh = open(run_dir / ".lock", "a+")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError as exc:
        fh.seek(0)
        holder = fh.read().strip() or "another process"
        fh.close()
        raise RunStateError(f"{run_dir}: in use by {holder}; wait for it to finish (one process writes a run at a time)") from exc
    try:
        fh.seek(0)
        fh.truncate()
        fh.write(f"prune-eval pid {os.getpid()}")
        fh.flush()
        yield
    finally:
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


def _error_row(key: tuple[str, int, int], method: MethodConfig, seed: int, exc: BaseException) -> dict:
    """The row of a trial whose code raised: a failure of its own class, counted, never dropped."""
    tree_id, base, cut = key
    row = TrialResult(tree_id, base, cut, method.name, seed, failure=Failure.ERROR).row()
    return {**row, "error": f"{type(exc).__name__}: {' '.join(str(exc).split())[:500]}"}


def _execute(config: RunConfig, ref: str, todo: list[tuple[str, int, int]], method: MethodConfig,
             on_done: Callable[[dict, TrialTrace | None], None], trial: Callable | None = None) -> None:
    """Run the trials (``trial``, :func:`work` unless given); one that raises becomes an error row and
    the others go on. A worker that dies (killed, out of memory) stops the run, which can be resumed."""
    trial = trial or work
    from concurrent.futures.process import BrokenProcessPool

    seeds = {k: trial_seed(config.seed, *k) for k in todo}
    args = {k: (ref, *k, method, seeds[k], config.record, config.ik_weights) for k in todo}
    if config.executor == "ray":
        require("ray", "--executor ray")
        import ray

        if not ray.is_initialized():
            if config.ray_address:
                ray.init(address=config.ray_address, ignore_reinit_error=True, log_to_driver=False)
            else:
                ray.init(num_cpus=config.workers, ignore_reinit_error=True, log_to_driver=False,
                         include_dashboard=False)
        remote = ray.remote(num_cpus=1)(_ray_work)
        pending = {remote.remote(trial, *a): k for k, a in args.items()}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            key = pending.pop(done[0])
            try:
                on_done(*ray.get(done[0]))
            except ray.exceptions.RayTaskError as exc:
                on_done(_error_row(key, method, seeds[key], exc.cause or exc), None)
    elif config.workers == 1:
        _init_worker()
        for key, a in args.items():
            try:
                result = trial(*a)
            except Exception as exc:  # noqa: BLE001 - a failing trial is a result; the run goes on
                on_done(_error_row(key, method, seeds[key], exc), None)
                continue
            on_done(*result)
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=config.workers, mp_context=mp.get_context("spawn"),
                                 initializer=_init_pool_worker) as pool:
            futures = {pool.submit(trial, *a): k for k, a in args.items()}
            for f in as_completed(futures):
                key = futures[f]
                try:
                    result = f.result()
                except BrokenProcessPool as exc:
                    raise RunStateError("a worker process died (killed, or out of memory); the finished trials "
                                        "are in the journal, resume the run to do the rest") from exc
                except Exception as exc:  # noqa: BLE001 - a failing trial is a result; the run goes on
                    on_done(_error_row(key, method, seeds[key], exc), None)
                    continue
                on_done(*result)


def _ray_work(trial: Callable, *args):
    _init_worker()
    return trial(*args)


def pinned_ref(ref: str) -> str:
    """``PATH@VERSION`` of the version ``ref`` names now (a tag or the latest resolved to its number)."""
    from prune_data.dataset import parse_ref
    from prune_eval.trees import dataset_version

    return f"{parse_ref(ref)[0]}@{dataset_version(ref)}"


def _check_out(out: Path) -> None:
    """The folder run folders go into exists (or can be made) and takes files, before any trial."""
    from prune_data.errors import OutputError
    from prune_data.outputs import check_folder_takes_files

    if out.exists() and not out.is_dir():
        raise PruneEvalError(f"{out}: --out must be a folder (run folders go into it)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PruneEvalError(f"{out}: cannot make the runs folder ({exc.strerror or exc})") from exc
    try:
        check_folder_takes_files(out / "run")
    except OutputError as exc:
        raise PruneEvalError(f"{out}: cannot write run folders there ({exc.problem})") from exc


def run(config: RunConfig, *, progress=None) -> Path:
    """Start a new run; returns the run folder.

    The dataset reference is pinned to the version it names now (``config.json`` keeps
    ``PATH@VERSION``) and the method config is written whole, so a resume reads the same
    trees and rebuilds the same method. The folder is locked while trials run.
    """
    method = config.method_config()
    if config.ik_weights is not None:
        from prune_eval.ik.flow import load_flow

        load_flow(Path(config.ik_weights))  # a bad weights file fails here, not in every trial
    ref = pinned_ref(config.dataset)
    out = Path(config.out)
    _check_out(out)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = out / f"{stamp}_{config.method}"
    suffix = 1
    while True:
        try:
            run_dir.mkdir()
            break
        except FileExistsError:
            run_dir = out / f"{stamp}-{suffix}_{config.method}"
            suffix += 1
    run_dir = run_dir.resolve()
    with locked(run_dir):
        _write_json(run_dir / "config.json", {
            "run": asdict(config), "method": _method_dict(method), "base_poses": _base_poses_dict(),
            "dataset": config.dataset,
            "dataset_ref": ref, "dataset_version": int(ref.rsplit("@", 1)[1]), "seed": config.seed,
            "versions": _versions(), "git_sha": _git_sha(), "started": datetime.now().isoformat(timespec="seconds"),
            # the flow's draws for a seed depend on it (Precision.AUTO, docs/ik.md)
            "ik_flow_precision": Precision.AUTO.resolved().value,
            "ik_weights_sha256": _weights_sha(config.ik_weights), "machine": machine(),
        })
        return _continue(run_dir, config, method, ref, progress)


def _continue(run_dir: Path, config: RunConfig, method: MethodConfig, ref: str, progress) -> Path:
    """Run the trials the journal lacks, then write the outputs."""
    (run_dir / "traces").mkdir(exist_ok=True)
    keys = trial_keys(config, ref)
    finished = read_journal(run_dir).rows
    done = {(r["tree_id"], r["base_pose"], r["cut_id"]) for r in finished}
    todo = [k for k in keys if k not in done]
    version = int(ref.rsplit("@", 1)[1])
    journal = open(run_dir / "trials.jsonl", "a")
    stats = {"done": len(done), "success": sum(bool(r["overall_success"]) for r in finished), "total": len(keys)}

    def on_done(row: dict, trace: TrialTrace | None) -> None:
        row = {**row, "run_id": run_dir.name, "dataset": config.dataset, "dataset_version": version}
        if trace is not None:
            name = f"{row['tree_id']}_b{row['base_pose']}_c{row['cut_id']}.npz"
            _save_trace(run_dir / "traces" / name, trace)
            row["trace"] = name
        journal.write(json.dumps(row, default=float) + "\n")
        journal.flush()
        os.fsync(journal.fileno())
        stats["done"] += 1
        stats["success"] += bool(row["overall_success"])
        if progress:
            progress(stats)

    t0 = time.perf_counter()
    try:
        if progress:
            progress(stats)
        _execute(config, ref, todo, method, on_done)
    finally:
        journal.close()
    finish(run_dir, seconds=time.perf_counter() - t0)
    return run_dir


def _method_dict(method: MethodConfig) -> dict:
    """The method as ``config.json`` stores it: enums as their values, nested configs as objects."""

    def plain(v):
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v.value if isinstance(v, enum.Enum) else v

    return plain(asdict(method))


def _flat(d: dict, prefix: str = "") -> dict:
    """A nested dict's leaves by dotted path (``planner.timeout_s``)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _base_poses_dict() -> dict:
    """The base pose layout every trial of a run uses, as ``config.json`` stores it."""
    from prune_eval.poses import BasePoseConfig

    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(BasePoseConfig()).items()}


def _stored_ref(config: dict) -> str:
    """The pinned dataset version of a run (runs made before pinning: their recorded version)."""
    if config.get("dataset_ref"):
        return config["dataset_ref"]
    from prune_data.dataset import parse_ref

    return f"{parse_ref(config['dataset'])[0]}@{config['dataset_version']}"


def write_run_recording(run_dir: Path, path: Path, *, open_at: int | None = None, rows: list[dict] | None = None,
                        config: dict | None = None) -> Path:
    """The recording of a run from its journal, traces and dataset (:func:`prune_eval.record.write_recording`),
    at ``path``; ``open_at`` makes it open at that trial instead of the first failed one."""
    from prune_eval.record import write_recording

    rows = rows if rows is not None else sorted(read_journal(run_dir).rows,
                                                key=lambda r: (r["tree_id"], r["base_pose"], r["cut_id"]))
    config = config if config is not None else json.loads((run_dir / "config.json").read_text())
    traces = {i: _load_trace(run_dir / "traces" / r["trace"]) for i, r in enumerate(rows) if r.get("trace")}
    wanted = {rows[i]["tree_id"] for i in traces}
    leftovers = method_from_dict(config["method"]).cost.leftovers
    trees = {t: _tree(_stored_ref(config), t, leftovers) for t in wanted}
    rid = run_dir.name if open_at is None else f"{run_dir.name}-trial{open_at}"
    return write_recording(path, trees, rows, traces, recording_id=rid, meta=config, open_at=open_at)


def finish(run_dir: Path, *, seconds: float | None = None) -> None:
    """Write ``results.parquet`` and ``recording.rrd`` from the journal (one row per trial), and point
    ``latest`` beside the run folder at it (only where ``latest`` is missing or a link)."""
    import pandas as pd

    rows = sorted(read_journal(run_dir).rows, key=lambda r: (r["tree_id"], r["base_pose"], r["cut_id"]))
    frame = pd.DataFrame(rows, columns=RESULT_COLUMNS)
    tmp = run_dir / "results.parquet.tmp"
    frame.to_parquet(tmp, index=False)
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    tmp.replace(run_dir / "results.parquet")
    config = json.loads((run_dir / "config.json").read_text())
    if seconds is not None:
        config["seconds"] = round(seconds + config.get("seconds", 0.0), 1)
        config["finished"] = datetime.now().isoformat(timespec="seconds")
        _write_json(run_dir / "config.json", config)
    if config["run"]["record"] != "none":
        write_run_recording(run_dir, run_dir / "recording.rrd", rows=rows, config=config)
    latest = run_dir.parent / "latest"
    if latest.exists() and not latest.is_symlink():
        return  # a file or folder of the user's: not ours to replace
    tmp_link = run_dir.parent / f".latest.tmp-{os.getpid()}"
    if tmp_link.is_symlink() or tmp_link.exists():
        tmp_link.unlink()
    tmp_link.symlink_to(run_dir.name)
    tmp_link.replace(latest)


def _read_config(run_dir: Path) -> dict:
    path = run_dir / "config.json"
    if not path.exists():
        raise RunStateError(f"{run_dir}: not a run folder (no config.json)")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
        raise RunStateError(f"{path}: unreadable ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict) or not isinstance(data.get("run"), dict) or not isinstance(data.get("method"), dict):
        raise RunStateError(f"{path}: not a run config (no 'run' and 'method' objects)")
    return data


def load_config(run_dir: Path) -> RunConfig:
    """The run's ``RunConfig`` as its ``config.json`` holds it, validated."""
    return _run_config(_read_config(Path(run_dir)), run_dir)


def _run_config(stored: dict, run_dir: Path) -> RunConfig:
    data = dict(stored["run"])
    data.setdefault("contact", ContactRule.RIGID.value)  # a run from before the contact rule: every touch collided
    # a run from before the stages named its method overrides flat ("ik_set"): as stage.setting now
    data["overrides"] = {FLAT_SETTINGS.get(k, k): v for k, v in data.get("overrides", {}).items()}
    try:
        data["trees"] = tuple(data["trees"])
        data["bases"] = tuple(data["bases"])
        return RunConfig(**data)
    except (KeyError, TypeError) as exc:
        raise RunStateError(f"{run_dir}/config.json: its run settings do not fit this prune-eval ({exc})") from exc


def _differences(stored: dict, config: RunConfig) -> list[str]:
    """What differs between the code and method that started a run and today's."""
    out = []
    today = _flat(_method_dict(config.method_config()))
    # the stored method read as this code reads it: settings it lacks take the values it ran with
    was = _flat(_method_dict(method_from_dict(stored["method"])))
    changed = sorted(k for k in set(today) | set(was) if today.get(k) != was.get(k))
    if changed:
        out.append(f"the method {config.method!r} differs in {', '.join(changed)}")
    if stored.get("base_poses") != _base_poses_dict():
        # runs from before the layout was recorded stood in one aisle
        out.append("the base poses differ from the run's (its trials would mix two layouts under one index)")
    sha = _git_sha()
    if stored.get("git_sha") and sha and stored["git_sha"] != sha:
        out.append(f"the code is at {sha[:10]}, the run was started at {stored['git_sha'][:10]}")
    version = _versions().get("prune-toolchain")
    was = (stored.get("versions") or {}).get("prune-toolchain")
    if was and version and was != version:
        out.append(f"prune-toolchain is {version}, the run was started with {was}")
    return out


def resume(run_dir: Path, *, progress=None, force: bool = False, notices: list[str] | None = None, **changes) -> Path:
    """Finish an interrupted run: the trials missing from its journal, then the outputs.

    ``run_dir`` may be a link (``runs/latest``): the run folder it points at is resumed. The
    trials read the dataset version pinned at the start and the method as ``config.json``
    stores it. Only how the run executes (``ALLOWED_ON_RESUME``) may change; a resume whose code
    or method differs from the run's is refused unless ``force`` (recorded in ``config.json``).
    Journal lines that are not trial records are dropped, kept in ``trials.dropped.jsonl`` and
    named in ``notices``.
    """
    run_dir = Path(run_dir).resolve()
    bad = sorted(set(changes) - set(ALLOWED_ON_RESUME))
    if bad:
        raise RunStateError(f"{run_dir}: a resume continues the run as its config.json says; only "
                            f"{', '.join(ALLOWED_ON_RESUME)} may change, not {', '.join(bad)}")
    stored = _read_config(run_dir)
    config = _run_config(stored, run_dir)
    if changes:
        config = replace(config, **changes)
    differences = _differences(stored, config)
    if differences and not force:
        raise RunStateError(f"{run_dir}: {'; '.join(differences)}; resume with --force to go on anyway (recorded in config.json)")
    method = method_from_dict(stored["method"])
    with locked(run_dir):
        journal = read_journal(run_dir)
        for line, why, _ in journal.dropped:
            if notices is not None:
                notices.append(f"{run_dir / 'trials.jsonl'} line {line}: {why}; dropped (kept in trials.dropped.jsonl), "
                               "its trial runs again")
        _repair_journal(run_dir, journal)
        stored = _read_config(run_dir)
        stored.setdefault("resumes", []).append({
            "at": datetime.now().isoformat(timespec="seconds"), "git_sha": _git_sha(), "changes": changes,
            "forced": bool(differences), "differences": differences, "dropped_lines": [d[0] for d in journal.dropped]})
        _write_json(run_dir / "config.json", stored)
        return _continue(run_dir, config, method, _stored_ref(stored), progress)
