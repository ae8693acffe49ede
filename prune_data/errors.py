"""Typed errors of the toolchain: one root, :class:`PruneError`, for ``prune_data`` and ``prune_eval``.

Every failure the library can foresee raises a leaf of :class:`PruneError` whose message is
one line that names the file (where there is one) and the problem, raised where the problem
is known. Only the command line turns these into a red line and exit code 1; anything else
that reaches it is an internal error (exit 2, the traceback in a log file).

Usage::

    raise InputError(path, "contains 12 NaN or infinite coordinates")
"""

from __future__ import annotations

from pathlib import Path


class PruneError(Exception):
    """Root of every error the toolchain raises on purpose (both packages)."""


class PruneDataError(PruneError):
    """Base class of the errors ``prune_data`` raises on purpose."""


class PathError(PruneDataError):
    """An error about one file or folder: the message is ``PATH: problem``."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class InputError(PathError):
    """An input file is missing, unreadable, empty or holds invalid values."""


class TransformError(InputError):
    """A transform file does not hold a rigid 4x4 transform."""


class SplitError(PathError):
    """A row scan cannot be split into trees: no trunk found, before and after rows apart."""


class ConfigError(PruneDataError):
    """A configuration value or command-line option is invalid."""


class MissingExtraError(ConfigError):
    """A command needs an optional part of the toolchain (an extra) that is not installed."""


class ShapeError(PruneDataError):
    """An array handed to a stage has the wrong shape (checked where data enters, never by ``assert``)."""


class ReconstructionError(PruneDataError):
    """A skeleton or cuts cannot be made from what was given (too few points, no labelled points)."""


class SkeletonError(PruneDataError):
    """A skeleton is not a tree: shapes disagree, parents do not precede children, NaN values."""


class RegistrationError(PruneDataError):
    """Before and after scans could not be aligned well enough to label them."""


class OutputError(PathError):
    """An output may not be written where it was asked for (see :mod:`prune_data.outputs`)."""


class OutputExistsError(OutputError):
    """An output exists and ``overwrite`` was not asked for."""

    def __init__(self, path: str | Path) -> None:
        super().__init__(path, "output exists; pass --overwrite to replace it")


class NotOwnedError(OutputError):
    """``--overwrite`` was asked for an output this toolchain did not make, or that aliases an input."""


class InUseError(PruneDataError):
    """Another process holds the lock of a folder this command must write."""


class DatasetError(PruneDataError):
    """A dataset is missing, malformed or cannot be written."""


class UnknownRefError(DatasetError):
    """A dataset reference names a version or tag the dataset does not have."""


class SchemaVersionError(DatasetError):
    """A dataset was written by a newer schema, or is not a tree dataset of this toolchain."""


class DatasetConflictError(DatasetError):
    """Another writer committed to the dataset first; nothing was written."""


class DamagedDatasetError(DatasetError):
    """A file of a dataset (data, version manifest, tag) is missing or damaged."""
