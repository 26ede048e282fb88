"""One dataclass for a grid-task training run; the ``advisor-grid-train`` CLI maps onto it 1:1."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Optional

from coopnav_advisor.grid import CROSSING_TASKS, TASKS
from coopnav_advisor.ppo.routines import METHODS

__all__ = ["TrainConfig", "TASK_DEFAULTS"]

#: Per-task defaults for the searched hyperparameters (lr, alpha); see the README for how they
#: were chosen. ``None`` in a config means "use this table".
TASK_DEFAULTS: dict[str, dict[str, float]] = {
    "poisoned_doors": {"lr": 1e-3, "alpha": 4.0},
    "lighthouse": {"lr": 0.05, "alpha": 8.0},
    # MiniGrid crossing tasks (not searched here; lr in the paper's range, alpha from {4, 8, 16, 32})
    **{task: {"lr": 1e-3, "alpha": 4.0} for task in CROSSING_TASKS},
}


@dataclass
class TrainConfig:
    """Configuration of one run of PPO (or one of the imitation routines) on a grid task.

    Field names are the CLI's flags (``--total-steps`` for ``total_steps``). See
    ``coopnav_advisor.ppo.ppo.train`` for what each PPO hyperparameter does.
    """

    task: str = "poisoned_doors"  # poisoned_doors | lighthouse | a MiniGrid crossing task (lc_once_switch ...)
    method: str = "advisor"  # one of coopnav_advisor.ppo.routines.METHODS
    seed: int = 0
    total_steps: int = 300_000  # environment steps (summed over parallel envs)
    num_envs: int = 20  # parallel environments ("processes sampling rollouts")
    rollout_steps: int = 100
    num_minibatches: int = 2  # 20 envs / 2 = 10 rollouts per minibatch (Table A.3)
    epochs: int = 4
    lr: Optional[float] = None  # None: TASK_DEFAULTS[task]["lr"]
    alpha: Optional[float] = None  # ADVISOR temperature; None: TASK_DEFAULTS[task]["alpha"]
    stage_split: float = 0.5  # fraction of training in the first stage (two-stage methods, DAgger decay)
    static_weight: float = 0.5  # imitation weight of bc_ppo's static mix
    gamma: float = 0.99
    gae_lambda: float = 1.0
    clip: float = 0.1  # PPO clip epsilon, decayed linearly to 0 when clip_decay
    clip_decay: bool = True
    vf_coef: float = 0.5
    ent_coef: float = 0.01
    max_grad_norm: float = 0.5
    norm_adv: bool = True
    # task arguments
    world_radius: int = 15  # lighthouse: R
    view_radius: int = 1  # lighthouse: i
    expert_view_radius: Optional[int] = None  # lighthouse: j (None: = view_radius)
    max_steps: Optional[int] = None  # None: 1000 (lighthouse), 11 (poisoned_doors), 4 * size^2 (crossing)
    # evaluation, outputs, machine
    eval_every: int = 20_000  # environment steps between evaluations (0: only at the end)
    eval_episodes: int = 200
    checkpoint_every: int = 0  # environment steps between checkpoints (0: only the final one)
    out_dir: str = "runs"
    name: Optional[str] = None  # run directory name (None: <task>-<method>-s<seed>[-i<i>j<j>])
    torch_threads: int = 1
    progress: bool = True  # tqdm progress bar

    def resolved(self) -> "TrainConfig":
        """A validated copy with every ``None`` default filled in."""
        c = dataclasses.replace(self)
        if c.task not in TASKS:
            raise ValueError(f"unknown task {c.task!r}; allowed: {', '.join(TASKS)}")
        if c.method not in METHODS:
            raise ValueError(f"unknown method {c.method!r}; allowed: {', '.join(METHODS)}")
        if c.lr is None:
            c.lr = TASK_DEFAULTS[c.task]["lr"]
        if c.alpha is None:
            c.alpha = TASK_DEFAULTS[c.task]["alpha"]
        if c.expert_view_radius is None:
            c.expert_view_radius = c.view_radius
        if c.max_steps is None:
            c.max_steps = (1000 if c.task == "lighthouse" else
                           4 * CROSSING_TASKS[c.task]["size"] ** 2 if c.task in CROSSING_TASKS else 11)
        for name in ("total_steps", "num_envs", "rollout_steps", "num_minibatches", "epochs", "eval_episodes",
                     "torch_threads", "world_radius", "view_radius", "expert_view_radius", "max_steps"):
            value = getattr(c, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name in ("eval_every", "checkpoint_every"):
            if getattr(c, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(c, name)!r}")
        if c.num_envs % c.num_minibatches:
            raise ValueError(f"num_envs ({c.num_envs}) must be divisible by num_minibatches ({c.num_minibatches})")
        if not (c.lr > 0 and math.isfinite(c.lr)):
            raise ValueError(f"lr must be a positive number, got {c.lr!r}")
        if not c.alpha >= 0:
            raise ValueError(f"alpha must be >= 0, got {c.alpha!r}")
        if not 0.0 < c.stage_split < 1.0:
            raise ValueError(f"stage_split must be in (0, 1), got {c.stage_split!r}")
        for name in ("static_weight", "gamma", "gae_lambda"):
            if not 0.0 <= getattr(c, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(c, name)!r}")
        for name in ("clip", "vf_coef", "ent_coef", "max_grad_norm"):
            if not getattr(c, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(c, name)!r}")
        if c.name is None:
            c.name = f"{c.task}-{c.method}-s{c.seed}"
            if c.task == "lighthouse":
                c.name += f"-i{c.view_radius}j{c.expert_view_radius}"
        return c

    def env_kwargs(self) -> dict:
        """Task arguments for ``coopnav_advisor.grid.make_batched``."""
        if self.task == "lighthouse":
            return {"world_radius": self.world_radius, "view_radius": self.view_radius,
                    "expert_view_radius": self.expert_view_radius, "max_steps": self.max_steps}
        return {"max_steps": self.max_steps}
