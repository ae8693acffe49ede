"""Reports over runs: the paper's comparison figure, its failure diagnosis, and Markdown/HTML tables.

Takes one or more run folders; gives in the output folder ``comparison.png`` (planning success
ratio, overall success ratio and planning time of successful trials; per method the mean, the
standard deviation over trees and every tree's value as a dot), ``failures.png`` (the paper's
Figure 9: the share of reachable trials per failure type), ``failed_trials.csv`` (every failed
reachable trial with the ``prune-eval view`` command that opens it), and ``report.md`` and a styled
``report.html`` with the provenance (date, dataset versions, seeds, IK precision and weights, git,
versions, machine), the per-method table with denominators, the failure shares, per-tree and
per-base-pose tables, the failed trials, and each run's config.

Ratios are over reachable trials only (DESIGN.md section 5). Methods appear in the paper's order,
then ours. Runs are pooled only where they share the method, the dataset version and the method
config: a method whose runs differ in either appears once per (dataset@version, config) with both
in its label. The tables pool the trials of a row; the figure's bars are means over trees, which
the tables give too (``*_mean_trees``).

Usage::

    write_report([Path("runs/latest")], Path("reports/now"))
"""

from __future__ import annotations

import hashlib
import html
import json
from pathlib import Path

import numpy as np
import pandas as pd

from prune_eval.errors import PruneEvalError
from prune_eval.methods import METHODS

FAILED_SHOWN = 50
"""Failed trials the report's pages list per method (``failed_trials.csv`` has them all)."""
POOLED_NOTE = ("'pooled' shares count the reachable trials of a row (numerator/denominator beside them); 'mean over "
               "trees' is the mean of the per-tree shares ± their SD, as the figure's bars and whiskers. A row pools "
               "runs of one method on one dataset version with one method config; a method whose runs differ in either "
               "has a row per (dataset@version, config).")
FAILURE_ORDER = ["no_ik", "no_valid_config", "invalid_start", "invalid_goal", "plan_timeout", "joint_limit",
                 "velocity_limit", "collision", "not_converged", "missed_cut", "error"]


def run_identity(config: dict) -> tuple[str, str, str]:
    """(method, dataset@version, method config hash) of a run's ``config.json``: what may be pooled."""
    from prune_eval.runner import _stored_ref

    digest = hashlib.sha256(json.dumps(config["method"], sort_keys=True).encode()).hexdigest()[:8]
    return config["run"]["method"], _stored_ref(config), digest


def contact_rule(config: dict) -> str:
    """The contact rule a run executed under (runs from before the rule existed: rigid)."""
    return (config["method"].get("contact") or {}).get("rule", "rigid")


def _labels(configs: list[dict]) -> list[str]:
    """Each run's row label: its method, then its contact rule where the runs hold more than one,
    then its dataset version and config where runs of that method and rule still differ."""
    ids = [run_identity(c) for c in configs]
    rules = [contact_rule(c) for c in configs]
    out = []
    for (method, ref, digest), rule in zip(ids, rules):
        base = f"{method} {rule}" if len(set(rules)) > 1 else method
        variants = {(r, d) for (m, r, d), ru in zip(ids, rules) if m == method and ru == rule}
        # the dataset's folder name keeps the label short; the runs table names the whole path
        short = f"{Path(ref.rsplit('@', 1)[0]).name}@{ref.rsplit('@', 1)[1]}"
        out.append(base if len(variants) == 1 else f"{base} ({short}, config {digest})")
    return out


def load_runs(run_dirs: list[Path]) -> tuple[pd.DataFrame, list[dict]]:
    """The runs' trials, with ``method`` set to each run's row label (see ``_labels``), and their configs."""
    frames, configs = [], []
    for d in run_dirs:
        d = Path(d)
        if not (d / "results.parquet").exists():
            raise PruneEvalError(f"{d}: no results.parquet (is it a finished run? `prune-eval run --resume {d}`)")
        try:
            frames.append(pd.read_parquet(d / "results.parquet"))
        except (OSError, ValueError) as exc:
            raise PruneEvalError(f"{d / 'results.parquet'}: unreadable ({type(exc).__name__}: {exc})") from exc
        try:
            configs.append(json.loads((d / "config.json").read_text()))
        except (OSError, ValueError) as exc:
            raise PruneEvalError(f"{d / 'config.json'}: unreadable ({type(exc).__name__}: {exc})") from exc
    for d, frame, label in zip(run_dirs, frames, _labels(configs), strict=True):
        frame["method"] = label
        frame["run_dir"] = str(d)
        frame["trial"] = np.arange(len(frame))  # the recording's trial index: both follow results.parquet's order
    return pd.concat(frames, ignore_index=True), configs


def _order(labels) -> list[str]:
    """Row labels in the paper's order of their methods, then ours, then any other."""
    names = list(METHODS)

    def key(label: str):
        method = label.split(" ")[0]
        return (names.index(method) if method in names else len(names), label)

    return sorted(set(labels), key=key)


def summarize(results: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per row (method) and per (method, tree): planning and overall success ratios and planning time.

    ``planning_success`` and ``overall_success`` pool the reachable trials of a row; the
    ``*_mean_trees`` columns are the means over its trees, which the comparison figure's bars show.
    """
    r = results[results["reachable"]].copy()
    per_tree = r.groupby(["method", "tree_id"]).agg(
        trials=("overall_success", "size"), planning_success=("planning_success", "mean"),
        overall_success=("overall_success", "mean")).reset_index()
    times = r[r["planning_success"]].groupby(["method", "tree_id"])["planning_time_s"].mean().rename("planning_time_s")
    per_tree = per_tree.merge(times.reset_index(), on=["method", "tree_id"], how="left")
    rows = []
    for m in _order(per_tree["method"].unique()):
        t = per_tree[per_tree["method"] == m]
        rm = r[r["method"] == m]
        ok_times = rm.loc[rm["planning_success"], "planning_time_s"]
        rows.append({
            "method": m, "trials": len(rm), "trees": len(t),
            "planning_success": rm["planning_success"].mean(), "planning_success_mean_trees": t["planning_success"].mean(),
            "planning_success_sd_trees": t["planning_success"].std(ddof=0),
            "overall_success": rm["overall_success"].mean(), "overall_success_mean_trees": t["overall_success"].mean(),
            "overall_success_sd_trees": t["overall_success"].std(ddof=0),
            "planning_time_median_s": ok_times.median() if len(ok_times) else np.nan,
            "planning_time_mean_s": ok_times.mean() if len(ok_times) else np.nan,
            "unreachable": int((results["method"] == m).sum() - len(rm)),
        })
    return pd.DataFrame(rows), per_tree


def failures(results: pd.DataFrame) -> pd.DataFrame:
    """Share of reachable trials per failure type, per method."""
    r = results[results["reachable"]]
    table = pd.crosstab(r["method"], r["failure"], normalize="index")
    for f in FAILURE_ORDER:
        if f not in table:
            table[f] = 0.0
    return table.reindex(_order(table.index))[FAILURE_ORDER]


def plot_comparison(summary: pd.DataFrame, per_tree: pd.DataFrame, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(summary["method"])
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    panels = [("planning_success", "planning success ratio"), ("overall_success", "overall success ratio"),
              ("planning_time_s", "planning time of successful trials (s)")]
    rng = np.random.default_rng(0)
    for ax, (col, title) in zip(axes, panels):
        for i, m in enumerate(methods):
            vals = per_tree.loc[per_tree["method"] == m, col].dropna().to_numpy()
            if len(vals) == 0:
                continue
            ax.bar(i, vals.mean(), yerr=vals.std(), color=f"C{i % 10}", alpha=0.55, capsize=4)
            ax.scatter(i + rng.uniform(-0.18, 0.18, len(vals)), vals, color="k", s=9, zorder=3)
        ax.set_xticks(range(len(methods)))
        ax.set_xticklabels(methods, rotation=35, ha="right", fontsize=8)
        ax.set_title(title, fontsize=10)
        if col != "planning_time_s":
            ax.set_ylim(0, 1.05)
        else:
            ax.set_yscale("log")
    fig.suptitle("Methods compared (bars: mean over trees, whiskers: SD over trees, dots: trees)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_failures(table: pd.DataFrame, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4))
    bottom = np.zeros(len(table))
    for k, f in enumerate(FAILURE_ORDER):
        ax.bar(range(len(table)), table[f].to_numpy(), bottom=bottom, label=f, color=f"C{k}")
        bottom += table[f].to_numpy()
    ax.set_xticks(range(len(table)))
    ax.set_xticklabels(table.index, rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("share of reachable trials")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8, ncol=4)
    ax.set_title("Failure diagnosis (planning: no_ik to plan_timeout; execution: joint_limit to missed_cut; error: the trial raised)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _md_table(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in df.iterrows():
        cells = [f"{v:.3f}" if isinstance(v, float) else str(v) for v in row]
        lines.append("| " + " | ".join(cells).replace("\n", " ") + " |")
    return "\n".join(lines)


def _share(ok: pd.Series) -> str:
    """``0.73 (41/56)``: a pooled share with its numerator and denominator."""
    return f"{ok.mean():.2f} ({int(ok.sum())}/{len(ok)})" if len(ok) else "-"


def method_table(results: pd.DataFrame, summary: pd.DataFrame) -> pd.DataFrame:
    """Per method, with denominators: trials, reachable ones, the pooled shares and the means over trees."""
    rows = []
    for _, s in summary.iterrows():
        rm = results[results["method"] == s["method"]]
        reach = rm[rm["reachable"]]
        rows.append({
            "method": s["method"], "trials": len(rm), "reachable": f"{len(reach)}/{len(rm)}",
            "planning success, pooled": _share(reach["planning_success"]),
            "overall success, pooled": _share(reach["overall_success"]),
            "planning success, mean over trees": f"{s['planning_success_mean_trees']:.2f} ± {s['planning_success_sd_trees']:.2f}",
            "overall success, mean over trees": f"{s['overall_success_mean_trees']:.2f} ± {s['overall_success_sd_trees']:.2f}",
            "trees": int(s["trees"]), "median planning s": s["planning_time_median_s"],
            # a cut the dataset defined off the true wood fails as missed_cut however it is executed
            "trials on cuts off the true wood": int((reach.get("cut_on_true_wood") == False).sum())  # noqa: E712
            if "cut_on_true_wood" in reach else "-",
        })
    return pd.DataFrame(rows)


def breakdown(results: pd.DataFrame, by: str) -> pd.DataFrame:
    """Per method and ``by`` (``tree_id`` or ``base_pose``): reachable out of all trials, the pooled
    shares of the reachable ones and their most common failure."""
    rows = []
    for (m, key), g in results.groupby(["method", by], sort=False):
        reach = g[g["reachable"]]
        failed = reach[~reach["overall_success"]]["failure"]
        top = failed.value_counts()
        rows.append({"method": m, by: key, "reachable": f"{len(reach)}/{len(g)}",
                     "planning success": _share(reach["planning_success"]),
                     "overall success": _share(reach["overall_success"]),
                     "most common failure": f"{top.index[0]} ({int(top.iloc[0])})" if len(top) else "-"})
    out = pd.DataFrame(rows)
    order = {m: i for i, m in enumerate(_order(results["method"].unique()))}
    return out.sort_values(["method", by], key=lambda c: c.map(order) if c.name == "method" else c).reset_index(drop=True)


def failed_trials(results: pd.DataFrame, configs: list[dict]) -> pd.DataFrame:
    """Every reachable trial that failed: where, why, and the command that opens it in the viewer
    (where the run recorded it)."""
    recorded = {run: c["run"]["record"] for run, c in zip(results["run_dir"].unique(), configs, strict=True)}
    f = results[results["reachable"] & ~results["overall_success"]]
    rows = []
    for _, r in f.iterrows():
        view = (f"prune-eval view {r['run_dir']} --trial {int(r['trial'])}" if recorded.get(r["run_dir"], "none") != "none"
                else "(run not recorded)")
        rows.append({"method": r["method"], "tree": r["tree_id"], "base": int(r["base_pose"]), "cut": int(r["cut_id"]),
                     "failure": r["failure"], "open in the viewer": view})
    return pd.DataFrame(rows, columns=["method", "tree", "base", "cut", "failure", "open in the viewer"])


def provenance(configs: list[dict]) -> pd.DataFrame:
    """What the report was made from: per run its date, dataset version, seed, IK precision and
    weights, git commit, versions and machine."""
    from datetime import datetime

    rows = []
    for c in configs:
        v = c.get("versions") or {}
        rows.append({"run": c["run"]["method"], "started": c.get("started", ""), "dataset": c.get("dataset_ref", ""),
                     "seed": c.get("seed", ""), "IK precision": c.get("ik_flow_precision", ""),
                     "IK weights": (c.get("ik_weights_sha256") or "")[:12] or "(not recorded)",
                     "git": (c.get("git_sha") or "")[:10], "machine": c.get("machine", "(not recorded)"),
                     "versions": ", ".join(f"{k} {val}" for k, val in v.items() if val)})
    table = pd.DataFrame(rows)
    table.attrs["generated"] = datetime.now().isoformat(timespec="seconds")
    # the versions once when every run shares them (the usual case), else per run
    if table["versions"].nunique() == 1:
        table.attrs["versions"] = table["versions"].iloc[0]
        table = table.drop(columns="versions")
    return table


CSS = """body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:0 auto;padding:1rem 1.5rem;max-width:1400px;
color:#1d2433;line-height:1.45}h1{font-size:1.6rem}h2{font-size:1.25rem;margin-top:2rem;border-bottom:1px solid #d9dee8}
p.note{color:#4a5468;font-size:.92rem}img{max-width:100%;height:auto}div.scroll{overflow-x:auto;margin:.5rem 0 1rem}
table{border-collapse:collapse;font-size:.86rem;white-space:nowrap}th,td{border:1px solid #d9dee8;padding:.25rem .55rem;
text-align:right}th{background:#eef1f6;position:sticky;top:0}td:first-child,th:first-child{text-align:left}
tr:nth-child(even) td{background:#f7f8fb}code,pre{font-size:.82rem}pre{background:#f4f6fa;padding:.6rem;overflow-x:auto}
@media (max-width:900px){body{padding:.6rem}table{font-size:.78rem}}"""


def _html_table(df: pd.DataFrame) -> str:
    return f"<div class='scroll'>{df.to_html(index=False, float_format='%.3f', border=0, escape=True)}</div>"


def write_report(run_dirs: list[Path], out_dir: Path, *, overwrite: bool = False) -> dict:
    """Write the figures and the Markdown and HTML report; returns the summary as a dict per method.

    ``out_dir`` is made whole or not at all; ``overwrite`` replaces only an earlier report
    (:mod:`prune_data.outputs`), never a folder that holds one of the runs.
    """
    from prune_data.outputs import Kind, check_dir_output, staged_dir

    out_dir = Path(out_dir)
    check_dir_output(out_dir, Kind.REPORT, overwrite=overwrite, inputs=run_dirs)
    results, configs = load_runs(run_dirs)
    if results.empty:
        raise PruneEvalError(f"{', '.join(map(str, run_dirs))}: the runs hold no trials")
    with staged_dir(out_dir, Kind.REPORT, overwrite=overwrite, inputs=run_dirs) as stage:
        return _write_report_into(stage, run_dirs, results, configs)


CONTACT_PARTS = ["pliable_branch", "rigid_wood", "ground", "stand", "self"]


def contacts_table(results: pd.DataFrame) -> pd.DataFrame:
    """Per method: the executed trials, those that touched something, the collisions by what they
    touched, and the largest external force of the trials that pushed a pliable branch (median and
    maximum, N). Runs from before the contact rule have no contact columns and show blanks."""
    rows = []
    for m in _order(results["method"].unique()):
        r = results[(results["method"] == m) & results["execution_time_s"].notna()]
        part = r["touched_part"] if "touched_part" in r else pd.Series(np.nan, index=r.index)
        force = r["max_contact_force_n"] if "max_contact_force_n" in r else pd.Series(np.nan, index=r.index)
        collided = r["failure"] == "collision"
        row = {"method": m, "executed": len(r), "touched": int((part.notna() & (part != "none")).sum())}
        for p in CONTACT_PARTS:
            row[f"collisions on {p}"] = int((collided & (part == p)).sum())
        pushed = force[(part == "pliable_branch") | (force > 0)]
        row["pushing trials"] = len(pushed)
        row["median max force N"] = round(float(pushed.median()), 2) if len(pushed) else np.nan
        row["max force N"] = round(float(pushed.max()), 2) if len(pushed) else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


STAGE_TIMES = (("ik_time_s", "IK"), ("cost_time_s", "cost"), ("precheck_time_s", "pre-check"),
               ("planner_time_s", "planner"), ("planning_time_s", "planning, all"), ("execution_wall_s", "execution"))
"""The stage times of ``results.parquet`` and their headings in the report."""


def stage_times_table(results: pd.DataFrame) -> pd.DataFrame:
    """Per method: the median wall seconds of each stage over the reachable trials (execution: over
    the executed ones), and the mean share of planning time the IK, cost, pre-check and planner
    stages take. Runs from before the stage times show blanks."""
    rows = []
    for m in _order(results["method"].unique()):
        r = results[(results["method"] == m) & results["reachable"]]
        row = {"method": m, "trials": len(r)}
        for col, name in STAGE_TIMES:
            t = r[col] if col in r else pd.Series(np.nan, index=r.index)
            row[f"{name} median s"] = round(float(t.median()), 4) if t.notna().any() else np.nan
        if "ik_time_s" in r and r["planning_time_s"].gt(0).any():
            planned = r[r["planning_time_s"] > 0]
            for col, name in STAGE_TIMES[:4]:
                row[f"{name} share"] = round(float((planned[col] / planned["planning_time_s"]).mean()), 3)
        rows.append(row)
    return pd.DataFrame(rows)


def _write_report_into(out_dir: Path, run_dirs: list[Path], results: pd.DataFrame, configs: list[dict]) -> dict:
    summary, per_tree = summarize(results)
    fail = failures(results)
    plot_comparison(summary, per_tree, out_dir / "comparison.png")
    plot_failures(fail, out_dir / "failures.png")
    runs_table = pd.DataFrame([{
        "run": Path(d).resolve().name, "method": label, "dataset": c["dataset"],
        "version": c["dataset_version"], "method config": run_identity(c)[2], "contact": contact_rule(c),
        "bases": ",".join(map(str, c["run"]["bases"])),
        "timeout_s": c["run"]["timeout_s"], "seconds": c.get("seconds", ""), "git": (c.get("git_sha") or "")[:10],
    } for d, c, label in zip(run_dirs, configs, _labels(configs), strict=True)])
    methods = method_table(results, summary)
    trees, bases = breakdown(results, "tree_id"), breakdown(results, "base_pose")
    failed = failed_trials(results, configs)
    failed.to_csv(out_dir / "failed_trials.csv", index=False)
    prov = provenance(configs)
    fail_table = fail.reset_index()
    fail_table.columns.name = None  # crosstab's axis name would head the method column
    counts = results[results["reachable"]].groupby("method").size()
    fail_table.insert(1, "reachable trials", fail_table["method"].map(counts).fillna(0).astype(int))
    shown = failed.groupby("method").head(FAILED_SHOWN)
    sections = [
        ("Provenance", f"Report made {prov.attrs['generated']} from {len(configs)} run{'s' if len(configs) > 1 else ''}"
         + (f"; versions: {prov.attrs['versions']}." if "versions" in prov.attrs else "."), prov, None),
        ("Per method", POOLED_NOTE, methods, "comparison.png"),
        ("Failures", "Share of each method's reachable trials that failed in each way (the denominator is the "
         "second column).", fail_table, "failures.png"),
        ("Contacts", "Executed trials (planning succeeded), those that touched anything but the branch being cut "
         "near the cut, their collisions by what was touched, and the largest external force of the trials "
         "that pushed a pliable branch (the wrench rule stops the robot above 20 N; docs/evaluation.md).",
         contacts_table(results), None),
        ("Time per stage", "Median wall seconds of each stage of a trial (IK, cost and pre-check over all its "
         "searches; planning, all: from the clock's start to a plan, the timeout's measure; execution: the "
         "simulation, over the executed trials), and the mean share of planning time each stage takes.",
         stage_times_table(results), None),
        ("Per tree", "Reachable out of all trials, and the shares of the reachable ones, pooled per tree.", trees, None),
        ("Per base pose", "As per tree, per base pose: a base pose where the start collides shows here.", bases, None),
        ("Failed trials", f"Each failed reachable trial, with the command that opens it in the viewer; at most "
         f"{FAILED_SHOWN} per method here, all {len(failed)} in failed_trials.csv.", shown, None),
        ("Runs", "", runs_table, None),
    ]
    md = ["# Pruning evaluation report", ""]
    body = ["<h1>Pruning evaluation report</h1>"]
    for title, note, table, image in sections:
        md += [f"## {title}", "", note, ""] + ([f"![{title}]({image})", ""] if image else []) + [_md_table(table), ""]
        body += [f"<h2>{html.escape(title)}</h2>", f"<p class='note'>{html.escape(note)}</p>" if note else "",
                 f"<img src='{image}' alt='{html.escape(title)}'>" if image else "", _html_table(table)]
    md += ["## Method configs", ""]
    body.append("<h2>Method configs</h2>")
    for c in configs:
        md += [f"### {c['run']['method']}", "", "```json", json.dumps(c["method"], indent=1), "```", ""]
        body.append(f"<h3>{html.escape(c['run']['method'])}</h3><pre>{html.escape(json.dumps(c['method'], indent=1))}</pre>")
    (out_dir / "report.md").write_text("\n".join(md))
    (out_dir / "report.html").write_text(
        "<!doctype html><html lang='en'><head><meta charset='utf-8'><meta name='viewport' "
        "content='width=device-width, initial-scale=1'><title>prune-eval report</title>"
        f"<style>{CSS}</style></head><body>{''.join(body)}</body></html>")
    return {row["method"]: row for row in summary.to_dict("records")}
