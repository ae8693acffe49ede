"""The ``prune-eval`` command line.

Takes a method and a dataset version and gives runs (``run``: trials, results, recordings), their
recordings in the viewer (``view``), reports over runs (``report``), the state of the evaluation
stack (``info``: versions of PyBullet, OMPL, torch, rerun, Lance, Ray, the shipped URDF and IK
weights) and the training of the IK flow (``train-ik``).

Usage::

    prune-eval run --method holistic --dataset trees.lance@v1.0
    prune-eval report runs/2*_* -o reports/now
    prune-eval info
    prune-eval train-ik --minutes 50 -o weights.pt
"""

from __future__ import annotations

import dataclasses
import importlib
import json
from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from prune_data.cli_console import OneLineErrors, err, fail, out
from prune_data import extras
from prune_data.extras import require
from prune_eval import __version__

app = typer.Typer(
    name="prune-eval",
    help="Plan and execute pruning cuts with a Franka Panda, and compare methods.",
    no_args_is_help=True,
    rich_markup_mode="markdown",
    pretty_exceptions_enable=False,
    cls=OneLineErrors,
)

STACK = {
    "pybullet": "pybullet",
    "ompl": "ompl",
    "torch": "torch",
    "pytracik": "pytracik",
    "frankik": "frankik",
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
    ctx: typer.Context,
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Plan and execute pruning cuts with a Franka Panda, and compare methods."""
    # every command but `info` (which shows what is missing) runs the evaluation stack
    if ctx.invoked_subcommand != "info":
        require("eval", f"prune-eval {ctx.invoked_subcommand}")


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


@app.command(epilog="**Examples**\n\nprune-eval info\n\nprune-eval info --strict")
def info(
    strict: bool = typer.Option(False, "--strict", help="Exit 1 unless every package imports and the shipped URDF and IK weights are found."),
) -> None:
    """Show which parts of the evaluation stack import, their versions, the shipped Panda URDF and the IK weights."""
    status = stack_status()
    table = Table(title=f"prune-eval {__version__}", title_justify="left")
    table.add_column("package")
    table.add_column("version", overflow="fold")  # paths whole, never cut with an ellipsis
    for name, ver in status.items():
        table.add_row(name, ver or "[red]missing[/]")
    from prune_eval.shipped import URDF_PATH, WEIGHTS_PATH

    shipped = {"panda_pruner.urdf": URDF_PATH, "IK flow weights": WEIGHTS_PATH}
    for name, path in shipped.items():
        table.add_row(name, str(path) if path.exists() else "[red]missing[/]")
    out.print(table)
    missing = [n for n, v in status.items() if v is None]
    missing += [n for n, path in shipped.items() if not path.exists()]
    for extra in ("eval", "ray"):
        if extras.missing(extra):
            err.print(escape(f"the '{extra}' extra is not installed: pip install '{extras.DISTRIBUTION}[{extra}]'"))
    if strict and missing:
        err.print(f"[bold red]error:[/] missing: {', '.join(missing)}")
        raise typer.Exit(1)


@app.command("train-ik", epilog="**Examples**\n\nprune-eval train-ik -o runs/ik/flow.pt\n\n"
             "prune-eval train-ik --minutes 5 --steps 2000 -o /tmp/flow.pt\n\n"
             "prune-eval train-ik --minutes 55 -o prune_eval/assets/ikflow/panda_pruner_flow.pt --overwrite\n\n"
             "prune-eval train-ik --init runs/ik/flow.pt --lr 2e-4 --steps 20000 -o runs/ik/flow2.pt")
def train_ik(
    output: Path = typer.Option(Path("runs/ik/flow.pt"), "-o", "--output", help="Where the weights go (a .pt file); "
                                "the config goes beside it as .json and the loss log as .log.jsonl."),
    minutes: float = typer.Option(55.0, "--minutes", min=0.1, help="Wall-clock budget; training stops when it is spent."),
    steps: int = typer.Option(24000, "--steps", min=1, help="Optimizer steps (the learning-rate schedule spans them)."),
    batch: int = typer.Option(1024, "--batch", min=16, help="Forward-kinematics samples per step."),
    couplings: int = typer.Option(8, "--couplings", min=2, help="Affine coupling layers."),
    hidden: int = typer.Option(160, "--hidden", min=8, help="Units per hidden layer of each coupling's network."),
    seed: int = typer.Option(0, "--seed", help="Seed of the samples and the initial weights."),
    lr: float = typer.Option(5e-4, "--lr", min=1e-7, help="Initial learning rate (a cosine takes it to 5 % of this)."),
    init: Path = typer.Option(None, "--init", help="Continue from these weights (their couplings and hidden "
                              "units are kept) instead of starting from scratch."),
    threads: int = typer.Option(0, "--threads", min=0, help="torch CPU threads (0: torch's default)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace weights this command wrote earlier, with their card and log."),
) -> None:
    """Train the IK flow on forward-kinematics samples, from scratch or on from --init (uses a GPU when there is one)."""
    from dataclasses import asdict

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from prune_data.outputs import Kind, atomic_path, check_file_output, check_folder_takes_files, check_suffix
    from prune_eval.ik.flow import FlowConfig, load_flow, train_flow

    if output.parent.is_dir():
        check_file_output(output, Kind.IK_WEIGHTS, overwrite=overwrite, inputs=[init] if init else [])
    else:  # a new folder: nothing there to replace, only the name and a writable ancestor to check
        check_suffix(output, Kind.IK_WEIGHTS)
        check_folder_takes_files(output, make_parents=True)
    for sibling in (output.with_suffix(".json"), output.with_suffix(".log.jsonl")):
        if sibling.exists() and not overwrite:
            fail(f"{sibling}: exists (the weights' card and log go there); pass --overwrite to replace them")
    start = load_flow(init) if init is not None else None
    output.parent.mkdir(parents=True, exist_ok=True)
    if start is not None:
        couplings, hidden = start.config.couplings, start.config.hidden
    config = FlowConfig(couplings=couplings, hidden=hidden, batch=batch, steps=steps, minutes=minutes, seed=seed,
                        threads=threads, lr=lr)
    log_path = output.with_suffix(".log.jsonl")
    with Progress(TextColumn("training IK flow"), BarColumn(), TextColumn("step {task.completed}/{task.total}"),
                  TextColumn("loss {task.fields[loss]:.3f}"), TimeElapsedColumn(), console=err) as bar:
        task = bar.add_task("train", total=steps, loss=float("nan"))
        flow = train_flow(config, log_path=log_path, init=start,
                          progress=lambda step, loss, _: bar.update(task, completed=step, loss=loss))
    flow.save(output)
    with atomic_path(output.with_suffix(".json"), overwrite=True) as tmp:
        tmp.write_text(json.dumps({"config": asdict(config), "card": flow.card}, indent=2))
    out.print(f"trained {flow.card['steps']} steps in {flow.card['train_minutes']} min, loss {flow.card['final_loss']}: {output}")


@app.command("run", epilog="**Examples**\n\nprune-eval run --method holistic\n\n"
             "prune-eval run --method ompl-rrtc --dataset trees.lance@v1.0 --bases 0-3 --workers 2\n\n"
             "prune-eval run --method holistic --contact rigid\n\n"
             "prune-eval run --method holistic --set ik.mode=analytic --set planner.fallback=3\n\n"
             "prune-eval run --method holistic --executor ray --record all\n\n"
             "prune-eval run --resume runs/20261213-140000_holistic\n\n"
             "prune-eval run --resume runs/latest --workers 1")
def run_cmd(
    ctx: typer.Context,
    method: str = typer.Option("holistic", "--method", help="One of: " + ", ".join(
        ["ompl-rrtc", "ompl-rrtc-pbs", "vamp-rrtc", "vamp-rrtc-pbs", "ae1", "ae2", "holistic", "holistic-plus"])),
    dataset: str = typer.Option(None, "--dataset", help="PATH[@VERSION]; without it, the built-in example "
                                "(two simulated trees, made on first use and cached). The run pins the version it names."),
    trees: str = typer.Option("", "--trees", help="Comma-separated tree ids (default: all)."),
    bases: str = typer.Option("0-7", "--bases", help="Base poses, e.g. 0-7 or 0,3,5."),
    timeout: float = typer.Option(30.0, "--timeout", help="Planning time limit per trial, seconds."),
    workers: int = typer.Option(2, "--workers", help="Parallel trials."),
    executor: str = typer.Option("local", "--executor", help="local (processes) or ray."),
    ray_address: str = typer.Option(None, "--ray-address", help="Ray cluster address (default: a local Ray)."),
    record: str = typer.Option("failures", "--record", help="Trials in the recording: failures, all or none."),
    out_dir: Path = typer.Option(Path("runs"), "--out", help="Where run folders go."),
    max_cuts: int = typer.Option(0, "--max-cuts", help="At most this many cuts per tree (0: all)."),
    seed: int = typer.Option(0, "--seed", help="Run seed; each trial's seed derives from it."),
    ik_weights: Path = typer.Option(None, "--ik-weights", help="IK flow weights (default: the shipped ones)."),
    contact: str = typer.Option("wrench", "--contact", help="Contact rule of execution: wrench (the real robot's: "
                                "pliable branches may be pushed until the external force passes 20 N) or rigid "
                                "(every touch but the jaw on the cut branch is a collision)."),
    settings: list[str] = typer.Option([], "--set", help="A method setting, stage.setting=VALUE, repeatable "
                                       "(e.g. ik.mode=analytic, precheck.mode=exact, executor.reobserve=false); "
                                       "the stages and their settings are in docs/evaluation.md."),
    resume: Path = typer.Option(None, "--resume", help="Finish an interrupted run folder (or runs/latest) as its "
                                "config.json says; only --workers, --executor and --ray-address may be given with it."),
    force: bool = typer.Option(False, "--force", help="With --resume: go on although the code or the method differs "
                               "from the run's (recorded in its config.json)."),
) -> None:
    """Run a method over every (tree, base pose, cut) of a dataset version; results, recording, runs/latest."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from prune_eval.runner import ALLOWED_ON_RESUME, RunConfig, parse_bases, parse_settings
    from prune_eval.runner import resume as resume_run
    from prune_eval.runner import run as start_run

    given = [name for name in ctx.params if getattr(ctx.get_parameter_source(name), "name", "") == "COMMANDLINE"]
    if resume is not None:
        refused = [n for n in given if n not in (*ALLOWED_ON_RESUME, "resume", "force")]
        if refused:
            flag = {p.name: p.opts[0] for p in ctx.command.params}
            fail(f"--resume continues {resume} as its config.json says; drop "
                 f"{', '.join(flag[n] for n in refused)} (or start a new run)")
        changes = {n: ctx.params[n] for n in given if n in ALLOWED_ON_RESUME}
    else:
        if force:
            fail("--force goes with --resume only")
        # every setting is checked before the example dataset is made or any trial runs
        config = RunConfig(method=method, dataset=dataset or "example", trees=tuple(t for t in trees.split(",") if t),
                           bases=parse_bases(bases), timeout_s=timeout, workers=workers, executor=executor,
                           ray_address=ray_address, record=record, out=str(out_dir), seed=seed,
                           max_cuts=max_cuts, ik_weights=str(ik_weights) if ik_weights else None, contact=contact,
                           overrides=parse_settings(settings))
        if ik_weights is not None and not ik_weights.is_file():
            fail(f"{ik_weights}: no such IK weights file")
    notices: list[str] = []
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("success {task.fields[success]}"), TimeElapsedColumn(), console=err) as bar:
        task = bar.add_task("trials", total=None, success=0)

        def progress(stats: dict) -> None:
            bar.update(task, completed=stats["done"], total=stats["total"], success=stats["success"])

        if resume is not None:
            run_dir = resume_run(resume, progress=progress, force=force, notices=notices, **changes)
        else:
            if dataset is None:
                from prune_eval.trees import example_dataset

                bar.update(task, description="making the example dataset (once)")
                config = dataclasses.replace(config, dataset=example_dataset())
                bar.update(task, description="trials")
            run_dir = start_run(config, progress=progress)
    for notice in notices:
        err.print(f"[yellow]warning:[/] {notice}", highlight=False, soft_wrap=True)
    import pandas as pd

    df = pd.read_parquet(run_dir / "results.parquet")
    reach = df[df["reachable"]]
    errors = int((df["failure"] == "error").sum())
    out.print(f"{run_dir}: {len(df)} trials, {len(reach)} reachable; planning success "
              f"{reach['planning_success'].mean():.2f}, overall success {reach['overall_success'].mean():.2f}"
              + (f"; {errors} trials raised an error (failure 'error', see results.parquet)" if errors else ""))


@app.command("view", epilog="**Examples**\n\nprune-eval view runs/latest\n\nprune-eval view runs/latest --trial 12\n\n"
             "prune-eval view runs/latest --trial 12 --print")
def view_cmd(
    run_dir: Path = typer.Argument(..., help="A run folder."),
    trial: int = typer.Option(None, "--trial", min=0, help="Open at this trial index [default: the first failed trial]."),
    print_only: bool = typer.Option(False, "--print", help="Print the viewer commands instead of starting the viewer."),
) -> None:
    """Open the run's recording in the rerun viewer at a trial (or, without a display, print the
    commands that open it, in a window or in a browser)."""
    import os
    import shlex
    import subprocess
    import sys

    rrd = run_dir / "recording.rrd"
    if not rrd.exists():
        fail(f"{run_dir}: no recording.rrd (was the run made with --record none?)")
    rerun = Path(sys.executable).parent / "rerun"
    cmd = [str(rerun), str(rrd)]
    if trial is not None:
        from prune_data.cli_console import state_dir
        from prune_eval.record import text_logs
        from prune_eval.runner import write_run_recording

        logs = text_logs(rrd)
        match = [t for t in logs if t.startswith(f"trial {trial}:")]
        if not match:
            fail(f"{rrd}: no trial {trial} in the recording (it holds {len(logs)} trials)")
        typer.echo(match[0])
        # the run's recording again, made to open at the trial, in the tool's own folder (never the run's)
        at = state_dir() / "view" / f"{run_dir.resolve().name}_trial{trial}.rrd"
        at.parent.mkdir(parents=True, exist_ok=True)
        write_run_recording(run_dir.resolve(), at, open_at=trial)
        cmd = [str(rerun), str(at)]
    headless = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if print_only or headless or not rerun.exists():
        typer.echo(f"in a window:  {shlex.join(cmd)}")
        typer.echo(f"in a browser: {shlex.join([cmd[0], '--serve-web', '--bind', '127.0.0.1', *cmd[1:]])}"
                   "   # then open http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy")
        return
    subprocess.run(cmd, check=False)


@app.command("report", epilog="**Examples**\n\nprune-eval report runs/latest -o reports/now\n\n"
             "prune-eval report runs/*_holistic runs/*_ompl-rrtc -o reports/compare --overwrite")
def report_cmd(
    runs: list[Path] = typer.Argument(..., help="Run folders."),
    output: Path = typer.Option(Path("reports/latest"), "-o", "--output", help="Report folder."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an earlier report of this command (never a folder holding a run)."),
) -> None:
    """The comparison figure, the failure diagnosis and a Markdown/HTML report from one or more runs."""
    from prune_eval.errors import PruneEvalError
    from prune_eval.report import write_report

    try:
        summary = write_report(runs, output, overwrite=overwrite)
    except PruneEvalError as exc:
        fail(exc)
    table = Table(title=f"report: {output} (reachable trials pooled per row)")
    for col in ("method", "trials", "planning success", "overall success", "median planning s"):
        table.add_column(col)
    for m, row in summary.items():
        table.add_row(m, str(row["trials"]), f"{row['planning_success']:.2f}", f"{row['overall_success']:.2f}",
                      f"{row['planning_time_median_s']:.3f}")
    out.print(table)
