"""Typed errors of ``prune_data``.

Every failure the library can foresee raises a subclass of :class:`PruneDataError`
whose message is one line that names the file (where there is one) and the problem.
Only the command line turns these into a red message and exit code 1.

Usage::

    raise InputError(path, "contains 12 NaN or infinite coordinates")
"""

from __future__ import annotations

from pathlib import Path


class PruneDataError(Exception):
    """Base class of every error ``prune_data`` raises on purpose."""


class InputError(PruneDataError):
    """An input file is missing, unreadable, empty or holds invalid values."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class TransformError(InputError):
    """A transform file does not hold a rigid 4x4 transform."""


class ConfigError(PruneDataError):
    """A configuration value or command-line option is invalid."""


class RegistrationError(PruneDataError):
    """Before and after scans could not be aligned well enough to label them."""


class OutputExistsError(PruneDataError):
    """An output exists and ``overwrite`` was not asked for."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        super().__init__(f"{self.path}: output exists; pass --overwrite to replace it")
