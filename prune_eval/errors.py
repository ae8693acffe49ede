"""Typed errors of ``prune_eval``; the command line turns them into one red line and exit 1.

Usage::

    raise PruneEvalError("no dataset at runs/x")
"""


class PruneEvalError(Exception):
    """Base class of every error ``prune_eval`` raises on purpose."""
