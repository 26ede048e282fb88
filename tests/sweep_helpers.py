"""Shared pieces of the sweep tests: tiny PoisonedDoors specs and readers of a sweep's files."""

import csv
import textwrap
from collections import Counter
from pathlib import Path

from coopnav_advisor.experiments.executors import population_units, read_events, run_unit


def write_spec(path: Path, *, routines=("advisor", "bc"), draws=2, total_steps=4000, eval_every=2000,
               name="tiny", extra="") -> Path:
    """A PoisonedDoors sweep of a few thousand steps per trial (seconds each)."""
    path.write_text(textwrap.dedent(f"""
        name = "{name}"
        task = "poisoned_doors"
        routines = {list(routines)!r}
        draws = {draws}
        seed = 0
        [fixed]
        total_steps = {total_steps}
        eval_every = {eval_every}
        eval_episodes = 20
    """).replace("'", '"') + extra)
    return path


def write_lighthouse_spec(path: Path, *, view_radius=(1, 3), seeds=(0,)) -> Path:
    """A 2D-Lighthouse grid of ADVISOR and BC, 800 steps per trial on 4 envs, 8 test episodes."""
    path.write_text(textwrap.dedent(f"""
        name = "tiny-lh"
        task = "lighthouse"
        [fixed]
        total_steps = 800
        num_envs = 4
        rollout_steps = 50
        max_steps = 40
        eval_episodes = 8
        [grid]
        method = ["advisor", "bc"]
        view_radius = {list(view_radius)}
        seed = {list(seeds)}
    """))
    return path


def write_coopnav_spec(path: Path, *, name: str, steps: int, grid: str) -> Path:
    """A CoopNav sweep of tiny runs (20 environments, batch 64, 5 evaluation episodes every 500
    steps); ``grid``: the [grid] table's lines."""
    path.write_text(textwrap.dedent(f"""
        name = "{name}"
        task = "coopnav"
        [fixed]
        steps = {steps}
        num_envs = 20
        batch_size = 64
        warmup = 200
        eval_every = 500
        eval_episodes = 5
        [grid]
    """) + textwrap.dedent(grid))
    return path


def read_trials_csv(out: Path) -> list[dict]:
    with open(out / "trials.csv", newline="") as f:
        return list(csv.DictReader(f))


def events_by_kind(out: Path, kind: str) -> Counter:
    return Counter(e["trial_id"] for e in read_events(out / "runs") if e["event"] == kind)


def metrics_by_trial(rows: list[dict]) -> dict:
    """trial id -> [(step, reward, episode length, success rate)]: everything but wall times."""
    table: dict = {}
    for r in rows:
        table.setdefault(r["trial_id"], []).append(
            (int(r["step"]), float(r["reward"]), float(r["mean_episode_length"]), float(r["success_rate"])))
    return table


class InProcess:
    """An executor running trials one after another in the test's own process (no pool to start)."""

    jobs = 1

    def describe(self):
        return "this process"

    def run(self, todo, runs_root, threads, population=1):
        for unit in population_units(todo, population):
            try:
                yield from zip(unit, run_unit(unit, runs_root, threads))
            except Exception as err:
                yield from ((trial, err) for trial in unit)
