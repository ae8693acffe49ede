"""The ``prune-eval`` command line.

Takes the question whether the evaluation stack works (``info``: versions of PyBullet, OMPL,
torch, rerun, Lance, Ray and the Panda URDF) and the training of the IK flow (``train-ik``).

Usage::

    prune-eval info
    prune-eval train-ik --minutes 50 -o weights.pt
"""

from __future__ import annotations

import importlib
import json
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


@app.command("train-ik", epilog="**Examples**\n\nprune-eval train-ik -o runs/ik/flow.pt\n\n"
             "prune-eval train-ik --minutes 5 --steps 2000 -o /tmp/flow.pt\n\n"
             "prune-eval train-ik --minutes 55 -o prune_eval/assets/ikflow/panda_pruner_flow.pt --overwrite")
def train_ik(
    output: Path = typer.Option(Path("runs/ik/flow.pt"), "-o", "--output", help="Where the weights go (a .pt file); "
                                "the config goes beside it as .json and the loss log as .log.jsonl."),
    minutes: float = typer.Option(55.0, "--minutes", min=0.1, help="Wall-clock budget; training stops when it is spent."),
    steps: int = typer.Option(24000, "--steps", min=1, help="Optimizer steps (the learning-rate schedule spans them)."),
    batch: int = typer.Option(1024, "--batch", min=16, help="Forward-kinematics samples per step."),
    couplings: int = typer.Option(8, "--couplings", min=2, help="Affine coupling layers."),
    hidden: int = typer.Option(160, "--hidden", min=8, help="Units per hidden layer of each coupling's network."),
    seed: int = typer.Option(0, "--seed", help="Seed of the samples and the initial weights."),
    threads: int = typer.Option(0, "--threads", min=0, help="torch CPU threads (0: torch's default)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output."),
) -> None:
    """Train the IK flow from scratch on forward-kinematics samples (uses a GPU when there is one)."""
    from dataclasses import asdict

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from prune_eval.ik.flow import FlowConfig, train_flow

    if output.exists() and not overwrite:
        err.print(f"[bold red]error:[/] {output}: exists (pass --overwrite to replace it)")
        raise typer.Exit(1)
    if output.suffix != ".pt":
        err.print(f"[bold red]error:[/] {output}: the weights file must end in .pt")
        raise typer.Exit(1)
    config = FlowConfig(couplings=couplings, hidden=hidden, batch=batch, steps=steps, minutes=minutes, seed=seed,
                        threads=threads)
    output.parent.mkdir(parents=True, exist_ok=True)
    log_path = output.with_suffix(".log.jsonl")
    with Progress(TextColumn("training IK flow"), BarColumn(), TextColumn("step {task.completed}/{task.total}"),
                  TextColumn("loss {task.fields[loss]:.3f}"), TimeElapsedColumn(), console=err) as bar:
        task = bar.add_task("train", total=steps, loss=float("nan"))
        flow = train_flow(config, log_path=log_path,
                          progress=lambda step, loss, _: bar.update(task, completed=step, loss=loss))
    flow.save(output)
    tmp = output.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"config": asdict(config), "card": flow.card}, indent=2))
    tmp.replace(output.with_suffix(".json"))
    out.print(f"trained {flow.card['steps']} steps in {flow.card['train_minutes']} min, loss {flow.card['final_loss']}: {output}")
