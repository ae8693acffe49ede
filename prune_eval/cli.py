"""The ``prune-eval`` command line.

Takes nothing yet but the question whether the evaluation stack works, and gives
the versions of PyBullet, OMPL, torch, rerun, Lance and Ray and the Panda URDF
it will use.

Usage::

    prune-eval info
"""

from __future__ import annotations

import importlib
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from prune_eval import __version__

app = typer.Typer(
    name="prune-eval",
    help="Plan and execute pruning cuts with a Franka Panda, and compare methods.",
    no_args_is_help=True,
    rich_markup_mode="markdown",
    pretty_exceptions_enable=False,
)
out = Console()
err = Console(stderr=True)

STACK = {
    "pybullet": "pybullet",
    "ompl": "ompl",
    "torch": "torch",
    "rerun-sdk": "rerun",
    "pylance": "lance",
    "ray": "ray",
    "open3d": "open3d",
}


def _version(value: bool) -> None:
    if value:
        out.print(f"prune-eval {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Plan and execute pruning cuts with a Franka Panda, and compare methods."""


def stack_status() -> dict[str, str | None]:
    """Installed version of each package of the evaluation stack, or None where it does not import."""
    from importlib.metadata import PackageNotFoundError, version

    status: dict[str, str | None] = {}
    for dist, module in STACK.items():
        try:
            importlib.import_module(module)
            status[dist] = version(dist)
        except (ImportError, PackageNotFoundError):
            status[dist] = None
    return status


def panda_urdf() -> Path | None:
    """The Franka Panda URDF that ships with pybullet_data, if present."""
    try:
        import pybullet_data
    except ImportError:
        return None
    path = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    return path if path.exists() else None


@app.command(epilog="**Examples**\n\nprune-eval info\n\nprune-eval info --strict")
def info(
    strict: bool = typer.Option(False, "--strict", help="Exit 1 unless every package imports and the Panda URDF is found."),
) -> None:
    """Show which parts of the evaluation stack import, their versions, and the Panda URDF."""
    status = stack_status()
    urdf = panda_urdf()
    table = Table(title=f"prune-eval {__version__}", title_justify="left")
    table.add_column("package")
    table.add_column("version")
    for name, ver in status.items():
        table.add_row(name, ver or "[red]missing[/]")
    table.add_row("panda.urdf", str(urdf) if urdf else "[red]missing[/]")
    out.print(table)
    missing = [n for n, v in status.items() if v is None] + ([] if urdf else ["panda.urdf"])
    if strict and missing:
        err.print(f"[bold red]error:[/] missing: {', '.join(missing)}")
        raise typer.Exit(1)
