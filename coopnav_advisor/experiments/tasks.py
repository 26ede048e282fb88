"""The two trainers a sweep can drive, behind one small interface.

A ``Trainer`` knows, for its tasks, which config dataclass describes a run, which routines
exist, how to start or resume a run in a given directory, whether a run directory holds a
finished run, and how to read its validation curve. Only the trainers' public functions are used:
``coopnav_advisor.ppo.train`` (grid tasks) and ``coopnav_advisor.maddpg.train`` (CoopNav).
Config fields are read generically (``dataclasses.fields``), so fields added to either config
are available to sweeps without a change here.
"""

from __future__ import annotations

import csv
import dataclasses
import inspect
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

__all__ = ["Trainer", "GRID", "COOPNAV", "trainer_for", "all_tasks"]


@dataclass(frozen=True)
class Trainer:
    """How a sweep drives one trainer. See the module docstring."""

    name: str
    tasks: Callable[[], tuple[str, ...]]
    routines: Callable[[], tuple[str, ...]]
    config_class: Callable[[], type]
    #: fields the sweep sets itself (an error in a spec's [fixed], [grid] or [space])
    reserved: tuple[str, ...]
    #: the config field holding the training budget, in environment steps
    budget_field: str
    #: file whose presence marks a finished run; file a killed run resumes from
    done_file: str
    checkpoint_file: str
    #: curve file, its step column, its validation-reward column and its other metric columns
    curve_file: str
    reward_column: str
    metric_columns: tuple[str, ...]
    #: config values written to trials.csv for every trial (besides the varied hyperparameters)
    report_fields: tuple[str, ...] = ()
    #: the parameters in which the trials of one population may differ (empty: no populations)
    draw_fields: tuple[str, ...] = ()

    def fields(self) -> dict[str, dataclasses.Field]:
        return {f.name: f for f in dataclasses.fields(self.config_class())}

    def make_config(self, task: str, routine: str, params: dict[str, Any], run_dir: Path, threads: int) -> Any:
        """The resolved config of one trial (raises ValueError naming a bad field)."""
        cls = self.config_class()
        if self.name == "grid":
            config = cls(task=task, method=routine, **params, out_dir=str(run_dir.parent), name=run_dir.name,
                         progress=False, torch_threads=threads)
        else:
            config = cls(method=routine, **params, torch_threads=threads)
        return config.resolved()

    def finished(self, run_dir: Path) -> bool:
        return (run_dir / self.done_file).is_file()

    def resumable(self, run_dir: Path) -> bool:
        # a checkpoint's card is written after its tensors: a kill between the two leaves a first
        # checkpoint without its card, which cannot be resumed (later ones keep the earlier card)
        path = run_dir / self.checkpoint_file
        return path.is_file() and path.with_suffix(".json").is_file()

    def train(self, config: Any, run_dir: Path, resume: bool) -> None:
        """Train (or, with ``resume``, continue) the run of ``config`` in ``run_dir``."""
        if self.name == "coopnav":
            from coopnav_advisor.maddpg import train

            train(config, run_dir, resume=resume, progress=False)
            return
        from coopnav_advisor.ppo import train

        if not resume:
            train(config)
            return
        if "resume" not in inspect.signature(train).parameters:
            raise RuntimeError(
                f"{run_dir} holds a checkpoint ({self.checkpoint_file}) to resume from, but the installed grid "
                "trainer's train() takes no resume argument; delete that directory to start the trial over")
        train(config, resume=True)

    def supports_population(self, task: str, routine: str) -> bool:
        """Whether trials of ``routine`` on ``task`` can train side by side (``train_population``)."""
        if not self.draw_fields:
            return False
        from coopnav_advisor.ppo.population import supports

        return supports(task, routine)

    def check_population(self, configs: list[Any]) -> None:
        """A ValueError if the runs of ``configs`` cannot train as one population."""
        from coopnav_advisor.ppo.population import check_population

        check_population(configs)

    def train_population(self, configs: list[Any], resume: bool) -> None:
        """Train the runs of ``configs`` as one population; with ``resume``, those with a
        checkpoint continue from it."""
        from coopnav_advisor.ppo.population import train_population

        train_population(configs, resume=resume)

    def curve(self, run_dir: Path) -> list[dict[str, Any]]:
        """The run's validation curve: one dict per evaluation with step, reward, the other metrics."""
        with open(run_dir / self.curve_file, newline="") as f:
            rows = list(csv.DictReader(f))
        curve = []
        for row in rows:
            if row.get(self.reward_column, "") == "":
                continue
            point = {"step": int(float(row["step"])), "reward": float(row[self.reward_column])}
            for column in self.metric_columns:
                value = row.get(column, "")
                point[column] = float(value) if value not in ("", None) else math.nan
            curve.append(point)
        return curve


def _grid_tasks() -> tuple[str, ...]:
    from coopnav_advisor.grid import TASKS

    return tuple(TASKS)


def _grid_routines() -> tuple[str, ...]:
    from coopnav_advisor.ppo.routines import METHODS

    return tuple(METHODS)


def _grid_config() -> type:
    from coopnav_advisor.ppo import TrainConfig

    return TrainConfig


def _coopnav_routines() -> tuple[str, ...]:
    from coopnav_advisor.maddpg import METHODS

    return tuple(METHODS)


def _coopnav_config() -> type:
    from coopnav_advisor.maddpg import TrainConfig

    return TrainConfig


GRID = Trainer(
    name="grid", tasks=_grid_tasks, routines=_grid_routines, config_class=_grid_config,
    reserved=("task", "method", "out_dir", "name", "progress", "torch_threads"),
    budget_field="total_steps", done_file="summary.json", checkpoint_file="checkpoints/last.pt",
    curve_file="eval.csv", reward_column="mean_return",
    metric_columns=("mean_episode_length", "success_rate", "wall_time"),
    draw_fields=("seed", "lr", "alpha", "stage_split"),
)
COOPNAV = Trainer(
    name="coopnav", tasks=lambda: ("coopnav",), routines=_coopnav_routines, config_class=_coopnav_config,
    reserved=("method", "torch_threads"),
    budget_field="steps", done_file="done.json", checkpoint_file="checkpoint.pt",
    curve_file="metrics.csv", reward_column="return_mean",
    metric_columns=("return_std", "mpe2_return", "collisions", "covered", "advisor_weight", "wall_time"),
    report_fields=("visibility",),
)


def all_tasks() -> dict[str, Trainer]:
    """Every task name a spec may use, and the trainer that runs it."""
    return {**{task: GRID for task in GRID.tasks()}, **{task: COOPNAV for task in COOPNAV.tasks()}}


def trainer_for(task: str) -> Trainer:
    tasks = all_tasks()
    if task not in tasks:
        raise ValueError(f"unknown task {task!r}; allowed: {', '.join(tasks)}")
    return tasks[task]
