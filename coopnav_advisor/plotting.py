"""Learning curves of CoopNav runs: reward against environment steps, as the paper's Fig. A.6.

Runs are found from their ``config.json`` + ``metrics.csv`` and grouped by (visibility, method,
and for ADVISOR its alpha); each group is drawn as the mean over its seeds with a band of one
sample standard deviation (ddof = 1; no band for a single seed), and the teacher's level as a
dashed line. Runs of different lengths are compared on the steps they share.
A run that has neither ``done.json`` nor an evaluation at its configured steps (still training,
or stopped) is unfinished: the legend names it with its last step, and the table marks it. When
a group has finished runs, its mean is over those, and each unfinished run is a thin dashed line.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

METHOD_LABELS = {"advisor": "ADVISOR", "dagger": "DAgger (IL)", "bc_rl_static": "IL+RL static",
                 "rl": "RL (MADDPG+PIC)"}
METHOD_ORDER = ["advisor", "dagger", "bc_rl_static", "rl"]
METHOD_COLORS = {"advisor": "#c44e52", "dagger": "#4c72b0", "bc_rl_static": "#55a868", "rl": "#8c8c8c"}


@dataclass
class Run:
    path: Path
    method: str
    visibility: float
    seed: int
    steps: np.ndarray
    returns: np.ndarray
    finished: bool = True
    alpha: float | None = None  # ADVISOR's temperature (None for the other methods)


@dataclass
class Group:
    method: str
    visibility: float
    runs: list[Run]
    alpha: float | None = None  # ADVISOR's temperature (None for the other methods)

    def curve(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Steps shared by every run, and the mean and sample sd over runs at those steps."""
        shared = sorted(set.intersection(*(set(r.steps.tolist()) for r in self.runs)))
        table = np.array([[r.returns[list(r.steps).index(s)] for s in shared] for r in self.runs])
        return np.array(shared), table.mean(axis=0), sample_sd(table, axis=0)

    def averaged(self) -> "Group":
        """The runs the drawn mean is over: the finished ones, or all when none has finished (a
        finished seed's curve is not cut short by one still running)."""
        finished = [r for r in self.runs if r.finished]
        return Group(self.method, self.visibility, finished, self.alpha) if finished else self

    def label(self) -> str:
        """Legend text: method, the seeds of the mean, and any unfinished run with its last step
        (drawn dashed on its own when the mean is over the finished runs)."""
        name = METHOD_LABELS.get(self.method, self.method)
        text = f"{name}{'' if self.alpha is None else f' alpha {self.alpha:g}'} (n={len(self.averaged().runs)})"
        unfinished = [r for r in self.runs if not r.finished]
        if unfinished:
            text += ("; unfinished" + (", dashed" if len(unfinished) < len(self.runs) else "") + ": "
                     + ", ".join(f"seed {r.seed} at step {int(r.steps[-1]):,}" for r in unfinished))
        return text

    def value_at(self, step: int) -> tuple[float, float] | None:
        """Mean and sample sd over runs of the last evaluation at or before ``step``."""
        values = []
        for run in self.runs:
            before = run.returns[run.steps <= step]
            if len(before) == 0:
                return None
            values.append(before[-1])
        return float(np.mean(values)), float(sample_sd(np.array(values)))


def sample_sd(values: np.ndarray, axis: int = 0) -> np.ndarray:
    """Sample standard deviation (ddof = 1) over seeds; 0 for a single seed (no spread known)."""
    if values.shape[axis] < 2:
        return np.zeros(np.delete(values.shape, axis)) if values.ndim > 1 else np.float64(0.0)
    return values.std(axis=axis, ddof=1)


def find_runs(paths: list[str | Path]) -> list[Run]:
    """Every run under ``paths`` (each a run directory or a folder of them)."""
    runs = []
    for given in paths:
        given = Path(given)
        if not given.exists():
            raise FileNotFoundError(f"{str(given)!r} does not exist")
        candidates = [given] if (given / "metrics.csv").is_file() else sorted(
            p.parent for p in given.rglob("metrics.csv"))
        for run_dir in candidates:
            run = load_run(run_dir)
            if run is not None:
                runs.append(run)
    if not runs:
        raise ValueError(
            f"no runs found under {', '.join(map(str, paths))}: a run directory holds config.json and "
            "metrics.csv (as coopnav-train writes them)"
        )
    return runs


def load_run(run_dir: Path) -> Run | None:
    """The run in ``run_dir`` (config.json + metrics.csv), or None when it holds no CoopNav evaluation."""
    config_path = run_dir / "config.json"
    if not config_path.is_file():
        return None
    config = json.loads(config_path.read_text())
    if "method" not in config or "visibility" not in config:
        return None  # not a CoopNav run (e.g. a grid-task run)
    with open(run_dir / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("return_mean")]
    if not rows:
        return None
    return Run(run_dir, config["method"], float(config["visibility"]), int(config.get("seed", 0)),
               np.array([int(r["step"]) for r in rows]), np.array([float(r["return_mean"]) for r in rows]),
               finished=_finished(run_dir, config, int(rows[-1]["step"])), alpha=advisor_alpha(config))


def advisor_alpha(config: dict) -> float | None:
    """ADVISOR's alpha in a run's config; None for the other methods (they do not use it)."""
    return float(config["alpha"]) if config.get("method") == "advisor" and "alpha" in config else None


def _finished(run_dir: Path, config: dict, last_step: int) -> bool:
    """A run is finished when it wrote done.json, or (a copy of its small files, as committed
    under results/) when its last evaluation reached its configured steps."""
    return (run_dir / "done.json").is_file() or last_step >= int(config.get("steps", math.inf))


def group_runs(runs: list[Run]) -> list[Group]:
    """Runs grouped by (visibility, method, alpha), in visibility, then METHOD_ORDER, then alpha
    order (ADVISOR runs of different alphas are different groups)."""
    groups: dict[tuple[float, str, float | None], list[Run]] = defaultdict(list)
    for run in runs:
        groups[(run.visibility, run.method, run.alpha)].append(run)
    order = {m: i for i, m in enumerate(METHOD_ORDER)}
    keys = sorted(groups, key=lambda k: (k[0], order.get(k[1], len(order)), k[1], -math.inf if k[2] is None else k[2]))
    return [Group(method, vis, sorted(groups[(vis, method, alpha)], key=lambda r: r.seed), alpha)
            for vis, method, alpha in keys]


#: Colours of ADVISOR at alphas other than the released 0.4 (which keeps the method's colour).
OTHER_ALPHA_COLORS = ["#dd8452", "#8172b3", "#937860", "#da8bc3", "#64b5cd"]


def group_color(group: Group, groups: list[Group]) -> str | None:
    """The group's line colour: its method's; ADVISOR at another alpha than the released one gets
    one of OTHER_ALPHA_COLORS (the same alpha the same colour in every panel of ``groups``)."""
    from coopnav_advisor.maddpg.learner import LearnerSettings

    released = LearnerSettings().alpha
    if group.method != "advisor" or group.alpha is None or math.isclose(group.alpha, released):
        return METHOD_COLORS.get(group.method)
    others = sorted({g.alpha for g in groups if g.method == "advisor" and g.alpha is not None
                     and not math.isclose(g.alpha, released)})
    return OTHER_ALPHA_COLORS[others.index(group.alpha) % len(OTHER_ALPHA_COLORS)]


def teacher_level(teacher: str | Path | None = None) -> float | None:
    """The teacher's evaluated return, read from its card (the shipped teacher by default)."""
    from coopnav_advisor.teachers import shipped_teacher_path

    path = Path(teacher) if teacher is not None else shipped_teacher_path()
    card = path.with_suffix(".json")
    if not card.is_file():
        return None
    evaluation = json.loads(card.read_text()).get("evaluation", {})
    return evaluation.get("return_mean")


def teacher_return_at(visibility: float, teacher: str | Path | None = None,
                      episodes: int = 1000) -> float:
    """The teacher's return when it acts on observations of ``visibility``: the imitation gap's
    other side (what copying the teacher exactly would score)."""
    from coopnav_advisor.evaluation import evaluate
    from coopnav_advisor.teachers import load_teacher

    return evaluate(load_teacher(teacher), visibility, episodes=episodes, seed=7)["return_mean"]


def plot_groups(groups: list[Group], out: str | Path, teacher_return: float | None = None,
                title: str | None = None, teacher_at: dict[float, float] | None = None,
                columns: int | None = None) -> Path:
    """One panel per visibility (``columns`` panels a row; default all in one row): each group's
    mean ± sample sd over its seeds, the teacher's level dashed, the teacher acting at the
    panel's visibility dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    visibilities = sorted({g.visibility for g in groups})
    cols = min(len(visibilities), columns or len(visibilities))
    rows = math.ceil(len(visibilities) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.5 * cols, 4.2 * rows), squeeze=False)
    for ax in axes.flat[len(visibilities):]:
        ax.set_visible(False)
    for ax, vis in zip(axes.flat, visibilities):
        for group in (g for g in groups if g.visibility == vis):
            averaged = group.averaged()
            steps, mean, std = averaged.curve()
            color = group_color(group, groups)
            ax.plot(steps / 1e6, mean, color=color, label=group.label(), lw=1.8)
            ax.fill_between(steps / 1e6, mean - std, mean + std, color=color, alpha=0.18, lw=0)
            for run in (r for r in group.runs if not r.finished and averaged.runs is not group.runs):
                ax.plot(run.steps / 1e6, run.returns, color=color, lw=0.9, ls="--")
        if teacher_return is not None:
            ax.axhline(teacher_return, color="black", ls="--", lw=1.2,
                       label=f"teacher, full visibility ({teacher_return:.0f})")
        if teacher_at and vis in teacher_at and not math.isinf(vis):
            ax.axhline(teacher_at[vis], color="black", ls=":", lw=1.2,
                       label=f"teacher acting at visibility {vis:g} ({teacher_at[vis]:.0f})")
        vis_label = "full" if math.isinf(vis) else f"{vis:g}"
        ax.set_title(title or f"CoopNav, visibility {vis_label}")
        ax.set_xlabel("environment steps (millions)")
        ax.set_ylabel("mean episode return (paper units)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def summary_table(groups: list[Group], early_step: int = 200_000) -> str:
    """Per (visibility, method): seeds, final mean return, and the return at ``early_step``."""
    lines = [f"{'visibility':>10}  {'method':<14} {'seeds':>5}  {'final':>16}  {'at %.1fM' % (early_step / 1e6):>16}  final step  unfinished"]
    for g in groups:
        final_step = min(int(r.steps[-1]) for r in g.runs)
        final = g.value_at(final_step)
        early = g.value_at(early_step)
        fmt = lambda v: "n/a" if v is None else f"{v[0]:8.1f} ± {v[1]:5.1f}"
        vis = "inf" if math.isinf(g.visibility) else f"{g.visibility:g}"
        method = g.method if g.alpha is None else f"{g.method} a={g.alpha:g}"
        unfinished = ",".join(f"seed {r.seed}" for r in g.runs if not r.finished) or "-"
        lines.append(f"{vis:>10}  {method:<14} {len(g.runs):>5}  {fmt(final):>16}  {fmt(early):>16}  "
                     f"{final_step:>10}  {unfinished}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="coopnav-plot",
                                     description="Plot CoopNav learning curves (reward vs environment steps).")
    parser.add_argument("runs", nargs="+", help="run directories, or folders holding them")
    parser.add_argument("--out", default="coopnav_curves.png", help="figure path (.png, .pdf, .svg)")
    parser.add_argument("--table", action="store_true", help="also print final and 0.2M-step returns")
    parser.add_argument("--teacher", default=None, help="teacher checkpoint whose card gives the dashed level")
    parser.add_argument("--early-step", type=int, default=200_000)
    parser.add_argument("--no-teacher-at", action="store_true",
                        help="skip the dotted line of the teacher acting at the students' visibility")
    args = parser.parse_args(argv)
    try:
        groups = group_runs(find_runs(args.runs))
    except (ValueError, FileNotFoundError) as err:
        parser.exit(2, f"coopnav-plot: error: {err}\n")
    teacher_at = {}
    if not args.no_teacher_at:
        teacher_at = {v: teacher_return_at(v, args.teacher) for v in {g.visibility for g in groups}
                      if not math.isinf(v)}
    out = plot_groups(groups, args.out, teacher_level(args.teacher), teacher_at=teacher_at)
    print(f"figure written to {out}")
    if args.table:
        print(summary_table(groups, args.early_step))
    return 0
