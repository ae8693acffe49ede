"""The compiled core (``_fastcheck.cpp``, bound with pybind11): the build this CPU runs.

``setup.py`` builds it once per SIMD level (AVX-512, AVX2, the x86-64 baseline) as the modules
``prune_eval._fastcheck_<level>``; ``LIB`` is the best one the CPU runs, or the one
``$PRUNE_EVAL_SIMD`` names. Every build gives the same answers. It holds the collision checker
(``LIB.Kernel``) and the planner's loop, and the one implementation of the forward kinematics
(``LIB.fk``), the IK refinement (``LIB.refine_dls``), the capsule distance
(``LIB.capsule_distances``) and the distance grid (``LIB.build_grid``).

Usage::

    from prune_eval.native import LIB, SIMD_LEVEL
    frames = LIB.fk(q, base34, step_origin, step_joint)      # (N, F, 3, 4)
"""

from __future__ import annotations

import importlib
import importlib.util
import os
from pathlib import Path

from prune_eval.errors import PruneEvalError

SIMD_LEVELS = {"avx512": 4, "avx2": 3, "baseline": 1}
"""The compiled checker's builds (``setup.py``), by name, with their ``simd_level()``."""
SIMD_ENV = "PRUNE_EVAL_SIMD"
"""Environment variable that picks a build by name instead of the best one the CPU runs."""


def load_build(level: str):
    """One build of the compiled checker (a key of :data:`SIMD_LEVELS`): the module ``_fastcheck_<level>``."""
    name = f"prune_eval._fastcheck_{level}"
    if importlib.util.find_spec(name) is None:
        raise PruneEvalError(f"{Path(__file__).parent}: the compiled collision checker's {level} build ({name}) is "
                             "missing; reinstall with `pip install -e .`, which needs a C++ compiler (g++)")
    module = importlib.import_module(name)
    if module.simd_level() != SIMD_LEVELS[level]:
        raise PruneEvalError(f"{module.__file__}: built for another SIMD level; reinstall with `pip install -e .`")
    return module


def cpu_builds() -> list[str]:
    """The installed builds this CPU runs, best first (the baseline build, which runs on every CPU,
    is the one asked what this CPU runs)."""
    cpu = load_build("baseline").cpu_level()
    return [name for name, level in SIMD_LEVELS.items()
            if level <= cpu and importlib.util.find_spec(f"prune_eval._fastcheck_{name}") is not None]


def _load_library() -> tuple[object, str]:
    """The best build of the checker that this CPU runs (or the one ``$PRUNE_EVAL_SIMD`` names), and its name."""
    runs = cpu_builds()
    forced = os.environ.get(SIMD_ENV)
    if forced and forced not in SIMD_LEVELS:
        raise PruneEvalError(f"${SIMD_ENV}={forced!r} is not a build of the checker; valid: {', '.join(SIMD_LEVELS)}")
    if forced and forced not in runs:
        raise PruneEvalError(f"${SIMD_ENV}={forced}: this CPU cannot run that build, or it is not installed "
                             f"(this CPU runs: {', '.join(runs)})")
    level = forced or runs[0]
    return load_build(level), level


LIB, SIMD_LEVEL = _load_library()
"""The compiled core (a pybind11 module: the module docstring lists what it holds), and the name of
its build (a key of :data:`SIMD_LEVELS`)."""
