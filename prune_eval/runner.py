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

import json
import os
import subprocess
import time
import zlib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime
from functools import lru_cache
from pathlib import Path
from typing import Callable

import numpy as np

from prune_eval.errors import PruneEvalError
from prune_eval.ik.flow import Precision
from prune_eval.methods import METHODS, MethodConfig, TrialTrace, method_config

RECORD_CHOICES = ("failures", "all", "none")
EXECUTOR_CHOICES = ("local", "ray")
RESULT_COLUMNS = ["run_id", "method", "dataset", "dataset_version", "tree_id", "base_pose", "cut_id", "reachable",
                  "planning_success", "overall_success", "failure", "planning_time_s", "ik_solutions",
                  "valid_configs", "theta_rad", "manipulability", "path_length_rad", "execution_time_s",
                  "final_position_error_m", "final_angle_error_rad", "seed"]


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
    overrides: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise PruneEvalError(f"--method must be one of {', '.join(METHODS)}; got {self.method!r}")
        if self.record not in RECORD_CHOICES:
            raise PruneEvalError(f"--record must be one of {', '.join(RECORD_CHOICES)}; got {self.record!r}")
        if self.executor not in EXECUTOR_CHOICES:
            raise PruneEvalError(f"--executor must be one of {', '.join(EXECUTOR_CHOICES)}; got {self.executor!r}")
        bad = [b for b in self.bases if not 0 <= b < 8]
        if bad or not self.bases:
            raise PruneEvalError(f"--bases must be indices 0-7, got {list(self.bases)}")
        if not self.timeout_s > 0:
            raise PruneEvalError(f"--timeout must be positive, got {self.timeout_s}")
        if self.workers < 1:
            raise PruneEvalError(f"--workers must be at least 1, got {self.workers}")

    def method_config(self) -> MethodConfig:
        return method_config(self.method, timeout_s=self.timeout_s, **self.overrides)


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

    tree = _tree(ref, tree_id, config.leftovers)
    result, trace = run_trial(tree, base, cut, config, Solvers.load(ik_weights), seed=seed)
    keep = record == "all" or (record == "failures" and result.reachable and not result.overall_success)
    return result.row(), (trace if keep else None)


def _git_sha() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for dist in ("prune-toolchain", "numpy", "numba", "torch", "pybullet", "ompl", "pytracik", "rerun-sdk", "pylance", "ray"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = None
    return out


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str))
    tmp.replace(path)


def trial_keys(config: RunConfig) -> list[tuple[str, int, int]]:
    """Every (tree, base, cut) of the run, in a fixed order."""
    from prune_eval.trees import list_tree_ids

    known = list_tree_ids(config.dataset)
    ids = list(config.trees) if config.trees else known
    missing = [t for t in ids if t not in known]
    if missing:
        raise PruneEvalError(f"{config.dataset}: no trees {', '.join(missing)} (it has {', '.join(known)})")
    keys = []
    for tree_id in ids:
        n_cuts = len(_tree(config.dataset, tree_id, False).cuts)
        if config.max_cuts:
            n_cuts = min(n_cuts, config.max_cuts)
        keys += [(tree_id, b, c) for b in config.bases for c in range(n_cuts)]
    return keys


def _save_trace(path: Path, trace: TrialTrace) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    arrays = {k: np.asarray(v) for k, v in trace.__dict__.items() if k not in ("q_chosen", "message")}
    if trace.q_chosen is not None:
        arrays["q_chosen"] = np.asarray(trace.q_chosen)
    np.savez(tmp, message=np.array(trace.message), **arrays)
    tmp.replace(path)


def _load_trace(path: Path) -> TrialTrace:
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    message = str(data.pop("message"))
    q = data.pop("q_chosen", None)
    return TrialTrace(q_chosen=q, message=message, **data)


def _journal(run_dir: Path) -> list[dict]:
    path = run_dir / "trials.jsonl"
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut short by a kill: the trial runs again
    return rows


def _drop_partial_line(path: Path) -> None:
    """Cut a journal back to its last complete line (a kill can leave half a line at the end)."""
    if not path.exists():
        return
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data):
        with open(path, "r+b") as f:
            f.truncate(end)


def _execute(config: RunConfig, todo: list[tuple[str, int, int]], method: MethodConfig,
             on_done: Callable[[dict, TrialTrace | None], None]) -> None:
    args = [(config.dataset, t, b, c, method, trial_seed(config.seed, t, b, c), config.record, config.ik_weights)
            for t, b, c in todo]
    if config.executor == "ray":
        import ray

        if not ray.is_initialized():
            if config.ray_address:
                ray.init(address=config.ray_address, ignore_reinit_error=True, log_to_driver=False)
            else:
                ray.init(num_cpus=config.workers, ignore_reinit_error=True, log_to_driver=False,
                         include_dashboard=False)
        remote = ray.remote(num_cpus=1)(_ray_work)
        pending = [remote.remote(*a) for a in args]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            on_done(*ray.get(done[0]))
    elif config.workers == 1:
        _init_worker()
        for a in args:
            on_done(*work(*a))
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=config.workers, mp_context=mp.get_context("spawn"),
                                 initializer=_init_pool_worker) as pool:
            futures = [pool.submit(work, *a) for a in args]
            for f in as_completed(futures):
                on_done(*f.result())


def _ray_work(*args):
    _init_worker()
    return work(*args)


def run(config: RunConfig, *, run_dir: Path | None = None, progress=None) -> Path:
    """Start a new run (or continue ``run_dir``); returns the run folder."""
    from prune_eval.trees import dataset_version

    method = config.method_config()
    if run_dir is None:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        run_dir = Path(config.out) / f"{stamp}_{config.method}"
        suffix = 1
        while run_dir.exists():
            run_dir = Path(config.out) / f"{stamp}-{suffix}_{config.method}"
            suffix += 1
        run_dir.mkdir(parents=True)
        _write_json(run_dir / "config.json", {
            "run": asdict(config), "method": _method_dict(method), "dataset": config.dataset,
            "dataset_version": dataset_version(config.dataset), "seed": config.seed, "versions": _versions(),
            "git_sha": _git_sha(), "started": datetime.now().isoformat(timespec="seconds"),
            # the flow's draws for a seed depend on it (Precision.AUTO, docs/ik.md)
            "ik_flow_precision": Precision.AUTO.resolved().value,
        })
    run_dir = Path(run_dir)
    (run_dir / "traces").mkdir(exist_ok=True)
    keys = trial_keys(config)
    finished = _journal(run_dir)
    done = {(r["tree_id"], r["base_pose"], r["cut_id"]) for r in finished}
    todo = [k for k in keys if k not in done]
    version = json.loads((run_dir / "config.json").read_text())["dataset_version"]
    _drop_partial_line(run_dir / "trials.jsonl")
    journal = open(run_dir / "trials.jsonl", "a")
    stats = {"done": len(done), "success": sum(r["overall_success"] for r in finished), "total": len(keys)}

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
        _execute(config, todo, method, on_done)
    finally:
        journal.close()
    finish(run_dir, seconds=time.perf_counter() - t0)
    return run_dir


def _method_dict(method: MethodConfig) -> dict:
    d = asdict(method)
    return {k: (v.value if hasattr(v, "value") else v) for k, v in d.items()}


def finish(run_dir: Path, *, seconds: float | None = None) -> None:
    """Write ``results.parquet`` and ``recording.rrd`` from the journal, and point ``runs/latest`` here."""
    import pandas as pd

    from prune_eval.record import write_recording

    rows = sorted(_journal(run_dir), key=lambda r: (r["tree_id"], r["base_pose"], r["cut_id"]))
    frame = pd.DataFrame(rows, columns=RESULT_COLUMNS)
    tmp = run_dir / "results.parquet.tmp"
    frame.to_parquet(tmp, index=False)
    tmp.replace(run_dir / "results.parquet")
    config = json.loads((run_dir / "config.json").read_text())
    if seconds is not None:
        config["seconds"] = round(seconds + config.get("seconds", 0.0), 1)
        config["finished"] = datetime.now().isoformat(timespec="seconds")
        _write_json(run_dir / "config.json", config)
    if config["run"]["record"] != "none":
        traces = {i: _load_trace(run_dir / "traces" / r["trace"]) for i, r in enumerate(rows) if r.get("trace")}
        wanted = {rows[i]["tree_id"] for i in traces}
        trees = {t: _tree(config["dataset"], t, config["method"].get("leftovers", False)) for t in wanted}
        write_recording(run_dir / "recording.rrd", trees, rows, traces, recording_id=run_dir.name)
    latest = run_dir.parent / "latest"
    tmp_link = run_dir.parent / "latest.tmp"
    if tmp_link.is_symlink() or tmp_link.exists():
        tmp_link.unlink()
    tmp_link.symlink_to(run_dir.name)
    tmp_link.replace(latest)


def load_config(run_dir: Path) -> RunConfig:
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise PruneEvalError(f"{run_dir}: not a run folder (no config.json)")
    data = json.loads(path.read_text())["run"]
    data["trees"] = tuple(data["trees"])
    data["bases"] = tuple(data["bases"])
    return RunConfig(**data)


def resume(run_dir: Path, *, progress=None, **changes) -> Path:
    """Finish an interrupted run: the trials missing from its journal, then the outputs."""
    config = load_config(run_dir)
    if changes:
        config = replace(config, **changes)
    return run(config, run_dir=Path(run_dir), progress=progress)

