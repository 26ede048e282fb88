"""Reports of a sweep, read from its ``trials.csv`` (and ``plan.json``): ``advisor-sweep report DIR``.

Random-search sweeps (the grid tasks) get the paper's statistics (appendix A.9):

- ``table.md``: Table A.5's layout, routines as rows and tasks as columns. A cell is the expected
  maximum, over m = 10 draws, of the final validation reward, estimated from all n draws of the
  routine (``stats.expected_max``), with its 25th-75th percentile bootstrap band; the paper's
  value stands beside it and the best of each column is bold. A cell with fewer than m draws
  (none included, as in a sweep still running) says so instead of a number. ``table.csv``: the
  same cells, a row for each routine with a finished draw, and whether the paper's value lies in
  the band.
- ``expected_max_vs_steps.png`` (Fig. 5): that expected max at every evaluation step, one line
  per routine, with the 25th-75th percentile band of a 500-resample bootstrap.
- ``expected_max_vs_budget.png``: the expected max of the final reward against m = 1 .. n.
- ``aggregates.md``: across tasks, with rliable: the interquartile mean (IQM) of the final
  rewards of the draws with a stratified-bootstrap 95% confidence interval, and the probability
  that a draw of ADVISOR beats a draw of each other routine. These describe a routine under
  random hyperparameters, not its best draw. They cover the task columns where every routine has
  m finished draws (a column still short of that is named, and joins when it has them) and take
  the same number of draws, each routine's first, on every task.

CoopNav sweeps (a grid over methods, visibilities and seeds) get Fig. A.6's report instead:
``coopnav_sweep_report`` (one panel per visibility with the teacher's levels, all panels in
``fig_a6.png``, ``table.md`` and ``table.csv`` of the final return and the return at 0.2M
steps with the seeds of each cell and the unfinished runs, ADVISOR's alphas compared).

Several sweeps of grid tasks (say one per task, as Table A.5 is run) are reported together with
``advisor-sweep report DIR1 DIR2 ... --report-dir OUT``: one table with a column per task, and
the plots and aggregates over all of them.

2D-Lighthouse sweeps (every trial a Lighthouse one) get Table A.1's report instead:
``lighthouse_report`` (the share of runs within 5% of the f^i teacher per routine and view
radius, and a box plot of every run's final episode length).

Grid axes other than the seed split a task into one column per value.

With ``--released results/table_a5/released_draws.csv``, a grid sweep run at the released
search's draws is also set beside that search's own results, draw by draw (``released``).
"""

from __future__ import annotations

import contextlib
import csv
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from coopnav_advisor.experiments.paper import ROUTINE_LABELS, TABLE_A5, TABLE_A5_ORDER, TASK_TITLES
from coopnav_advisor.experiments.stats import bootstrap_expected_max, expected_max, expected_max_curve
from coopnav_advisor.experiments.sweep import TRIALS_CSV, SweepError, load_plan

__all__ = ["report", "load_groups", "Group", "table_markdown", "table_rows", "aggregates_markdown", "aggregate_columns"]


@dataclass
class Group:
    """All trials of one routine in one column (a task, or a task at one grid point)."""

    column: str  # "poisoned_doors", or "lighthouse view_radius=1"
    task: str
    routine: str
    curves: dict[str, list[tuple[int, float]]] = field(default_factory=dict)  # trial id -> (step, reward)
    draws: dict[str, Any] = field(default_factory=dict)  # trial id -> draw index (for a stable order)

    @property
    def n(self) -> int:
        return len(self.curves)

    def final_rewards(self) -> np.ndarray:
        """The last evaluation's reward of every trial, in draw order."""
        return np.array([self.curves[t][-1][1] for t in self._order()])

    def ordered_draws(self) -> list:
        """Every trial's draw, in the row order of ``final_rewards`` and ``rewards_at_steps``."""
        return [self.draws[t] for t in self._order()]

    def _order(self) -> list[str]:
        return sorted(self.curves, key=lambda t: (self.draws[t] if self.draws[t] != "" else -1, t))

    def rewards_at_steps(self) -> tuple[np.ndarray, np.ndarray]:
        """Steps every trial evaluated at, and the (trials x steps) rewards there."""
        shared = sorted(set.intersection(*({s for s, _ in c} for c in self.curves.values())))
        table = np.array([[dict(self.curves[t])[s] for s in shared] for t in self._order()])
        return np.array(shared), table

    def expected_max_at_steps(self, m: int, reps: int = 500, seed: int = 0):
        """Fig. 5's curve: the steps, the expected max of m draws at each, and its bootstrap band
        there (``reps`` resamples, seed ``seed`` + the step's index)."""
        steps, table = self.rewards_at_steps()
        values = [expected_max(table[:, j], m) for j in range(len(steps))]
        bands = [bootstrap_expected_max(table[:, j], m, reps=reps, seed=seed + j) for j in range(len(steps))]
        return steps, values, bands

    def subset(self, trial_ids) -> "Group":
        """The same group holding only the trials ``trial_ids``."""
        return Group(self.column, self.task, self.routine, {t: self.curves[t] for t in trial_ids},
                     {t: self.draws[t] for t in trial_ids})


def _routine_order(routine: str) -> tuple[int, str]:
    return (TABLE_A5_ORDER.index(routine) if routine in TABLE_A5_ORDER else len(TABLE_A5_ORDER), routine)


#: One colour per routine, by family: RL grey, IL blues, IL -> RL greens, demonstrations purples,
#: ADVISOR reds.
COLORS = {"ppo": "#7f7f7f", "bc": "#1f77b4", "dagger": "#6baed6", "bc_tf1": "#08306b", "bc_ppo": "#17becf",
          "bc_then_ppo": "#2ca02c", "dagger_then_ppo": "#98df8a", "bc_tf1_then_ppo": "#00441b",
          "bc_demo": "#9467bd", "bc_demo_ppo": "#c5b0d5", "gail": "#e377c2", "advisor": "#d62728",
          "bc_tf1_then_advisor": "#8c2d04", "dagger_then_advisor": "#ff7f0e", "advisor_demo_ppo": "#fcae91"}


def _color(routine: str) -> Any:
    return COLORS.get(routine, "black")


def load_groups(out: str | Path) -> tuple[dict[str, Any], list[Group]]:
    """The plan and the finished trials of the sweep in ``out``, grouped by (column, routine)."""
    out = Path(out)
    plan = load_plan(out)
    path = out / TRIALS_CSV
    if not path.is_file():
        raise SweepError(f"{out} has no {TRIALS_CSV}; run the sweep first (advisor-sweep run SPEC --out {out})")
    grid_keys = [k for k in plan.get("grid", []) if k != "seed"]
    groups: dict[tuple[str, str], Group] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            column = " ".join([row["task"], *(f"{k}={row[k]}" for k in grid_keys if k in row)])
            group = groups.setdefault((column, row["routine"]), Group(column, row["task"], row["routine"]))
            group.curves.setdefault(row["trial_id"], []).append((int(row["step"]), float(row["reward"])))
            group.draws[row["trial_id"]] = int(row["draw"]) if row["draw"] != "" else ""
    for group in groups.values():
        for curve in group.curves.values():
            curve.sort()
    columns = list(dict.fromkeys(g.column for g in groups.values()))  # the spec's task order
    ordered = sorted(groups.values(), key=lambda g: (columns.index(g.column), _routine_order(g.routine)))
    if not ordered:
        raise SweepError(f"{path} holds no finished trial yet")
    return plan, ordered


def _columns(groups: list[Group]) -> list[str]:
    return list(dict.fromkeys(g.column for g in groups))


def _title(column: str) -> str:
    task, _, rest = column.partition(" ")
    return (TASK_TITLES.get(task, task) + (f" {rest}" if rest else "")).strip()


#: Table A.5 prints two decimals, so a printed value stands for an interval of this half-width.
PAPER_ROUNDING = 0.005


def table_rows(groups: list[Group], m: int = 10, reps: int = 500, seed: int = 0) -> list[dict[str, Any]]:
    """One row per (column, routine): n, the expected max of m draws and its bootstrap band (the
    25th-75th percentiles of ``reps`` resamples, as Fig. 5 shades; empty below m draws), the
    paper's value, and whether it lies in the band (give or take the paper's rounding)."""
    rows = []
    for g in groups:
        paper = TABLE_A5.get(g.task, {}).get(g.routine)
        row = {"column": g.column, "routine": g.routine, "n": g.n, "expected_max": "", "band_low": "",
               "band_high": "", "paper": "" if paper is None else paper, "paper_in_band": ""}
        if g.n >= m:
            finals = g.final_rewards()
            band = bootstrap_expected_max(finals, m, reps, seed)
            row.update(expected_max=expected_max(finals, m), band_low=band.low, band_high=band.high)
            if paper is not None:  # the paper prints two decimals: its value stands for +-0.005
                row["paper_in_band"] = band.low - PAPER_ROUNDING <= paper <= band.high + PAPER_ROUNDING
        rows.append(row)
    return rows


def table_markdown(groups: list[Group], m: int = 10, reps: int = 500, seed: int = 0,
                   rows: list[dict[str, Any]] | None = None) -> str:
    """Table A.5's layout (see the module docstring); ``rows``: ``table_rows``' result, if at hand."""
    columns = _columns(groups)
    routines = sorted({g.routine for g in groups}, key=_routine_order)
    cell = {(r["column"], r["routine"]): r for r in (rows or table_rows(groups, m, reps, seed))}
    best = {}
    for column in columns:
        values = [r["expected_max"] for r in cell.values() if r["column"] == column and r["expected_max"] != ""]
        best[column] = max(values) if values else None
    header = ["routine"] + [part for c in columns for part in (f"{_title(c)} (ours)", "paper")]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for routine in routines:
        parts = [ROUTINE_LABELS.get(routine, routine) + f" (`{routine}`)"]
        for column in columns:
            row = cell.get((column, routine))
            if row is None or row["expected_max"] == "":  # None: no finished draw in this column
                parts.append(f"n={0 if row is None else row['n']} < {m}")
            else:
                text = f"{row['expected_max']:.2f}"
                parts.append((f"**{text}**" if math.isclose(row["expected_max"], best[column]) else text)
                             + f" [{row['band_low']:.2f}, {row['band_high']:.2f}] (n={row['n']})")
            paper = TABLE_A5.get(column.split(" ")[0], {}).get(routine)
            parts.append("" if paper is None else f"{paper:g}")
        lines.append("| " + " | ".join(parts) + " |")
    return "\n".join(lines)


def _panels(count: int, title_height: float = 4.0):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    cols = min(count, 3)
    rows = math.ceil(count / cols)
    # each panel's legend sits to its right, outside the curves
    fig, axes = plt.subplots(rows, cols, figsize=(7.4 * cols, title_height * rows), squeeze=False)
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    return plt, fig, list(axes.flat[:count])


def _legend_outside(ax) -> None:
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def plot_expected_max_vs_steps(groups: list[Group], path: Path, m: int = 10, reps: int = 500, seed: int = 0) -> Path:
    columns = _columns(groups)
    plt, fig, axes = _panels(len(columns))
    for ax, column in zip(axes, columns):
        for group in (g for g in groups if g.column == column and g.n >= m):
            steps, values, bands = group.expected_max_at_steps(m, reps, seed)
            color = _color(group.routine)
            ax.plot(steps, values, color=color, lw=1.8, label=f"{ROUTINE_LABELS.get(group.routine, group.routine)}"
                    f" (n={group.n})")
            ax.fill_between(steps, [b.low for b in bands], [b.high for b in bands], color=color, alpha=0.15, lw=0)
        ax.set_title(_title(column))
        ax.set_xlabel("training steps")
        ax.set_ylabel(f"expected max validation reward, {m} draws")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            _legend_outside(ax)
        else:
            ax.text(0.5, 0.5, f"no routine has {m} finished draws yet", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_expected_max_vs_budget(groups: list[Group], path: Path, reps: int = 500, seed: int = 0) -> Path:
    columns = _columns(groups)
    plt, fig, axes = _panels(len(columns))
    for ax, column in zip(axes, columns):
        for group in (g for g in groups if g.column == column):
            finals = group.final_rewards()
            ms = np.arange(1, group.n + 1)
            bands = [bootstrap_expected_max(finals, int(m), reps=reps, seed=seed + int(m)) for m in ms]
            color = _color(group.routine)
            ax.plot(ms, expected_max_curve(finals, ms), color=color, lw=1.8,
                    label=f"{ROUTINE_LABELS.get(group.routine, group.routine)} (n={group.n})")
            ax.fill_between(ms, [b.low for b in bands], [b.high for b in bands], color=color, alpha=0.15, lw=0)
        ax.set_title(_title(column))
        ax.set_xlabel("hyperparameter draws m")
        ax.set_ylabel("expected max final validation reward")
        ax.grid(alpha=0.3)
        _legend_outside(ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@contextlib.contextmanager
def _global_numpy_seed(seed: int):
    """Seed NumPy's global generator for the block, then restore it: rliable's stratified
    bootstrap draws its resamples from ``np.random.choice`` and ignores the ``random_state`` it is
    given, so without this the intervals change from one report to the next."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def aggregate_columns(groups: list[Group], m: int = 10) -> tuple[list[str], dict[str, list[str]]]:
    """The columns the aggregates cover, those where every routine of the report has at least ``m``
    finished draws (every cell of the table has a number), and the routines short in each other one."""
    routines = sorted({g.routine for g in groups}, key=_routine_order)
    counts = {(g.column, g.routine): g.n for g in groups}
    covered, short = [], {}
    for column in _columns(groups):
        missing = [r for r in routines if counts.get((column, r), 0) < m]
        if missing:
            short[column] = missing
        else:
            covered.append(column)
    return covered, short


def aggregates_markdown(groups: list[Group], reps: int = 500, seed: int = 0, m: int = 10) -> str:
    """IQM with 95% stratified-bootstrap intervals, and P(ADVISOR > routine), with rliable, over
    the columns where every routine has ``m`` finished draws (``aggregate_columns``): rliable needs
    every task for every routine, and a column still running would otherwise drop routines."""
    try:
        from rliable import library as rly
        from rliable import metrics
    except ImportError as err:
        raise ImportError("the aggregates need rliable: pip install -e '.[reports]'") from err
    columns, short = aggregate_columns(groups, m)
    left_out = "".join(f" Left out until every routine has {m} finished draws there: {_title(c)} "
                       f"({len(r)} routine{'s' if len(r) > 1 else ''} short)." for c, r in short.items())
    if not columns:
        return f"No task column has {m} finished draws of every routine yet.{left_out}\n"
    scores = {}
    for routine in sorted({g.routine for g in groups}, key=_routine_order):
        per_column = [next(g for g in groups if g.column == c and g.routine == routine) for c in columns]
        runs = min(g.n for g in per_column)  # the same number of draws on every task: the first ones
        scores[routine] = np.stack([g.final_rewards()[:runs] for g in per_column], axis=1)
    iqm = lambda x: np.array([metrics.aggregate_iqm(x)])  # noqa: E731
    with warnings.catch_warnings(), _global_numpy_seed(seed):  # arch (under rliable) deprecates RandomState
        warnings.simplefilter("ignore", FutureWarning)
        point, interval = rly.get_interval_estimates(scores, iqm, reps=reps, random_state=np.random.RandomState(seed))
    lines = [f"Across {len(columns)} task column(s) ({', '.join(_title(c) for c in columns)}): the final validation "
             "reward of every draw (random hyperparameters, not the best draw), aggregated with rliable, "
             f"{reps} stratified-bootstrap resamples.{left_out}", "",
             "| routine | draws per task | IQM | 95% CI |", "|---|---|---|---|"]
    for routine, matrix in scores.items():
        lo, hi = interval[routine][:, 0]
        lines.append(f"| {ROUTINE_LABELS.get(routine, routine)} (`{routine}`) | {matrix.shape[0]} | "
                     f"{point[routine][0]:.3f} | [{lo:.3f}, {hi:.3f}] |")
    if "advisor" in scores and len(scores) > 1:
        pairs = {f"advisor,{r}": (scores["advisor"], scores[r]) for r in scores if r != "advisor"}
        with warnings.catch_warnings(), _global_numpy_seed(seed):
            warnings.simplefilter("ignore", FutureWarning)
            p_point, p_interval = rly.get_interval_estimates(pairs, metrics.probability_of_improvement, reps=reps,
                                                             random_state=np.random.RandomState(seed))
        lines += ["", "Probability of improvement: P(a draw of ADVISOR scores higher than a draw of the routine), "
                  "averaged over tasks (ties count half).", "",
                  "| ADVISOR over | P(improvement) | 95% CI |", "|---|---|---|"]
        for key in pairs:
            lo, hi = np.asarray(p_interval[key]).ravel()[:2]
            other = key.split(",")[1]
            lines.append(f"| {ROUTINE_LABELS.get(other, other)} (`{other}`) | {float(p_point[key]):.3f} | "
                         f"[{lo:.3f}, {hi:.3f}] |")
    return "\n".join(lines) + "\n"


def report(out: str | Path | Sequence[str | Path], m: int = 10, reps: int = 500, seed: int = 0,
           report_dir: str | Path | None = None, teacher_episodes: int = 1000,
           eval_sampling: str | None = None, released: str | Path | None = None) -> list[Path]:
    """Write the reports of the sweep in ``out`` into ``report_dir`` (default ``out``; see the
    module docstring); return their paths. ``teacher_episodes``: CoopNav's teacher evaluations.
    ``eval_sampling``: Lighthouse only, re-test the final checkpoints that way
    (``lighthouse_report``). ``released``: a grid sweep's draws set beside the released search's
    results for the same draws, read from this ``released_draws.csv`` (``released``).

    Several grid-task sweeps (``out`` a list of directories, e.g. one sweep per task) make one
    report over all their tasks, in ``report_dir``: one Table A.5 with a column per task."""
    if not isinstance(out, (str, Path)):
        outs = [Path(o) for o in out]
        if len(outs) > 1:
            if eval_sampling is not None:
                raise SweepError("eval_sampling re-tests one Lighthouse sweep at a time, not a report over several")
            return _merged_report(outs, m, reps, seed, report_dir, released)
        out = outs[0]
    out = Path(out)
    kind = _report_kind(load_plan(out))
    if eval_sampling is not None and kind != "lighthouse":
        raise SweepError(f"eval_sampling re-tests Lighthouse sweeps only; {out} is a {kind} sweep")
    if released is not None and kind != "grid":
        raise SweepError(f"released compares random-search grid-task sweeps only; {out} is a {kind} sweep")
    if kind == "coopnav":
        from coopnav_advisor.experiments.coopnav_sweep_report import coopnav_report

        return coopnav_report(out, report_dir, teacher_episodes=teacher_episodes)
    if kind == "lighthouse":
        from coopnav_advisor.experiments.lighthouse_report import lighthouse_report

        return lighthouse_report(out, report_dir, eval_sampling=eval_sampling)
    plan, groups = load_groups(out)
    return _write_grid_reports(plan["name"], groups, Path(report_dir) if report_dir is not None else out, m, reps, seed,
                               released)


def _report_kind(plan: dict[str, Any]) -> str:
    """Which report a sweep gets: "coopnav" (Fig. A.6), "lighthouse" (Table A.1) or "grid" (Table A.5)."""
    if plan.get("trainer") == "coopnav":
        return "coopnav"
    return "lighthouse" if {t.task for t in plan["trials"]} == {"lighthouse"} else "grid"


def _merged_report(outs: list[Path], m: int, reps: int, seed: int, report_dir: str | Path | None,
                   released: str | Path | None) -> list[Path]:
    if report_dir is None:
        raise SweepError("a report over several sweeps needs --report-dir (where to write it)")
    names, groups, seen = [], [], {}
    for out in outs:
        plan = load_plan(out)
        if _report_kind(plan) != "grid":
            raise SweepError(f"{out}: only random-search grid-task sweeps can be reported together "
                             "(CoopNav and Lighthouse sweeps have their own reports)")
        names.append(plan["name"])
        for group in load_groups(out)[1]:
            key = (group.column, group.routine)
            if key in seen:
                raise SweepError(f"{group.routine} on {group.column} is in both {seen[key]} and {out}")
            seen[key] = out
            groups.append(group)
    return _write_grid_reports(" + ".join(names), groups, Path(report_dir), m, reps, seed, released)


def _write_grid_reports(name: str, groups: list[Group], dest: Path, m: int, reps: int, seed: int,
                        released: str | Path | None = None) -> list[Path]:
    dest.mkdir(parents=True, exist_ok=True)
    rows = table_rows(groups, m, reps, seed)
    table = table_markdown(groups, m, rows=rows)
    note = (f"\n\nA cell: expected max over m = {m} random hyperparameter draws of the final validation reward, "
            "estimated from all n draws (an unbiased U-statistic), and in brackets its bootstrap band (25th-75th "
            f"percentiles of {reps} resamples of the n draws, the kind of band Fig. 5 shades); paper: appendix Table A.5 (about "
            "300k steps on PoisonedDoors, 1M on MiniGrid). Bold: the best of the column. `table.csv` has the "
            "same cells, and whether the paper's value lies in the band, give or take its rounding (0.005).\n")
    (dest / "table.md").write_text(f"# {name}\n\n" + table + note)
    with open(dest / "table.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    written = [dest / "table.md", dest / "table.csv",
               plot_expected_max_vs_steps(groups, dest / "expected_max_vs_steps.png", m, reps, seed),
               plot_expected_max_vs_budget(groups, dest / "expected_max_vs_budget.png", reps, seed)]
    (dest / "aggregates.md").write_text(f"# {name}: aggregates across tasks\n\n"
                                        + aggregates_markdown(groups, reps, seed, m))
    written.append(dest / "aggregates.md")
    if released is not None:
        from coopnav_advisor.experiments.released import write_comparison

        written += write_comparison(groups, released, dest, m, seed=seed)
    return written
