"""The report of a 2D-Lighthouse sweep: appendix Table A.1 and a Fig. A.3-style box plot.

Table A.1 asks how often a routine trained for 300k steps ends *near optimal*. The optimum is the
released code's optimal mean episode length of an f^i agent,
``grid.lighthouse.optimal_mean_episode_length`` (which the released teacher attains exactly).
"Near" is the released code's test, not the appendix's wording: a run is near optimal when its
tested mean episode length is below 1.1 x the optimum (the appendix says "within 5%"; the share
within 5% is reported too). Written by ``advisor-sweep report DIR`` for a sweep whose every trial
is a Lighthouse one:

- ``table_a1.md``: one row per routine, one column per (i, j); a cell is the share of the
  routine's runs near optimal, with its run count and a 95% Wilson interval, and the paper's share
  beside it where Table A.1 has one (j = i only); then the same table for "within 5%".
- ``table_a1.csv``: one row per cell: both shares, their intervals, the optimum, and the mean and
  sd of the final episode lengths.
- ``episode_lengths.png``: the final episode length of every run, a box per routine at each
  (i, j), log scale, the optimum as a dashed line.

Only finished trials count; a cell lists how many it has.

``eval_sampling`` (``advisor-sweep report DIR --eval-sampling per_run``) tests every finished run's
final checkpoint again, on the same validation episodes, with that evaluation sampling
(``ppo.ppo.sampling_seed``), and counts those lengths instead of the runs' own last evaluations. Its
use: a sweep trained with the shared sampling stream, counted with one stream per run, so that
its runs pass or fail independently (on one stream, near-deterministic students get stuck on the
same episodes together; the released tester shares one stream across its runs, with the same
chance per run). Training does not depend on the evaluation's samples, so this is what the same
sweep run with ``eval_sampling = "per_run"`` would report. The tests are kept in
``DIR/final_tests_<eval_sampling>.csv`` as they finish, each with the sampling seed it used; a
rerun reads back the rows whose seed is still the one ``sampling_seed`` gives.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coopnav_advisor.experiments.paper import ROUTINE_LABELS, TABLE_A1
from coopnav_advisor.experiments.report import _color, _routine_order
from coopnav_advisor.experiments.sweep import TRIALS_CSV, SweepError, load_plan

__all__ = ["lighthouse_report", "load_final_lengths", "retest_final_checkpoints", "cell_rows", "wilson_interval",
           "NEAR_OPTIMAL", "WITHIN_5_PERCENT"]

#: The released code's "reached near optimal": a tested mean episode length below this times the optimum.
NEAR_OPTIMAL = 1.1
#: The appendix's wording of the same test ("within 5% of optimal").
WITHIN_5_PERCENT = 1.05


@dataclass(frozen=True)
class Cell:
    routine: str
    view_radius: int  # i
    expert_view_radius: int  # j
    world_radius: int


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The 95% Wilson score interval of a binomial share (sensible at 0 and n, unlike the normal one)."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def retest_final_checkpoints(out: str | Path, trial_ids: list[str], eval_sampling: str,
                             progress: bool = True) -> dict[str, float]:
    """The mean episode length of each trial's final checkpoint tested with ``eval_sampling`` (its
    config otherwise), by trial id; see the module docstring for the cache."""
    from dataclasses import replace

    from tqdm import tqdm

    from coopnav_advisor.ppo.ppo import evaluate, load_checkpoint, sampling_seed

    sampling_seed(eval_sampling, 0)  # a bad value fails here, before any work
    out = Path(out)
    plan = load_plan(out)
    trials = {t.trial_id: t for t in plan["trials"]}
    cache = out / f"final_tests_{eval_sampling}.csv"
    fields = ["trial_id", "seed", "samples_seed", "mean_episode_length", "mean_return", "success_rate"]
    done: dict[str, float] = {}
    if cache.is_file() and cache.stat().st_size:
        with open(cache, newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames != fields:
                raise SweepError(f"{cache} is not a re-test cache of this version (columns {reader.fieldnames}); "
                                 "delete it to re-test")
            # a row counts only if it was sampled as sampling_seed samples today
            done = {row["trial_id"]: float(row["mean_episode_length"]) for row in reader
                    if int(row["samples_seed"]) == sampling_seed(eval_sampling, int(row["seed"]))}
    todo = [t for t in trial_ids if t not in done]
    new_file = not cache.is_file() or not cache.stat().st_size
    with open(cache, "a", newline="") as f:
        writer = csv.DictWriter(f, fields, lineterminator="\n")
        if new_file:
            writer.writeheader()
            f.flush()
        for trial_id in tqdm(todo, desc=f"re-testing final checkpoints ({eval_sampling})", disable=not (progress and todo)):
            path = out / plan.get("runs", "runs") / trials[trial_id].dir_name / "checkpoints" / "final.pt"
            model, cfg = load_checkpoint(path)
            cfg = replace(cfg, eval_sampling=eval_sampling)
            samples_seed = sampling_seed(cfg.eval_sampling, cfg.seed)
            result = evaluate(model, cfg.task, cfg.env_kwargs(validation=True), cfg.eval_episodes,
                              lighthouse_goals=cfg.lighthouse_test_goals, samples_seed=samples_seed)
            writer.writerow({"trial_id": trial_id, "seed": cfg.seed, "samples_seed": samples_seed, **result})
            f.flush()  # a killed re-test keeps what it finished
            done[trial_id] = result["mean_episode_length"]
    return {t: done[t] for t in trial_ids}


def load_final_lengths(out: str | Path, eval_sampling: str | None = None) -> dict[Cell, list[float]]:
    """Each finished Lighthouse trial's last evaluated mean episode length (or its final checkpoint
    re-tested with ``eval_sampling``), grouped by cell. A trial's radii and time limit are its
    params in the plan (fixed fields, grid point), else the trainer's defaults."""
    from coopnav_advisor.ppo.config import TrainConfig

    defaults = TrainConfig(task="lighthouse").resolved()
    params = {t.trial_id: t.params for t in load_plan(out)["trials"]}
    path = Path(out) / TRIALS_CSV
    if not path.is_file():
        raise SweepError(f"{out} has no {TRIALS_CSV}; run the sweep first")
    last: dict[str, tuple[int, Cell, float]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if row["task"] != "lighthouse":
                raise SweepError(f"{path}: trial {row['trial_id']} is a {row['task']!r} trial, not lighthouse")
            p = params.get(row["trial_id"], {})
            i = int(p.get("view_radius", defaults.view_radius))
            j = p.get("expert_view_radius")
            cell = Cell(row["routine"], i, i if j is None else int(j), int(p.get("world_radius", defaults.world_radius)))
            step = int(row["step"])
            if row["trial_id"] not in last or step > last[row["trial_id"]][0]:
                last[row["trial_id"]] = (step, cell, float(row["mean_episode_length"]))
    if eval_sampling is not None and last:
        retested = retest_final_checkpoints(out, list(last), eval_sampling)
        last = {t: (step, cell, retested[t]) for t, (step, cell, _) in last.items()}
    cells: dict[Cell, list[float]] = defaultdict(list)
    for _, cell, length in last.values():
        cells[cell].append(length)
    if not cells:
        raise SweepError(f"{path} holds no finished trial yet")
    return dict(cells)


def cell_rows(cells: dict[Cell, list[float]]) -> list[dict[str, Any]]:
    """One row per cell: runs, runs near optimal (and within 5%), the shares and their intervals."""
    from coopnav_advisor.grid.lighthouse import optimal_mean_episode_length

    rows = []
    for cell in sorted(cells, key=lambda c: (c.world_radius, c.view_radius, c.expert_view_radius,
                                             _routine_order(c.routine))):
        lengths = np.asarray(cells[cell])
        optimum = optimal_mean_episode_length(cell.world_radius, cell.view_radius)
        paper = TABLE_A1.get(cell.routine, {}).get(cell.view_radius) if cell.view_radius == cell.expert_view_radius else None
        row = {"routine": cell.routine, "i": cell.view_radius, "j": cell.expert_view_radius,
               "world_radius": cell.world_radius, "runs": len(lengths), "optimal_length": optimum}
        for key, factor in (("near_optimal", NEAR_OPTIMAL), ("within_5pct", WITHIN_5_PERCENT)):
            count = int((lengths < factor * optimum).sum())
            low, high = wilson_interval(count, len(lengths))
            row.update({key: count, f"{key}_share": count / len(lengths), f"{key}_low": low, f"{key}_high": high})
        row.update({"paper_share": "" if paper is None else paper, "length_mean": float(lengths.mean()),
                    "length_sd": float(lengths.std(ddof=1)) if len(lengths) > 1 else 0.0})
        rows.append(row)
    return rows


def table_markdown(rows: list[dict[str, Any]], key: str = "near_optimal") -> str:
    """Routines x (i, j): the share of runs passing test ``key`` ("near_optimal" or "within_5pct")."""
    columns = list(dict.fromkeys((r["i"], r["j"]) for r in rows))
    routines = sorted({r["routine"] for r in rows}, key=_routine_order)
    by_key = {(r["routine"], r["i"], r["j"]): r for r in rows}
    header = ["routine"] + [f"i={i}" + ("" if i == j else f", j={j}") for i, j in columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for routine in routines:
        parts = [f"{ROUTINE_LABELS.get(routine, routine)} (`{routine}`)"]
        for i, j in columns:
            r = by_key.get((routine, i, j))
            if r is None:
                parts.append("")
                continue
            text = (f"{r[key + '_share']:.2f} ({r[key]}/{r['runs']}, "
                    f"[{r[key + '_low']:.2f}, {r[key + '_high']:.2f}])")
            if r["paper_share"] != "":
                text += f"; paper {r['paper_share']:g}"
            parts.append(text)
        lines.append("| " + " | ".join(parts) + " |")
    return "\n".join(lines) + "\n"


def plot_episode_lengths(cells: dict[Cell, list[float]], rows: list[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    columns = list(dict.fromkeys((r["i"], r["j"]) for r in rows))
    routines = sorted({r["routine"] for r in rows}, key=_routine_order)
    width = 0.8 / len(routines)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(columns) * len(routines) ** 0.5 + 2), 4.2))
    for k, routine in enumerate(routines):
        positions, data = [], []
        for x, (i, j) in enumerate(columns):
            match = [lengths for cell, lengths in cells.items()
                     if (cell.routine, cell.view_radius, cell.expert_view_radius) == (routine, i, j)]
            if match:
                positions.append(x - 0.4 + width * (k + 0.5))
                data.append(match[0])
        if not data:
            continue
        box = ax.boxplot(data, positions=positions, widths=width * 0.85, patch_artist=True, showfliers=True,
                         flierprops={"markersize": 3})
        for patch in box["boxes"]:
            patch.set_facecolor(_color(routine))
            patch.set_alpha(0.55)
        ax.plot([], [], color=_color(routine), lw=6, alpha=0.55, label=ROUTINE_LABELS.get(routine, routine))
    for x, (i, j) in enumerate(columns):
        optimum = next(r["optimal_length"] for r in rows if (r["i"], r["j"]) == (i, j))
        ax.hlines(optimum, x - 0.45, x + 0.45, colors="black", linestyles="dashed", lw=1)
    ax.plot([], [], color="black", ls="--", lw=1, label="optimal (the released teacher)")
    ax.set_xticks(range(len(columns)), [f"i={i}" + ("" if i == j else f"\nj={j}") for i, j in columns])
    ax.set_yscale("log")
    ax.set_ylabel("final mean episode length (lower is better)")
    ax.set_title("2D-Lighthouse: final episode length of every run")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def lighthouse_report(out: str | Path, report_dir: str | Path | None = None,
                      eval_sampling: str | None = None) -> list[Path]:
    """Write table_a1.md, table_a1.csv and episode_lengths.png for the Lighthouse sweep in ``out``
    (with ``eval_sampling``: from the final checkpoints re-tested that way)."""
    plan = load_plan(out)
    cells = load_final_lengths(out, eval_sampling)
    rows = cell_rows(cells)
    dest = Path(report_dir) if report_dir is not None else Path(out)
    dest.mkdir(parents=True, exist_ok=True)
    optima = ", ".join(f"i={i}: {length:g}" for i, length in dict.fromkeys((r["i"], r["optimal_length"]) for r in rows))
    text = (f"# {plan['name']}\n\n## Near optimal (the released code's test: below {NEAR_OPTIMAL:g} x the optimum)\n\n"
            + table_markdown(rows, "near_optimal")
            + f"\n## Within 5% of the optimum (the appendix's wording: below {WITHIN_5_PERCENT:g} x)\n\n"
            + table_markdown(rows, "within_5pct")
            + f"\nA cell: the share of the routine's finished runs whose final mean episode length (its "
              f"validation episodes) passes the test, (passing / runs) and a 95% Wilson interval; paper: appendix "
              f"Table A.1 (25 runs per cell, 300k steps, j = i). Optimal mean episode length: {optima}.\n"
            + ("" if eval_sampling is None else
               f"\nEvery run's final checkpoint re-tested with evaluation sampling `{eval_sampling}` "
               f"(`final_tests_{eval_sampling}.csv` of the sweep directory).\n"))
    (dest / "table_a1.md").write_text(text)
    with open(dest / "table_a1.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return [dest / "table_a1.md", dest / "table_a1.csv",
            plot_episode_lengths(cells, rows, dest / "episode_lengths.png")]
