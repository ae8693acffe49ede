"""The toolchain's optional parts (the package's extras) and the one-line refusal when one is missing.

The core (``pip install prune-toolchain``) reads, labels, reconstructs, defines cuts, simulates
and stores datasets. Each extra adds what some commands need on top of it:

``eval``
    the evaluator, ``prune-eval`` (PyBullet, torch, OMPL, TRAC-IK, frankik, rerun).
``ray``
    ``--executor ray`` of ``dataset build``, ``split`` and ``prune-eval run``.
``view``
    ``prune-data view`` (rerun).
``m3c2``
    ``prune-data label --method m3c2`` (py4dgeo).
``e57``
    reading E57 scans (pye57).
``icp``
    the registration's ``icp: small_gicp`` (small_gicp).

Usage::

    require("ray", "--executor ray")   # raises MissingExtraError naming the pip command
"""

from __future__ import annotations

import importlib.util

from prune_data.errors import MissingExtraError

DISTRIBUTION = "prune-toolchain"

#: import name of each module an extra adds, by extra
EXTRAS: dict[str, tuple[str, ...]] = {
    "eval": ("pybullet", "torch", "ompl", "pytracik", "frankik", "rerun"),
    "ray": ("ray",),
    "view": ("rerun",),
    "m3c2": ("py4dgeo",),
    "e57": ("pye57",),
    "icp": ("small_gicp",),
}


def missing(extra: str) -> list[str]:
    """The modules of ``extra`` that do not import here (found by the import system, not imported)."""
    return [m for m in EXTRAS[extra] if importlib.util.find_spec(m) is None]


def require(extra: str, what: str) -> None:
    """Raise :class:`MissingExtraError` unless every module of ``extra`` is installed.

    Parameters
    ----------
    extra
        A key of :data:`EXTRAS`.
    what
        What needs it, as the user typed it (a command or an option), for the message.
    """
    absent = missing(extra)
    if absent:
        raise MissingExtraError(f"{what} needs the '{extra}' extra: pip install '{DISTRIBUTION}[{extra}]' "
                                f"(not installed: {', '.join(absent)})")
