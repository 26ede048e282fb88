"""The report of a CoopNav sweep (Fig. A.6): ``advisor-sweep report DIR [--report-dir OUT]``.

It reads the sweep directory DIR: ``plan.json`` (every planned trial), ``records.jsonl`` (the
finished trials: their validation curves and resolved configs) and, for a trial not recorded yet,
its run directory (``runs/<trial>/config.json`` and ``metrics.csv``, as the trainer writes them),
so that a sweep still running can be reported. It writes into OUT (default DIR):

- ``panel_vis<V>.png``: one panel per visibility, the return against environment steps, mean ±
  sample sd over seeds per method (ADVISOR once per alpha), the teacher's full-visibility level
  (dashed) and the teacher acting at that visibility (dotted);
- ``fig_a6.png``: every panel in one figure;
- ``table.md`` and ``table.csv``: per visibility, method and ADVISOR alpha, the final return and
  the return at 0.2M steps (mean ± sample sd, with the number of seeds in each cell), how much of
  the learning from step 0 to the end was done by 0.2M, the paper's value where it gives one, and
  which seeds are unfinished; the teacher's rows; and, where ADVISOR ran at several alphas at one
  visibility, their comparison (also ``alpha_vis<V>.png``);
- when OUT is not DIR: a copy of the sweep's ``spec.toml``, ``plan.json``, ``records.jsonl`` and
  ``trials.csv``, and of each run's small files (``runs/<trial>/``: config.json, metrics.csv,
  actor.pt + .json, done.json; no checkpoints), so that OUT can be committed and reported again.

Cells: the final return is the last evaluation of each finished seed (unfinished seeds are left
out and named); the return at 0.2M is the last evaluation at or before 0.2M steps of every seed
that got that far, finished or not. ± is the sample standard deviation over seeds (ddof = 1;
none for one seed). The teacher is evaluated here, as the committed CoopNav report does: its card's
full-visibility return, and 1000 episodes (seed 7) acting on observations of each visibility.
"""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from coopnav_advisor import plotting
from coopnav_advisor.experiments.paper import COOPNAV_TEACHER_REFERENCE, COOPNAV_VIS_1_6
from coopnav_advisor.experiments.spec import Trial
from coopnav_advisor.experiments.sweep import SweepError, load_plan, load_records
from coopnav_advisor.experiments.tasks import COOPNAV

__all__ = ["coopnav_report", "load_coopnav_sweep", "CoopNavSweep", "Row", "table_rows", "EARLY_STEP"]

EARLY_STEP = 200_000  # the paper's claim: ADVISOR does most of its learning by 0.2M steps
CSV_COLUMNS = ["visibility", "method", "alpha", "seeds_planned", "seeds_finished", "final_mean", "final_sd",
               "final_n", "early_mean", "early_sd", "early_n", "learned_by_early", "advisor_weight", "paper_final",
               "unfinished", "resumed"]


SWEEP_FILES = ("spec.toml", "plan.json", "records.jsonl", "trials.csv")
RUN_FILES = ("config.json", "metrics.csv", "actor.pt", "actor.json", "done.json")


@dataclass
class CoopNavSweep:
    """What the report needs of a sweep: its runs (finished or not), grouped, and its plan."""

    name: str
    groups: list[plotting.Group]
    planned: dict[tuple, list[Trial]]  # (visibility, method, alpha) -> the trials planned for it
    not_started: dict[tuple, list[int]]  # the same key -> seeds with no evaluation yet
    weights: dict[str, float]  # trial id -> ADVISOR's mean weight at its last evaluation (finished runs)
    teachers: set[str | None]  # the teachers the trials learn from (None: the shipped one)
    resumed: dict[tuple, list[int]]  # the same key -> seeds resumed after a kill (their config's resumed_at)


def _key(config: dict[str, Any]) -> tuple[float, str, float | None]:
    return float(config["visibility"]), config["method"], plotting.advisor_alpha(config)


def load_coopnav_sweep(out: str | Path) -> CoopNavSweep:
    """Every planned trial of the CoopNav sweep in ``out``, as a run where it has evaluated."""
    out = Path(out)
    plan = load_plan(out)
    if plan.get("trainer") != COOPNAV.name:
        raise SweepError(f"{out} holds a {plan.get('trainer')} sweep, not a CoopNav one")
    records = load_records(out)
    runs_root = out / plan.get("runs", "runs")
    runs, planned, not_started, weights, teachers, resumed = [], {}, {}, {}, set(), {}
    for trial in plan["trials"]:
        record = records.get(trial.trial_id)
        run_dir = runs_root / trial.dir_name
        if record is not None:
            config, curve = record["config"], record["curve"]
            run = plotting.Run(run_dir, config["method"], float(config["visibility"]), int(config["seed"]),
                               np.array([p["step"] for p in curve]), np.array([p["reward"] for p in curve]),
                               finished=True, alpha=plotting.advisor_alpha(config))
            weight = curve[-1].get("advisor_weight") if curve else None
            if weight is not None and not math.isnan(weight):
                weights[trial.trial_id] = float(weight)
        else:
            # not recorded yet: running, killed, or not started (then the config it would run with)
            run = plotting.load_run(run_dir) if (run_dir / "metrics.csv").is_file() else None
            config = (json.loads((run_dir / "config.json").read_text()) if run is not None else
                      COOPNAV.make_config(trial.task, trial.routine, dict(trial.params), run_dir, 1).to_json())
        key = _key(config)
        planned.setdefault(key, []).append(trial)
        teachers.add(config.get("teacher"))
        if config.get("resumed_at"):  # a resumed run refilled its replay buffer from new experience
            resumed.setdefault(key, []).append(int(config["seed"]))
        if run is None:
            not_started.setdefault(key, []).append(int(config["seed"]))
        else:
            runs.append(run)
    if not runs:
        raise SweepError(f"{out}: no trial of the sweep has evaluated yet")
    return CoopNavSweep(plan["name"], plotting.group_runs(runs), planned, not_started, weights, teachers, resumed)


def _mean_sd(values: list[float]) -> tuple[float, float | None, int]:
    n = len(values)
    if n == 0:
        return math.nan, None, 0
    return float(np.mean(values)), float(np.std(values, ddof=1)) if n > 1 else None, n


def _before(run: plotting.Run, step: int) -> float | None:
    """The run's last evaluation at or before ``step``, if the run got that far."""
    if run.steps[-1] < step:
        return None
    return float(run.returns[run.steps <= step][-1])


@dataclass
class Row:
    """One (visibility, method, alpha) of the table; cells as described in the module docstring."""

    visibility: float
    method: str
    alpha: float | None
    seeds_planned: int
    final: tuple[float, float | None, int]
    early: tuple[float, float | None, int]
    learned_by_early: float  # (early - start) / (final - start), means over the finished seeds
    advisor_weight: float | None  # mean over finished seeds of ADVISOR's weight at the last evaluation
    paper_final: float | None
    unfinished: list[str]
    resumed: list[int]  # seeds resumed after a kill

    def csv_row(self) -> dict[str, Any]:
        return {"visibility": _vis(self.visibility), "method": self.method,
                "alpha": "" if self.alpha is None else f"{self.alpha:g}", "seeds_planned": self.seeds_planned,
                "seeds_finished": self.final[2], "final_mean": _num(self.final[0]), "final_sd": _num(self.final[1]),
                "final_n": self.final[2], "early_mean": _num(self.early[0]), "early_sd": _num(self.early[1]),
                "early_n": self.early[2], "learned_by_early": _num(self.learned_by_early),
                "advisor_weight": _num(self.advisor_weight), "paper_final": _num(self.paper_final),
                "unfinished": "; ".join(self.unfinished), "resumed": " ".join(map(str, self.resumed))}


def _num(value: float | None) -> str:
    return "" if value is None or (isinstance(value, float) and math.isnan(value)) else repr(float(value))


def _vis(visibility: float) -> str:
    return "inf" if math.isinf(visibility) else f"{visibility:g}"


def _paper_final(visibility: float, method: str, alpha: float | None) -> float | None:
    """The paper's final return (visibility 1.6 only), beside ADVISOR at the released alpha only:
    the paper's numbers come from the released scripts, alpha 0.4."""
    from coopnav_advisor.maddpg.learner import LearnerSettings

    if not math.isclose(visibility, 1.6) or (alpha is not None and not math.isclose(alpha, LearnerSettings().alpha)):
        return None
    return COOPNAV_VIS_1_6.get(method)


def table_rows(sweep: CoopNavSweep, early_step: int = EARLY_STEP) -> list[Row]:
    """The table's rows, in the groups' order, then planned groups with no evaluation at all."""
    rows = []
    keys = [(g.visibility, g.method, g.alpha) for g in sweep.groups]
    by_key = dict(zip(keys, sweep.groups))
    for key in keys + sorted(set(sweep.planned) - set(keys), key=lambda k: (k[0], k[1])):
        group = by_key.get(key)
        runs = group.runs if group is not None else []
        done = [r for r in runs if r.finished]
        final = _mean_sd([float(r.returns[-1]) for r in done])
        early = _mean_sd([v for v in (_before(r, early_step) for r in runs) if v is not None])
        early_done = [_before(r, early_step) for r in done]
        learned = math.nan
        if done and all(v is not None for v in early_done):
            start = np.mean([r.returns[0] for r in done])
            learned = float((np.mean(early_done) - start) / (final[0] - start)) if final[0] != start else math.nan
        weights = [sweep.weights[t.trial_id] for t in sweep.planned.get(key, []) if t.trial_id in sweep.weights]
        unfinished = [f"seed {r.seed} at step {int(r.steps[-1]):,}" for r in runs if not r.finished]
        unfinished += [f"seed {s} not started" for s in sorted(sweep.not_started.get(key, []))]
        rows.append(Row(key[0], key[1], key[2], len(sweep.planned.get(key, [])), final, early, learned,
                        float(np.mean(weights)) if weights and key[1] == "advisor" else None,
                        _paper_final(*key), unfinished, sorted(sweep.resumed.get(key, []))))
    return rows


def _cell(value: tuple[float, float | None, int]) -> str:
    mean, sd, n = value
    if n == 0:
        return "n/a"
    return f"{mean:.1f}" + ("" if sd is None else f" ± {sd:.1f}") + f" (n={n})"


def _seeds(seeds: list[int]) -> str:
    return ", ".join(f"seed {s}" for s in seeds) or "-"


def _label(row: Row) -> str:
    name = plotting.METHOD_LABELS.get(row.method, row.method)
    return f"{name}{'' if row.alpha is None else f' (alpha {row.alpha:g})'}"


def teacher_levels(sweep: CoopNavSweep, episodes: int = 1000,
                   evaluate_at: Callable[..., float] = plotting.teacher_return_at) -> tuple[float | None, dict[float, float]]:
    """The teacher's full-visibility return (its card) and its return acting at each visibility
    of the sweep (evaluated now); none when the trials learn from different teachers."""
    if len(sweep.teachers) != 1:
        return None, {}
    (teacher,) = sweep.teachers
    visibilities = sorted({g.visibility for g in sweep.groups} | {k[0] for k in sweep.planned})
    at = {v: evaluate_at(v, teacher, episodes=episodes) for v in visibilities if not math.isinf(v)}
    return plotting.teacher_level(teacher), at


def table_markdown(sweep: CoopNavSweep, rows: list[Row], teacher_full: float | None,
                   teacher_at: dict[float, float], teacher_episodes: int, early_step: int = EARLY_STEP) -> str:
    early = f"{early_step / 1e6:g}M"
    lines = [f"# {sweep.name}", "",
             f"| visibility | method | seeds finished / planned | final return | at {early} steps | "
             f"learned by {early} | paper (final) | unfinished | resumed |", "|---|---|---|---|---|---|---|---|---|"]
    visibilities = list(dict.fromkeys(r.visibility for r in rows))
    for vis in visibilities:
        for row in (r for r in rows if r.visibility == vis):
            learned = "" if math.isnan(row.learned_by_early) else f"{100 * row.learned_by_early:.0f}%"
            lines.append(f"| {_vis(vis)} | {_label(row)} | {row.final[2]} / {row.seeds_planned} | {_cell(row.final)} | "
                         f"{_cell(row.early)} | {learned} | {'' if row.paper_final is None else f'{row.paper_final:g}'} | "
                         f"{'; '.join(row.unfinished) or '-'} | {_seeds(row.resumed)} |")
        if vis in teacher_at:
            ref = COOPNAV_TEACHER_REFERENCE.get(vis)
            lines.append(f"| {_vis(vis)} | teacher acting at {_vis(vis)} | | {teacher_at[vis]:.1f} "
                         f"({teacher_episodes} episodes) | | | {'' if ref is None else f'about {ref:g}'} | | |")
    if teacher_full is not None:
        ref = COOPNAV_TEACHER_REFERENCE.get(math.inf)
        lines.append(f"| inf | teacher (full visibility, its card) | | {teacher_full:.1f} | | | "
                     f"{'' if ref is None else f'about {ref:g}'} | | |")
    lines += ["", f"Final return: the last evaluation (mean episode return, paper units) of each finished seed; "
              f"at {early}: the last evaluation at or before {early_step:,} steps of every seed that got that far. "
              "n: the seeds in the cell; ± the sample standard deviation over them (ddof = 1). "
              f"Learned by {early}: (return at {early} - return at step 0) / (final return - return at step 0), "
              "means over the finished seeds. Resumed: seeds killed and resumed from a checkpoint, "
              "whose replay buffer was refilled from new experience. "
              "Paper: its evaluation at visibility 1.6 (the only CoopNav numbers it prints; Fig. A.6 is a "
              "figure), beside ADVISOR at the released alpha 0.4 only; the teacher's \"about\" values are the "
              "released teacher's (docs/coopnav_reference.md)."]
    lines += _alpha_markdown(rows)
    return "\n".join(lines) + "\n"


def _alpha_markdown(rows: list[Row]) -> list[str]:
    """ADVISOR at each of its alphas, at every visibility where it ran at more than one."""
    lines = []
    for vis in dict.fromkeys(r.visibility for r in rows):
        advisor = [r for r in rows if r.visibility == vis and r.method == "advisor"]
        if len(advisor) < 2:
            continue
        lines += ["", f"## ADVISOR's alpha at visibility {_vis(vis)}", "",
                  "| alpha | seeds finished / planned | final return | at 0.2M steps | mean ADVISOR weight, "
                  "last evaluation |", "|---|---|---|---|---|"]
        for row in sorted(advisor, key=lambda r: r.alpha):
            weight = "" if row.advisor_weight is None else f"{row.advisor_weight:.4f}"
            lines.append(f"| {row.alpha:g} | {row.final[2]} / {row.seeds_planned} | {_cell(row.final)} | "
                         f"{_cell(row.early)} | {weight} |")
        best = max((r for r in advisor if r.final[2]), key=lambda r: r.final[0], default=None)
        if best is not None and sum(1 for r in advisor if r.final[2]) > 1:
            others = ", ".join(f"{best.final[0] - r.final[0]:+.1f} over alpha {r.alpha:g}"
                               for r in advisor if r is not best and r.final[2])
            lines += ["", f"Highest final return: alpha {best.alpha:g} ({others})."]
    return lines


def copy_small_files(out: str | Path, dest: str | Path) -> Path:
    """Copy the sweep's own files and every run's small files (see the module docstring) from the
    sweep directory ``out`` into ``dest``; return ``dest / "runs"``."""
    out, dest = Path(out), Path(dest)
    for name in SWEEP_FILES:
        if (out / name).is_file():
            shutil.copyfile(out / name, dest / name)
    runs = load_plan(out).get("runs", "runs")
    for trial in load_plan(out)["trials"]:
        source = out / runs / trial.dir_name
        for name in RUN_FILES:
            if (source / name).is_file():
                (dest / "runs" / trial.dir_name).mkdir(parents=True, exist_ok=True)
                shutil.copyfile(source / name, dest / "runs" / trial.dir_name / name)
    return dest / "runs"


def coopnav_report(out: str | Path, report_dir: str | Path | None = None, teacher_episodes: int = 1000,
                   early_step: int = EARLY_STEP) -> list[Path]:
    """Write the report of the CoopNav sweep in ``out`` into ``report_dir`` (default ``out``)."""
    sweep = load_coopnav_sweep(out)
    dest = Path(report_dir) if report_dir is not None else Path(out)
    dest.mkdir(parents=True, exist_ok=True)
    copied = [] if dest.resolve() == Path(out).resolve() else [copy_small_files(out, dest)]
    teacher_full, teacher_at = teacher_levels(sweep, teacher_episodes)
    rows = table_rows(sweep, early_step)
    (dest / "table.md").write_text(table_markdown(sweep, rows, teacher_full, teacher_at, teacher_episodes, early_step))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(r.csv_row() for r in rows)
    teacher = [{"visibility": _vis(v), "method": "teacher", "final_mean": _num(x)} for v, x in teacher_at.items()]
    if teacher_full is not None:
        teacher.append({"visibility": "inf", "method": "teacher", "final_mean": _num(teacher_full)})
    writer.writerows(teacher)
    (dest / "table.csv").write_text(buffer.getvalue())
    written = [dest / "table.md", dest / "table.csv"]
    for vis in sorted({g.visibility for g in sweep.groups}):
        panel = [g for g in sweep.groups if g.visibility == vis]
        written.append(plotting.plot_groups(panel, dest / f"panel_vis{_vis(vis)}.png", teacher_full,
                                            teacher_at=teacher_at))
        advisor = [g for g in panel if g.method == "advisor"]
        if len(advisor) > 1:
            written.append(plotting.plot_groups(advisor, dest / f"alpha_vis{_vis(vis)}.png", teacher_full,
                                                title=f"ADVISOR's alpha, visibility {_vis(vis)}", teacher_at=teacher_at))
    written.append(plotting.plot_groups(sweep.groups, dest / "fig_a6.png", teacher_full, teacher_at=teacher_at,
                                        columns=3))
    return written + copied
