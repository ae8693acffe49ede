"""Typed errors of ``prune_eval``, leaves of the toolchain's one root
:class:`~prune_data.errors.PruneError`; the command line turns them into one red line and exit 1.

Usage::

    raise PruneEvalError("no dataset at runs/x")
"""

from prune_data.errors import PruneError


class PruneEvalError(PruneError):
    """Base class of every error ``prune_eval`` raises on purpose."""


class RunStateError(PruneEvalError):
    """A run folder cannot be resumed as asked: its journal, config or code differ, or it is in use."""


class PlanningSetupError(PruneEvalError):
    """A trial cannot be set up: a tree without a skeleton, a robot or IK asset that does not load."""
