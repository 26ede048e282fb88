"""Single-agent grid tasks of the ADVISOR paper: PoisonedDoors, 2D-Lighthouse and MiniGrid
Lava/WallCrossing (``crossing``: switch and corrupt-expert variants), with experts.

Each task is one numpy implementation stepped in batches (``Batched*``) plus a thin Gymnasium
``Env`` view over a batch of one. Nothing here imports a learning library.
"""

from coopnav_advisor.grid.crossing import CROSSING_TASKS, BatchedCrossing, CrossingTaskEnv
from coopnav_advisor.grid.lighthouse import BatchedLighthouse, LighthouseEnv, expert_mean_episode_length
from coopnav_advisor.grid.poisoned_doors import BatchedPoisonedDoors, PoisonedDoorsEnv

__all__ = [
    "BatchedLighthouse",
    "LighthouseEnv",
    "BatchedPoisonedDoors",
    "PoisonedDoorsEnv",
    "expert_mean_episode_length",
    "BatchedCrossing",
    "CrossingTaskEnv",
    "CROSSING_TASKS",
    "make_batched",
    "TASKS",
]

TASKS = ("poisoned_doors", "lighthouse", *CROSSING_TASKS)


def make_batched(task: str, num_envs: int, seed: int | None = None, **kwargs):
    """The batched core of ``task`` (one of ``TASKS``) with task arguments ``kwargs``."""
    if task == "poisoned_doors":
        return BatchedPoisonedDoors(num_envs, seed=seed, **kwargs)
    if task == "lighthouse":
        return BatchedLighthouse(num_envs, seed=seed, **kwargs)
    if task in CROSSING_TASKS:
        return BatchedCrossing.from_task(task, num_envs, seed=seed, **kwargs)
    raise ValueError(f"unknown task {task!r}; allowed: {', '.join(TASKS)}")
