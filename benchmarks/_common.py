"""Shared helpers of the benchmarks: the machine's description and child-process measurements."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

from prune_data.workers import machine  # noqa: F401 (the benchmarks' machine line)


def peak_rss_gb() -> float:
    """Peak resident memory of this process so far, GB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # Linux reports KiB


def _process_tree_rss_bytes(root: int) -> int:
    """Resident memory of ``root`` and every process descending from it (Linux /proc), bytes."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue  # ended while being read
        children.setdefault(ppid, []).append(int(d.name))
    total, todo = 0, [root]
    page = os.sysconf("SC_PAGE_SIZE")
    while todo:
        pid = todo.pop()
        todo.extend(children.get(pid, ()))
        try:
            total += int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * page
        except (OSError, IndexError, ValueError):
            pass
    return total


class ProcessTreeMemory:
    """The peak, in GB, of the resident memory of this process and all its descendants (worker
    processes, a local Ray instance), sampled every ``every_s`` seconds while in the ``with`` block.

    Shared pages (Ray's object store) count once per process that maps them: an upper bound.
    """

    def __init__(self, every_s: float = 0.25) -> None:
        self.every_s, self.peak_gb = every_s, 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        while not self._stop.is_set():
            self.peak_gb = max(self.peak_gb, _process_tree_rss_bytes(os.getpid()) / 1e9)
            self._stop.wait(self.every_s)

    def __enter__(self) -> "ProcessTreeMemory":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def run_child(args: list[str]) -> dict:
    """Run ``python <args>`` in a fresh process; it prints one JSON object last. Adds ``wall_s``."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, *args], capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"child {' '.join(args)} failed:\n{proc.stderr[-2000:]}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["wall_s"] = wall
    return result


GEOMETRIES = ("procedural", "real_geometry")
"""How a simulated tree got its wood: the procedural generator, or a cylinder model of a real tree
(``prune-data synth --models``). Benchmarks report the two apart; JSON keys of the second end
in ``_real_geometry``."""


def orchard_trees(folders: list[Path]) -> list[tuple[Path, dict, str]]:
    """Every tree folder of the given ``prune-data synth`` orchards, with its meta and geometry."""
    out = []
    for folder in folders:
        for tree_dir in sorted(p for p in Path(folder).iterdir() if (p / "truth").is_dir()):
            meta = json.loads((tree_dir / "meta.json").read_text())
            out.append((tree_dir, meta, "real_geometry" if meta.get("model") else "procedural"))
    return out


def suffix(geometry: str) -> str:
    """The JSON key suffix of a geometry: none for procedural trees, ``_real_geometry`` for models."""
    return "" if geometry == "procedural" else f"_{geometry}"
