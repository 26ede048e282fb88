"""The released random search's own results, draw by draw, beside a sweep's.

The paper's Table A.5 comes from the released search: every routine trained at 50 random
hyperparameter draws on every grid task, one run per draw, each run's validation rewards kept in
``hp_runs/random_hp_search_runs_<env>.tsv`` of allenai/advisor. A sweep with
``sampler = "released"`` trains at the same draws (``space.released_stream``), so draw k of a
routine here and draw k there share their hyperparameters and differ only in the implementation
and the run's random seed. Set side by side, they say more than the table's cells can: whether
a cell's gap to the paper is a shift over all draws, or one or two draws that took off in one
code and not in the other.

``RELEASED_DRAWS_CSV`` (``results/table_a5/released_draws.csv``) holds those results in a small
table, one row per released run: the task and routine in this library's names, the draw index,
its hyperparameters, and the validation rewards at each checkpoint.
``scripts/extract_released_draws.py`` writes it from a checkout of allenai/advisor, and checks that
every run's hyperparameters are the draw's in ``space.released_stream``.

``compare`` pairs a sweep's finished draws with the released ones; ``write_comparison`` writes

- ``released_comparison.md`` and ``.csv``: per task and routine, the expected max of m = 10 over
  the shared draws for both, its paired-bootstrap 95% interval of the difference, the released
  value over all 50 draws (the paper's cell), and how many draws end more than 0.05 apart;
- ``released_pairs.csv``: every shared draw, its hyperparameters and both final rewards;
- ``released_mean_gaps.csv`` (and a section of the markdown): per task and routine, at every
  evaluation step both evaluated at, the mean reward over the shared draws for both and the
  paired-bootstrap 95% interval of the difference, which says whether a gap is there from the
  first evaluation or opens later in training;
- ``released_scatter.png``: ours against the released final reward, draw by draw, a panel per
  task;
- ``released_curves_<task>.png``: Fig. 5 routine by routine, ours against the released runs of
  the same draws and against all 50 (the paper's curve).
"""

from __future__ import annotations

import ast
import csv
import json
import math
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Sequence

import numpy as np

from coopnav_advisor.experiments.paper import ROUTINE_LABELS, TASK_TITLES
from coopnav_advisor.experiments.space import released_stream
from coopnav_advisor.experiments.stats import bootstrap_expected_max_difference, expected_max

if TYPE_CHECKING:  # report imports this module when it writes the comparison
    from coopnav_advisor.experiments.report import Group

__all__ = ["RELEASED_ENVS", "RELEASED_EXP_TYPES", "RELEASED_DRAWS_CSV", "ReleasedRun", "read_released_tsv",
           "write_released_draws", "load_released_draws", "compare", "mean_gaps", "write_comparison"]

#: This library's task name -> the released code's environment name (its ``minigrid_constants``).
RELEASED_ENVS = {"poisoned_doors": "PoisonedDoors", "lc": "CrossingS25N10", "wc": "WallCrossingS25N10",
                 "wc_faulty_switch": "AskForHelpSimpleCrossing", "wc_corrupt": "WallCrossingCorruptExpertS25N10",
                 "lc_faulty_switch": "AskForHelpLavaCrossingSmall", "wc_once_switch": "AskForHelpSimpleCrossingOnce",
                 "lc_once_switch": "AskForHelpLavaCrossingOnce", "lc_corrupt": "LavaCrossingCorruptExpertS15N7"}
#: This library's routine name -> the released experiment type (``minigrid_and_pd_experiments/<type>.py``).
RELEASED_EXP_TYPES = {
    "ppo": "ppo", "bc": "bc", "dagger": "dagger", "bc_tf1": "bc_teacher_forcing", "bc_ppo": "bc_with_ppo",
    "bc_then_ppo": "bc_then_ppo", "dagger_then_ppo": "dagger_then_ppo",
    "bc_tf1_then_ppo": "bc_teacher_forcing_then_ppo", "bc_demo": "pure_offpolicy", "bc_demo_ppo": "ppo_with_offpolicy",
    "gail": "gail", "advisor": "advisor", "bc_tf1_then_advisor": "bc_teacher_forcing_then_advisor",
    "dagger_then_advisor": "dagger_then_advisor", "advisor_demo_ppo": "ppo_with_offpolicy_advisor",
}
RELEASED_DRAWS_CSV = "released_draws.csv"
#: The released search drew this many hyperparameter settings per routine and task.
RELEASED_DRAWS = 50
#: Two final rewards of one draw count as apart when they differ by more than this.
APART = 0.05

#: An evaluation of ours and one of the released run count as the same when their steps differ by at
#: most this share of the run (a rollout or two: on PoisonedDoors ours evaluate at 150k and 226k, the
#: released runs at 152k and 228k, and some of them at 302k where ours do at 300k).
STEP_TOLERANCE = 0.02

#: Differences below this are float rounding (two equal sets of rewards, summed in another order).
_TIE = 1e-9
_CONFIG_KEYS = {"LR": "lr", "FIXED_ALPHA": "alpha", "TF_RATIO": "stage_split"}


@dataclass(frozen=True)
class ReleasedRun:
    """One run of the released search: draw ``draw`` of ``routine`` on ``task``."""

    task: str
    routine: str
    draw: int
    params: dict[str, float]  # lr, and alpha / stage_split where the routine has them
    steps: tuple[int, ...]
    rewards: tuple[float, ...]  # validation reward at each of ``steps``

    @property
    def final(self) -> float:
        """The last checkpoint's reward: the one the paper's Table A.5 ranks."""
        return self.rewards[-1]


def read_released_tsv(path: str | Path) -> list[ReleasedRun]:
    """The runs of one ``random_hp_search_runs_<env>.tsv``, each matched to its draw index.

    A run's draw is the position of its learning rate in the released lr stream; its other
    hyperparameters must then be that draw's too (a ValueError says which run is not).
    """
    tasks = {env: task for task, env in RELEASED_ENVS.items()}
    routines = {exp: routine for routine, exp in RELEASED_EXP_TYPES.items()}
    streams = {name: released_stream(name, RELEASED_DRAWS) for name in _CONFIG_KEYS.values()}
    runs = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f, delimiter="\t"):
            task, routine = tasks[row["env"]], routines[row["exp_type"]]
            params = {_CONFIG_KEYS[k]: float(v) for k, v in json.loads(row["config_kwargs_str"]).items()}
            draw = _draw_of(params["lr"], streams["lr"])
            for name, value in params.items():
                if not math.isclose(value, streams[name][draw], rel_tol=1e-9):
                    raise ValueError(f"{path}: {routine} run at lr {params['lr']} (draw {draw}) has {name} {value}, "
                                     f"but the released stream's draw {draw} has {streams[name][draw]}")
            runs.append(ReleasedRun(task, routine, draw, params, tuple(int(s) for s in ast.literal_eval(row["train_steps"])),
                                    tuple(float(r) for r in ast.literal_eval(row["reward"]))))
    return runs


def _draw_of(lr: float, stream: Sequence[float]) -> int:
    matches = [k for k, value in enumerate(stream) if math.isclose(lr, value, rel_tol=1e-9)]
    if len(matches) != 1:
        raise ValueError(f"lr {lr} is {'not' if not matches else 'more than once'} in the released lr stream")
    return matches[0]


_FIELDS = ["task", "routine", "draw", "lr", "alpha", "stage_split", "steps", "rewards"]


def write_released_draws(runs: Iterable[ReleasedRun], path: str | Path) -> Path:
    """Write ``runs`` as the ``released_draws.csv`` table (steps and rewards joined by ``;``)."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, _FIELDS, lineterminator="\n")
        writer.writeheader()
        for run in sorted(runs, key=lambda r: (r.task, r.routine, r.draw)):
            writer.writerow({"task": run.task, "routine": run.routine, "draw": run.draw,
                             **{k: repr(run.params[k]) if k in run.params else "" for k in ("lr", "alpha", "stage_split")},
                             "steps": ";".join(map(str, run.steps)), "rewards": ";".join(f"{r:.6g}" for r in run.rewards)})
    return Path(path)


def load_released_draws(path: str | Path) -> dict[tuple[str, str], dict[int, ReleasedRun]]:
    """``released_draws.csv`` as (task, routine) -> draw -> run."""
    table: dict[tuple[str, str], dict[int, ReleasedRun]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            params = {k: float(row[k]) for k in ("lr", "alpha", "stage_split") if row[k] != ""}
            run = ReleasedRun(row["task"], row["routine"], int(row["draw"]), params,
                              tuple(int(s) for s in row["steps"].split(";")),
                              tuple(float(r) for r in row["rewards"].split(";")))
            table.setdefault((run.task, run.routine), {})[run.draw] = run
    return table


def compare(groups: Sequence[Group], released: dict[tuple[str, str], dict[int, ReleasedRun]], m: int = 10,
            reps: int = 5000, seed: int = 0) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Pair every group's finished draws with the released runs of the same draws.

    Returns (one row per task and routine, one row per shared draw). A routine's row gets the
    expected maxima and the interval only with at least m shared draws.
    """
    summary, pairs = [], []
    for group in groups:
        runs = released.get((group.task, group.routine))
        if not runs:
            continue
        shared = _shared(group, runs)
        draws = shared.ordered_draws()
        ours = shared.final_rewards()
        theirs = np.array([runs[draw].final for draw in draws])
        for draw, a, b in zip(draws, ours, theirs):
            pairs.append({"task": group.task, "routine": group.routine, "draw": draw, **{
                k: runs[draw].params.get(k, "") for k in ("lr", "alpha", "stage_split")}, "ours": a, "released": b})
        row = {"task": group.task, "routine": group.routine, "n": shared.n, "ours": "", "released": "",
               "difference": "", "ci_low": "", "ci_high": "", "released_all": "", "ours_higher": "",
               "released_higher": ""}
        if shared.n >= m:
            interval = bootstrap_expected_max_difference(ours, theirs, m, reps, seed)
            row.update(ours=expected_max(ours, m), released=expected_max(theirs, m),
                       difference=expected_max(ours, m) - expected_max(theirs, m), ci_low=interval.low,
                       ci_high=interval.high)
        if len(runs) >= m:
            row["released_all"] = expected_max([run.final for run in runs.values()], m)
        row.update(ours_higher=int(np.sum(ours > theirs + APART)), released_higher=int(np.sum(theirs > ours + APART)))
        summary.append(row)
    return summary, pairs


def mean_gaps(groups: Sequence[Group], released: dict[tuple[str, str], dict[int, ReleasedRun]], m: int = 10,
              reps: int = 5000, seed: int = 0) -> list[dict[str, Any]]:
    """For every routine with at least m shared draws, at every evaluation step of ours where each
    shared draw's released run has an evaluation near it (``STEP_TOLERANCE``): the mean reward over
    those draws, ours and released, and the 95% paired-bootstrap interval of the difference (the
    mean is the expected max of one draw, so the interval is ``bootstrap_expected_max_difference``
    at m = 1)."""
    rows = []
    for group in groups:
        runs = released.get((group.task, group.routine))
        if not runs:
            continue
        shared = _shared(group, runs)
        if shared.n < m:
            continue
        steps, table = shared.rewards_at_steps()
        draws = shared.ordered_draws()
        for j, step in enumerate(steps):
            theirs = [_reward_near(runs[d], int(step), STEP_TOLERANCE * int(steps[-1])) for d in draws]
            if None in theirs:
                continue
            ours, theirs = table[:, j], np.array(theirs)
            interval = bootstrap_expected_max_difference(ours, theirs, 1, reps, seed + j)
            rows.append({"task": group.task, "routine": group.routine, "n": shared.n, "step": int(step),
                         "ours": float(ours.mean()), "released": float(theirs.mean()),
                         "difference": float(ours.mean() - theirs.mean()), "ci_low": interval.low,
                         "ci_high": interval.high})
    return rows


def _reward_near(run: ReleasedRun, step: int, tolerance: float) -> float | None:
    """The run's reward at its evaluation step nearest ``step`` (the exact one if it has it),
    None if that is more than ``tolerance`` steps away."""
    nearest = min(range(len(run.steps)), key=lambda i: abs(run.steps[i] - step))
    return run.rewards[nearest] if abs(run.steps[nearest] - step) <= tolerance else None


def _shared(group: Group, runs: dict[int, ReleasedRun]) -> Group:
    """``group`` with only the draws the released search has a run of."""
    return group.subset([tid for tid, draw in group.draws.items() if draw != "" and draw in runs])


def _markdown(summary: list[dict[str, Any]], m: int, reps: int) -> str:
    lines = [f"Expected max of m = {m} final validation rewards over the draws both have (n), ours and the "
             f"released search's; the difference's 95% interval from {reps} paired-bootstrap resamples of those "
             f"draws; the released value over all its {RELEASED_DRAWS} draws (the paper's Table A.5 cell); and how "
             f"many shared draws end more than {APART} higher in ours, or in the released run. "
             "A bold difference: its interval does not hold 0.", ""]
    for task in dict.fromkeys(row["task"] for row in summary):
        lines += [f"## {TASK_TITLES.get(task, task)}", "",
                  "| routine | n | ours | released, same draws | difference [95%] | released, all draws | "
                  "ours higher | released higher |", "|---|---|---|---|---|---|---|---|"]
        for row in (r for r in summary if r["task"] == task):
            label = f"{ROUTINE_LABELS.get(row['routine'], row['routine'])} (`{row['routine']}`)"
            released_all = "" if row["released_all"] == "" else f"{row['released_all']:.3f}"
            if row["ours"] == "":
                cells = [f"n < {m}"] * 3
            else:
                diff = f"{row['difference']:+.3f} [{row['ci_low']:+.3f}, {row['ci_high']:+.3f}]"
                apart = row["ci_low"] > _TIE or row["ci_high"] < -_TIE
                cells = [f"{row['ours']:.3f}", f"{row['released']:.3f}", f"**{diff}**" if apart else diff]
            lines.append(f"| {label} | {row['n']} | " + " | ".join(cells)
                         + f" | {released_all} | {row['ours_higher']} | {row['released_higher']} |")
        lines.append("")
    return "\n".join(lines)


def _gaps_markdown(gaps: list[dict[str, Any]], reps: int) -> str:
    if not gaps:
        return ""
    lines = ["# Mean reward over the shared draws at every evaluation", "",
             "Ours minus the released runs of the same draws: the mean over the draws at each evaluation "
             f"step, with its 95% interval from {reps} paired-bootstrap resamples (bold: the interval does not "
             "hold 0); then both means at the last of these evaluations. A released run counts at its "
             f"evaluation nearest ours, within {STEP_TOLERANCE:.0%} of the run's length. A gap there from the "
             "first evaluation on was made early in training; one that opens later, in the rest of it.", ""]
    for task in dict.fromkeys(row["task"] for row in gaps):
        rows = [r for r in gaps if r["task"] == task]
        steps = sorted({r["step"] for r in rows})
        lines += [f"## {TASK_TITLES.get(task, task)}", "",
                  "| routine | n | " + " | ".join(map(_steps_label, steps)) + " | ours, mean | released, mean |",
                  "|---|---|" + "---|" * (len(steps) + 2)]
        for routine in dict.fromkeys(r["routine"] for r in rows):
            by_step = {r["step"]: r for r in rows if r["routine"] == routine}
            cells = []
            for step in steps:
                row = by_step.get(step)
                if row is None:
                    cells.append("")
                    continue
                text = f"{row['difference']:+.3f} [{row['ci_low']:+.3f}, {row['ci_high']:+.3f}]"
                cells.append(f"**{text}**" if row["ci_low"] > _TIE or row["ci_high"] < -_TIE else text)
            last = by_step[max(by_step)]
            lines.append(f"| {ROUTINE_LABELS.get(routine, routine)} (`{routine}`) | {last['n']} | " + " | ".join(cells)
                         + f" | {last['ours']:.3f} | {last['released']:.3f} |")
        lines.append("")
    return "\n".join(lines)


def _steps_label(step: int) -> str:
    return f"{step / 1e6:g}M" if step >= 1_000_000 else f"{step / 1000:g}k"


def plot_scatter(pairs: list[dict[str, Any]], path: str | Path) -> Path:
    """Ours against the released final reward, one point per shared draw, a panel per task."""
    from coopnav_advisor.experiments.report import _color, _legend_outside, _panels, _routine_order

    tasks = list(dict.fromkeys(p["task"] for p in pairs))
    plt, fig, axes = _panels(len(tasks), title_height=4.6)
    for ax, task in zip(axes, tasks):
        rows = [p for p in pairs if p["task"] == task]
        low = min(min(p["ours"], p["released"]) for p in rows)
        high = max(max(p["ours"], p["released"]) for p in rows)
        pad = 0.05 * (high - low or 1.0)
        ax.plot([low - pad, high + pad], [low - pad, high + pad], color="0.6", lw=0.8, zorder=0)
        for routine in sorted({p["routine"] for p in rows}, key=_routine_order):
            mine = [p for p in rows if p["routine"] == routine]
            ax.scatter([p["released"] for p in mine], [p["ours"] for p in mine], s=14, color=_color(routine),
                       label=f"{ROUTINE_LABELS.get(routine, routine)} ({len(mine)})", alpha=0.8)
        ax.set(title=f"{TASK_TITLES.get(task, task)}: final reward per draw", xlabel="released search",
               ylabel="ours", xlim=(low - pad, high + pad), ylim=(low - pad, high + pad))
        ax.set_aspect("equal")
        _legend_outside(ax)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def _released_curve(runs: Iterable[ReleasedRun], m: int) -> tuple[list[int], list[float]]:
    """Expected max of m at every checkpoint all of ``runs`` evaluated at."""
    runs = list(runs)
    steps = sorted(set.intersection(*(set(run.steps) for run in runs)))
    return steps, [expected_max([run.rewards[run.steps.index(step)] for run in runs], m) for step in steps]


def plot_curves(groups: Sequence[Group], released: dict[tuple[str, str], dict[int, ReleasedRun]], dest: Path,
                m: int = 10, reps: int = 500, seed: int = 0) -> list[Path]:
    """Fig. 5 routine by routine: ours against the released search, one figure per task.

    A panel per routine with at least m shared draws: our expected max of m at each evaluation
    step over the shared draws (with the 25th-75th percentile bootstrap band), the released runs'
    over the same draws (dashed) and over all their draws (dotted: the paper's own Fig. 5 curve).
    """
    from coopnav_advisor.experiments.report import _color

    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    written = []
    for task in dict.fromkeys(g.task for g in groups):
        panels = []
        for group in (g for g in groups if g.task == task):
            runs = released.get((task, group.routine), {})
            shared = _shared(group, runs)
            if shared.n >= m:
                panels.append((shared, runs))
        if not panels:
            continue
        cols = min(len(panels), 5)
        rows = math.ceil(len(panels) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 2.7 * rows + 0.6), squeeze=False, sharey=True)
        for ax in axes.flat[len(panels):]:
            ax.set_visible(False)
        for ax, (shared, runs) in zip(axes.flat, panels):
            steps, values, bands = shared.expected_max_at_steps(m, reps, seed)
            color = _color(shared.routine)
            ax.plot(steps, values, color=color, lw=1.8, label=f"ours ({shared.n} draws)")
            ax.fill_between(steps, [b.low for b in bands], [b.high for b in bands], color=color, alpha=0.2, lw=0)
            ax.plot(*_released_curve((runs[d] for d in shared.draws.values()), m), color="black", lw=1.2, ls="--",
                    label="released, same draws")
            ax.plot(*_released_curve(runs.values(), m), color="0.5", lw=1.2, ls=":",
                    label=f"released, all {len(runs)}")
            ax.set_title(ROUTINE_LABELS.get(shared.routine, shared.routine), fontsize=9)
            ax.tick_params(labelsize=7)
            ax.xaxis.get_offset_text().set_fontsize(7)
            ax.grid(alpha=0.3)
        axes.flat[0].legend(fontsize=6, loc="best")
        title = (f"{TASK_TITLES.get(task, task)}: expected max of {m} draws against training steps, "
                 "ours and the released search's")
        fig.suptitle(textwrap.fill(title, width=int(13 * 3.3 * cols)), fontsize=10)  # about 13 characters an inch
        fig.tight_layout()
        path = dest / f"released_curves_{task}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def write_comparison(groups: Sequence[Group], released_csv: str | Path, dest: str | Path, m: int = 10,
                     reps: int = 5000, seed: int = 0) -> list[Path]:
    """Write the comparison files (module docstring) into ``dest``; return their paths."""
    dest = Path(dest)
    released = load_released_draws(released_csv)
    summary, pairs = compare(groups, released, m, reps, seed)
    if not pairs:
        raise ValueError(f"no draw of the sweep is in {released_csv} (a sweep with sampler = \"released\"?)")
    gaps = mean_gaps(groups, released, m, reps, seed)
    (dest / "released_comparison.md").write_text("# Draw by draw against the released search\n\n"
                                                 + _markdown(summary, m, reps) + "\n" + _gaps_markdown(gaps, reps))
    written = [dest / "released_comparison.md"]
    for name, rows in (("released_comparison.csv", summary), ("released_pairs.csv", pairs),
                       ("released_mean_gaps.csv", gaps)):
        if not rows:  # nothing to write (no shared evaluation steps): no file left from an earlier report
            (dest / name).unlink(missing_ok=True)
            continue
        with open(dest / name, "w", newline="") as f:
            writer = csv.DictWriter(f, list(rows[0]), lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
        written.append(dest / name)
    return written + [plot_scatter(pairs, dest / "released_scatter.png"), *plot_curves(groups, released, dest, m,
                                                                                      seed=seed)]
