"""The consoles and the one-line error exit shared by the ``prune-data`` command modules.

Usage::

    from prune_data.cli_console import err, fail, out
"""

from __future__ import annotations

import typer
from rich.console import Console

out = Console()
err = Console(stderr=True)


def fail(exc: Exception) -> None:
    """Print one red line on stderr and exit 1."""
    err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
    raise typer.Exit(1)
