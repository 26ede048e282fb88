"""Reproduction suites for the grid tasks: run them one after another and summarise them.

    python -m coopnav_advisor.experiments.grid_suite run poisoned_doors --methods advisor bc dagger ppo --seeds 0 1 2
    python -m coopnav_advisor.experiments.grid_suite run lighthouse --methods advisor bc dagger --seeds 0 1 2 3 4 \
        --radii 1 5 9 15
    python -m coopnav_advisor.experiments.grid_suite run lighthouse --methods advisor bc --seeds 0 1 2 --radii 1 \
        --expert-view-radius 15
    python -m coopnav_advisor.experiments.grid_suite report poisoned_doors   # or lighthouse

Runs are trained in-process, sequentially, into ``runs/`` (checkpoints stay there); a run whose
``summary.json`` exists is skipped. Each finished run's small files (config.json, metrics.csv,
eval.csv, summary.json) are copied to ``results/<task>/runs/<name>/``; ``report`` writes
``results/<task>/summary.csv``, ``table.md`` and ``learning_curves.png`` from those copies.

These are the fixed-setting suites behind ``results/poisoned_doors`` and ``results/lighthouse``
(formerly ``python -m coopnav_advisor.ppo.sweep``). Random hyperparameter search, the paper's
protocol, is ``advisor-sweep`` with a spec.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from collections import defaultdict
from pathlib import Path
from typing import Sequence

import numpy as np

from coopnav_advisor.ppo.config import TrainConfig
from coopnav_advisor.ppo.routines import METHODS

SMALL_FILES = ("config.json", "metrics.csv", "eval.csv", "summary.json")


def run_suite(task: str, methods: Sequence[str], seeds: Sequence[int], radii: Sequence[int] = (1,),
              expert_view_radius: int | None = None, out_dir: str = "runs", results_dir: str = "results",
              total_steps: int = 300_000, extra: dict | None = None) -> None:
    """Train every (radius, method, seed) combination that has no summary yet."""
    from coopnav_advisor.ppo import train

    for radius in radii if task == "lighthouse" else (None,):
        for method in methods:
            for seed in seeds:
                kwargs = dict(task=task, method=method, seed=seed, total_steps=total_steps, out_dir=out_dir,
                              progress=False, **(extra or {}))
                if radius is not None:
                    kwargs.update(view_radius=radius, expert_view_radius=expert_view_radius or radius)
                cfg = TrainConfig(**kwargs).resolved()
                run_dir = Path(out_dir) / cfg.name
                if not (run_dir / "summary.json").is_file():
                    summary = train(cfg)
                    print(json.dumps(summary), flush=True)
                dest = Path(results_dir) / task / "runs" / cfg.name
                dest.mkdir(parents=True, exist_ok=True)
                for name in SMALL_FILES:
                    shutil.copy2(run_dir / name, dest / name)


def _load(results_dir: str, task: str) -> list[dict]:
    rows = []
    for path in sorted((Path(results_dir) / task / "runs").glob("*/summary.json")):
        summary = json.loads(path.read_text())
        config = json.loads((path.parent / "config.json").read_text())
        summary["config"] = config
        summary["eval_curve"] = list(csv.DictReader(open(path.parent / "eval.csv")))
        rows.append(summary)
    return rows


def report(task: str, results_dir: str = "results") -> str:
    """Write summary.csv, table.md and learning_curves.png under ``results/<task>``; return the markdown table."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    rows = _load(results_dir, task)
    if not rows:
        raise FileNotFoundError(f"no runs under {results_dir}/{task}/runs")
    out = Path(results_dir) / task
    fields = ["name", "method", "seed", "view_radius", "expert_view_radius", "lr", "alpha", "steps",
              "mean_return", "mean_episode_length", "success_rate", "expert_mean_episode_length",
              "wall_time", "steps_per_second"]
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fields, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({**r, **{k: r["config"][k] for k in ("view_radius", "expert_view_radius", "lr", "alpha")}})

    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        c = r["config"]
        key = (c["view_radius"], c["expert_view_radius"], r["method"]) if task == "lighthouse" else (r["method"],)
        groups[key].append(r)
    order = {m: k for k, m in enumerate(METHODS)}
    keys = sorted(groups, key=lambda k: (*k[:-1], order[k[-1]]))
    lines = []
    if task == "lighthouse":
        lines += ["| i | j | method | seeds | within 5% of f^i teacher | mean episode length (mean ± sd) "
                  "| f^i teacher length | f^j teacher length | success rate |", "|---|---|---|---|---|---|---|---|---|"]
        for k in keys:
            g = groups[k]
            ref = g[0]["student_view_expert_mean_episode_length"]
            lengths = np.array([r["mean_episode_length"] for r in g])
            ok = int((lengths <= 1.05 * ref).sum())
            lines.append(f"| {k[0]} | {k[1]} | {k[2]} | {len(g)} | {ok}/{len(g)} ({ok / len(g):.0%}) | "
                         f"{lengths.mean():.1f} ± {lengths.std():.1f} | {ref:.1f} | "
                         f"{g[0]['expert_mean_episode_length']:.1f} | {np.mean([r['success_rate'] for r in g]):.3f} |")
    else:
        lines += ["| method | seeds | final mean reward (mean ± sd) | per seed | lr | alpha |", "|---|---|---|---|---|---|"]
        for k in keys:
            g = groups[k]
            rets = np.array([r["mean_return"] for r in g])
            lines.append(f"| {k[0]} | {len(g)} | {rets.mean():.3f} ± {rets.std():.3f} | "
                         f"{', '.join(f'{x:.2f}' for x in rets)} | {g[0]['config']['lr']} | {g[0]['config']['alpha']} |")
    table = "\n".join(lines)
    (out / "table.md").write_text(table + "\n")

    # learning curves: evaluation mean over seeds, one panel per (i, j) for lighthouse
    panels = sorted({k[:-1] for k in keys})
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.6), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        for k in keys:
            if k[:-1] != panel:
                continue
            curves = [r["eval_curve"] for r in groups[k]]
            n = min(len(c) for c in curves)
            steps = [int(curves[0][t]["step"]) for t in range(n)]
            metric = "mean_episode_length" if task == "lighthouse" else "mean_return"
            vals = np.array([[float(c[t][metric]) for t in range(n)] for c in curves])
            color = f"C{order[k[-1]]}"  # one colour per method across panels and tasks
            ax.plot(steps, vals.mean(0), label=k[-1], color=color)
            ax.fill_between(steps, vals.min(0), vals.max(0), alpha=0.15, color=color)
        if task == "lighthouse":
            ax.set_title(f"2D-Lighthouse i={panel[0]}, j={panel[1]}")
            ax.set_ylabel("eval mean episode length")
            ax.set_yscale("log")
        else:
            ax.set_title("PoisonedDoors")
            ax.set_ylabel("eval mean reward")
        ax.set_xlabel("environment steps")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=110)
    plt.close(fig)
    return table


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m coopnav_advisor.experiments.grid_suite", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run")
    run.add_argument("task", choices=("poisoned_doors", "lighthouse"))
    run.add_argument("--methods", nargs="+", choices=METHODS, required=True)
    run.add_argument("--seeds", nargs="+", type=int, required=True)
    run.add_argument("--radii", nargs="+", type=int, default=[1])
    run.add_argument("--expert-view-radius", type=int, default=None)
    run.add_argument("--total-steps", type=int, default=300_000)
    run.add_argument("--alpha", type=float, default=None, help="override the task's default alpha")
    run.add_argument("--lr", type=float, default=None, help="override the task's default learning rate")
    run.add_argument("--out-dir", default="runs")
    run.add_argument("--results-dir", default="results")
    rep = sub.add_parser("report")
    rep.add_argument("task", choices=("poisoned_doors", "lighthouse"))
    rep.add_argument("--results-dir", default="results")
    args = parser.parse_args(argv)
    if args.command == "run":
        extra = {k: getattr(args, k) for k in ("alpha", "lr") if getattr(args, k) is not None}
        run_suite(args.task, args.methods, args.seeds, args.radii, args.expert_view_radius, args.out_dir,
                  args.results_dir, args.total_steps, extra)
    else:
        print(report(args.task, args.results_dir))


if __name__ == "__main__":
    main()
