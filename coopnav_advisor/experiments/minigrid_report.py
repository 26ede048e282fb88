"""Collect MiniGrid crossing runs into ``results/minigrid/``: small files, table beside the paper, plot.

    python -m coopnav_advisor.experiments.minigrid_report [--runs-dir runs/minigrid] [--results-dir results/minigrid]

Copies each run's small files (config.json, metrics.csv, eval.csv, summary.json) from
``runs-dir/<name>/`` to ``results-dir/runs/<name>/`` and writes ``summary.csv``, ``table.md``
(final evaluation reward per task and method, mean over seeds, next to the paper's Table A.5)
and ``learning_curves.png`` (one panel per task: each method's training reward of finished
episodes, smoothed, as the mean over seeds with a min-max band, and each seed's final
evaluation as a dot). Runs stopped before their end (no ``summary.json``) are included with
their training curve and marked "stopped". (Formerly ``python -m coopnav_advisor.ppo.minigrid_report``.)
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Sequence

import numpy as np

from coopnav_advisor.experiments.grid_suite import SMALL_FILES
from coopnav_advisor.experiments.paper import TABLE_A5

#: Paper, Table A.5 (expected max validation reward over 10 random hyperparameter draws, ~1M steps).
#: (Printed with :g, so 0.0 reads 0 as the paper prints it.)
PAPER_TABLE_A5 = {task: dict(TABLE_A5[task]) for task in TABLE_A5 if task != "poisoned_doors"}
METHOD_ORDER = ("advisor", "ppo", "bc", "dagger", "bc_then_ppo")


def collect(runs_dir: str, results_dir: str) -> list[dict]:
    """Copy finished runs' small files and return their summaries (with config and curves)."""
    rows = []
    for config_path in sorted(Path(runs_dir).glob("*/config.json")):
        src = config_path.parent
        dest = Path(results_dir) / "runs" / src.name
        dest.mkdir(parents=True, exist_ok=True)
        for name in SMALL_FILES:
            if (src / name).is_file():
                shutil.copy2(src / name, dest / name)
        config = json.loads(config_path.read_text())
        metrics = list(csv.DictReader(open(src / "metrics.csv")))
        if (src / "summary.json").is_file():
            summary = json.loads((src / "summary.json").read_text())
        else:  # stopped before the end: no final evaluation; use its last periodic one, if any
            last = metrics[-1] if metrics else {"step": 0, "wall_time": 0}
            evals = list(csv.DictReader(open(src / "eval.csv"))) if (src / "eval.csv").is_file() else []
            summary = {"name": src.name, "task": config["task"], "method": config["method"], "seed": config["seed"],
                       "steps": int(last["step"]), "wall_time": float(last["wall_time"]), "mean_return": float("nan"),
                       "success_rate": float("nan"), "stopped": True}
            if evals:
                summary.update(mean_return=float(evals[-1]["mean_return"]),
                               success_rate=float(evals[-1]["success_rate"]), eval_step=int(evals[-1]["step"]))
        summary["config"], summary["metrics"] = config, metrics
        rewards = [(int(m["step"]), float(m["mean_reward"])) for m in metrics if m["mean_reward"] != ""]
        tail = [r for step, r in rewards if step > summary["steps"] - 50_000]
        summary["train_reward_last_50k"] = float(np.mean(tail)) if tail else float("nan")
        rows.append(summary)
    return rows


def _mean_or_nan(values) -> float:
    values = np.asarray(values, dtype=float)
    return float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")


def _smoothed_curves(runs: list[dict], window: int = 50_000, points: int = 200):
    """Each run's training reward, a running mean over ``window`` steps, on one common step grid.

    Returns (grid, curves (runs, points)), or (None, None) when no run has a finished episode. The
    grid spans every run's steps; a run contributes NaN beyond its last update and wherever its
    window holds no finished episode (so a stopped seed never cuts the others' curves short).
    """
    series = []
    for r in runs:
        m = [row for row in r["metrics"] if row["mean_reward"] != ""]
        if m:
            series.append((np.array([int(row["step"]) for row in m]), np.array([float(row["mean_reward"]) for row in m]),
                           int(r["metrics"][-1]["step"])))
    if not series:
        return None, None
    grid = np.linspace(min(steps[0] for steps, _, _ in series), max(last for _, _, last in series), points)
    curves = []
    for steps, rewards, last in series:
        cum = np.concatenate([[0.0], np.cumsum(rewards)])
        lo = np.searchsorted(steps, grid - window, side="right")
        hi = np.searchsorted(steps, grid, side="right")
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(hi > lo, (cum[hi] - cum[lo]) / (hi - lo), np.nan)
        mean[grid > last] = np.nan
        curves.append(mean)
    return grid, np.array(curves)

def report(runs_dir: str = "runs/minigrid", results_dir: str = "results/minigrid") -> str:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    rows = collect(runs_dir, results_dir)
    if not rows:
        raise FileNotFoundError(f"no finished runs under {runs_dir}")
    out = Path(results_dir)
    fields = ["name", "task", "method", "seed", "steps", "total_steps", "lr", "alpha", "mean_return", "success_rate",
              "mean_episode_length", "eval_step", "train_reward_last_50k", "wall_time", "steps_per_second"]
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fields, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({**r, **{k: r["config"][k] for k in ("lr", "alpha", "total_steps")}})

    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["task"], r["method"])].append(r)
    order = {m: k for k, m in enumerate(METHOD_ORDER)}
    keys = sorted(groups, key=lambda k: (k[0], order.get(k[1], 99), k[1]))
    lines = ["| task | method | seeds | steps trained | final eval reward (mean ± sd) | eval success rate "
             "| training reward, last 50k steps | training reward at the task's common budget "
             "| paper Table A.5 | wall time per run (min) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    budget = {task: min(r["steps"] for r in rows if r["task"] == task) for task in {r["task"] for r in rows}}

    def window(r: dict, end: int) -> float:  # mean training reward of updates in (end - 50k, end]
        vals = [float(m["mean_reward"]) for m in r["metrics"]
                if m["mean_reward"] != "" and end - 50_000 < int(m["step"]) <= end]
        return float(np.mean(vals)) if vals else float("nan")

    for task, method in keys:
        g = groups[(task, method)]
        rets = np.array([r["mean_return"] for r in g])
        paper = PAPER_TABLE_A5.get(task, {}).get(method)
        paper = "" if paper is None else f"{paper:g}"
        steps = ", ".join(f"{r['steps']:,}" + (" (stopped)" if r.get("stopped") else "") for r in g)
        final = "not evaluated (stopped)" if np.isnan(rets).all() else f"{np.nanmean(rets):.3f} ± {np.nanstd(rets):.3f}"
        at = sorted({r["eval_step"] for r in g if "eval_step" in r})
        if at:
            final += " (eval at " + ", ".join(f"{s:,}" for s in at) + " steps)"
        lines.append(f"| {task} | {method} | {len(g)} | {steps} | {final} | "
                     f"{_mean_or_nan([r['success_rate'] for r in g]):.2f} | "
                     f"{np.nanmean([r['train_reward_last_50k'] for r in g]):.3f} | "
                     f"{np.nanmean([window(r, budget[task]) for r in g]):.3f} (steps {budget[task] - 50_000:,}"
                     f"-{budget[task]:,}) | {paper} | "
                     f"{np.mean([r['wall_time'] for r in g]) / 60:.1f} |")
    table = "\n".join(lines)
    (out / "table.md").write_text(table + "\n")

    tasks = sorted({k[0] for k in keys})
    fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 4.2), squeeze=False)
    colours = dict(zip(METHOD_ORDER, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for ax, task in zip(axes[0], tasks):
        for t, method in keys:
            if t != task:
                continue
            grid, curves = _smoothed_curves(groups[(t, method)])
            if grid is None:
                continue
            colour = colours.get(method)
            with warnings.catch_warnings():  # grid points where no run has data stay NaN (a gap)
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, low, high = np.nanmean(curves, 0), np.nanmin(curves, 0), np.nanmax(curves, 0)
            paper = PAPER_TABLE_A5.get(task, {}).get(method)
            finals = np.array([r["mean_return"] for r in groups[(t, method)]])
            final = "stopped" if np.isnan(finals).all() else f"final eval {np.nanmean(finals):.2f}"
            label = f"{method} ({len(curves)} seed{'s' * (len(curves) > 1)}; {final}"
            label += f"; paper {paper:g})" if paper is not None else ")"
            ax.plot(grid, mean, color=colour, label=label)
            if len(curves) > 1:
                ax.fill_between(grid, low, high, color=colour, alpha=0.18, linewidth=0)
            for r in groups[(t, method)]:  # each seed's final (or, if stopped, last) evaluation
                if not np.isnan(r["mean_return"]):
                    at = r.get("eval_step", r["steps"])
                    ax.scatter([at], [r["mean_return"]], color=colour, s=14, zorder=3,
                               marker="x" if r.get("stopped") else "o")
        ax.set_title(task)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("training episode reward (mean over seeds)")
        ax.set_ylim(-0.02, 1.0)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper left")
    fig.text(0.5, 0.005, "lines: training reward of finished episodes, smoothed over 50k steps\n"
             "band: min-max over seeds; dots: each seed's final evaluation (x: last evaluation of a stopped run)", ha="center", fontsize=7)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(out / "learning_curves.png", dpi=110)
    plt.close(fig)
    return table


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m coopnav_advisor.experiments.minigrid_report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs-dir", default="runs/minigrid")
    parser.add_argument("--results-dir", default="results/minigrid")
    args = parser.parse_args(argv)
    print(report(args.runs_dir, args.results_dir))


if __name__ == "__main__":
    main()
