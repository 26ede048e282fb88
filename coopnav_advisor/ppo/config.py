"""One dataclass for a grid-task training run; the ``advisor-grid-train`` CLI maps onto it 1:1."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Optional

from coopnav_advisor.grid import CROSSING_TASKS, TASKS
from coopnav_advisor.grid.crossing import EXPERTS
from coopnav_advisor.grid.lighthouse import TEST_GOALS
from coopnav_advisor.ppo.routines import METHODS

__all__ = ["TrainConfig", "TASK_DEFAULTS", "APPENDIX_READING"]

#: Per-task defaults; ``None`` in a config means "use this table". Budgets and evaluation are the
#: released code's: PoisonedDoors 300k steps, MiniGrid 1M, 2D-Lighthouse 300k; its runs were tested
#: on 1000 fixed episodes (Lighthouse 200) at 4 checkpoints (Lighthouse 1, at the end). lr and alpha
#: are searched in the paper; these are starting points (Lighthouse: the released fixed values).
TASK_DEFAULTS: dict[str, dict[str, float]] = {
    "poisoned_doors": {"lr": 1e-3, "alpha": 4.0, "total_steps": 300_000, "evals": 4, "eval_episodes": 1000},
    "lighthouse": {"lr": 0.0242, "alpha": 20.0, "total_steps": 300_000, "evals": 1, "eval_episodes": 200},
    **{task: {"lr": 1e-3, "alpha": 4.0, "total_steps": 1_000_000, "evals": 4, "eval_episodes": 1000}
       for task in CROSSING_TASKS},
}
#: What runs trained before the released code's rules became the defaults used, for the fields
#: added then (a recorded config without them was trained this way).
APPENDIX_READING = {
    "lr_schedule": "constant", "clip_value_loss": False, "adv_norm_scope": "minibatch", "adam_eps": 1e-5,
    "head_init": "small", "early_stop": False, "corruption": "current", "repeat_failed_for": 0,
    "lights_out": "distinct", "start_state": "zeros", "lighthouse_teacher": "wall_follower",
    "lighthouse_features": "one_hot", "crossing_expert": "forward_first",
    "lighthouse_test_goals": "balanced",
}
CHOICES = {
    "lr_schedule": ("linear", "constant"),
    "adv_norm_scope": ("rollout", "minibatch"),
    "head_init": ("orthogonal", "small"),
    "start_state": ("learned", "zeros"),
    "corruption": ("sticky", "current"),
    "lights_out": ("zeros", "distinct"),
    "lighthouse_teacher": ("released", "wall_follower"),
    "lighthouse_features": ("design", "one_hot"),
    "crossing_expert": EXPERTS,
    "lighthouse_test_goals": TEST_GOALS,
    "eval_sampling": ("shared", "per_run"),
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
    total_steps: Optional[int] = None  # environment steps (summed over parallel envs); None: the task's
    num_envs: int = 20  # parallel environments ("processes sampling rollouts")
    rollout_steps: int = 100
    num_minibatches: int = 2  # 20 envs / 2 = 10 rollouts per minibatch (Table A.3)
    epochs: int = 4
    lr: Optional[float] = None  # None: TASK_DEFAULTS[task]["lr"]
    lr_schedule: str = "linear"  # linear: decayed to 0 over the run (released code); constant
    alpha: Optional[float] = None  # ADVISOR temperature; None: TASK_DEFAULTS[task]["alpha"]
    stage_split: float = 0.5  # fraction of training in the first stage (two-stage methods, DAgger decay)
    static_weight: Optional[float] = None  # bc_ppo: None = il + rl (released); w = w*il + (1-w)*rl
    gamma: float = 0.99
    gae_lambda: float = 1.0
    clip: float = 0.1  # PPO clip epsilon, decayed linearly to 0 within each stage when clip_decay
    clip_decay: bool = True
    clip_value_loss: bool = True  # AllenAct's clipped value loss (same clip)
    vf_coef: float = 0.5
    ent_coef: float = 0.01
    max_grad_norm: float = 0.5
    norm_adv: bool = True
    adv_norm_scope: str = "rollout"  # rollout: one mean/std per rollout (released); minibatch
    adam_eps: float = 1e-8  # torch's default, as the released code
    head_init: str = "orthogonal"  # orthogonal: released (gain 1, LSTM orthogonal); small: actor gain 0.01
    start_state: str = "learned"  # recurrent models' episode-start state: learned (released) or zeros
    early_stop: Optional[bool] = None  # stop near optimal (lighthouse's released criterion); None: lighthouse only
    # task arguments
    world_radius: int = 15  # lighthouse: R
    view_radius: int = 1  # lighthouse: i
    expert_view_radius: Optional[int] = None  # lighthouse: j (None: = view_radius)
    lighthouse_teacher: str = "released"  # lighthouse: the released code's optimal teacher, or wall_follower (ours before)
    lighthouse_features: str = "design"  # lighthouse: the released factorial design of the observation, or one_hot
    lighthouse_test_goals: str = "released"  # lighthouse evaluation: the released test set's corners, or balanced
    max_steps: Optional[int] = None  # None: 1000 (lighthouse), 100 (poisoned_doors), 4 * size^2 (crossing)
    corruption: str = "sticky"  # corrupt-expert tasks: sticky (released) or current (appendix)
    repeat_failed_for: Optional[int] = None  # crossing: replay failed layouts for this many steps; None: task's
    lights_out: str = "zeros"  # switch tasks: zeros (released) or distinct codes (appendix A.8)
    crossing_expert: str = "released"  # crossing: the released expert's shortest paths, or forward_first (ours before)
    # demonstration routines (bc_demo, bc_demo_ppo, advisor_demo_ppo, gail)
    demos: Optional[str] = None  # dataset .npz (coopnav_advisor.grid.demos), made there if missing; None: <out_dir>/demos/<name>
    # evaluation, outputs, machine
    eval_every: Optional[int] = None  # steps between evaluations (0: only at the end); None: the task's
    eval_episodes: Optional[int] = None  # fixed validation episodes per evaluation; None: the task's
    eval_sampling: str = "shared"  # the evaluation's action samples: one stream for every run, or per_run (its seed's)
    checkpoint_every: int = 0  # steps between kept checkpoints (0: none; last.pt is written at every evaluation)
    out_dir: str = "runs"
    name: Optional[str] = None  # run directory name (None: <task>-<method>-s<seed>[-i<i>j<j>])
    torch_threads: int = 1
    progress: bool = True  # tqdm progress bar
    tensorboard: bool = False  # also write metrics.csv and eval.csv to <run>/tensorboard (needs tensorboard)

    @classmethod
    def from_run_json(cls, data: dict) -> "TrainConfig":
        """The config of a recorded run (``config.json`` or a checkpoint card). Fields that a run
        recorded before they existed take the values it was trained with (``APPENDIX_READING``),
        not today's defaults; unknown keys are an error naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown config fields {', '.join(unknown)}")
        return cls(**{**{k: v for k, v in APPENDIX_READING.items() if k not in data}, **data})

    def resolved(self) -> "TrainConfig":
        """A validated copy with every ``None`` default filled in."""
        c = dataclasses.replace(self)
        if c.task not in TASKS:
            raise ValueError(f"unknown task {c.task!r}; allowed: {', '.join(TASKS)}")
        if c.method not in METHODS:
            raise ValueError(f"unknown method {c.method!r}; allowed: {', '.join(METHODS)}")
        defaults = TASK_DEFAULTS[c.task]
        for name, allowed in CHOICES.items():
            if getattr(c, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {getattr(c, name)!r}")
        if c.lr is None:
            c.lr = defaults["lr"]
        if c.alpha is None:
            c.alpha = defaults["alpha"]
        if c.total_steps is None:
            c.total_steps = int(defaults["total_steps"])
        if c.eval_episodes is None:
            c.eval_episodes = int(defaults["eval_episodes"])
        if c.eval_every is None and isinstance(c.total_steps, int) and c.total_steps > 0:
            evals = int(defaults["evals"])
            c.eval_every = 0 if evals <= 1 else -(-c.total_steps // evals)
        if c.early_stop is None:
            c.early_stop = c.task == "lighthouse"
        if c.repeat_failed_for is None:
            c.repeat_failed_for = int(CROSSING_TASKS[c.task]["repeat_failed_for"]) if c.task in CROSSING_TASKS else 0
        if c.expert_view_radius is None:
            c.expert_view_radius = c.view_radius
        if c.max_steps is None:
            c.max_steps = (1000 if c.task == "lighthouse" else
                           4 * CROSSING_TASKS[c.task]["size"] ** 2 if c.task in CROSSING_TASKS else 100)
        for name in ("total_steps", "num_envs", "rollout_steps", "num_minibatches", "epochs", "eval_episodes",
                     "torch_threads", "world_radius", "view_radius", "expert_view_radius", "max_steps"):
            value = getattr(c, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name in ("eval_every", "checkpoint_every", "repeat_failed_for"):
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
        if c.static_weight is not None and not 0.0 <= c.static_weight <= 1.0:
            raise ValueError(f"static_weight must be None (the plain sum il + rl) or in [0, 1], got {c.static_weight!r}")
        if not c.adam_eps > 0:
            raise ValueError(f"adam_eps must be > 0, got {c.adam_eps!r}")
        for name in ("gamma", "gae_lambda"):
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

    def env_kwargs(self, validation: bool = False) -> dict:
        """Task arguments for ``coopnav_advisor.grid.make_batched`` (of a resolved config).

        ``validation``: the evaluation episodes' env (crossing: layouts from the validation half of
        the seed range, and no failed-layout repetition, as the released code's test sampler; and
        no expert, which evaluation never asks for).
        """
        if self.task == "lighthouse":
            return {"world_radius": self.world_radius, "view_radius": self.view_radius,
                    "expert_view_radius": self.expert_view_radius, "max_steps": self.max_steps,
                    "teacher": self.lighthouse_teacher}
        if self.task in CROSSING_TASKS:
            return {"max_steps": self.max_steps, "corruption": self.corruption, "lights_out": self.lights_out,
                    "repeat_failed_for": 0 if validation else self.repeat_failed_for,
                    "seed_split": "validation" if validation else "train",
                    "expert": None if validation else self.crossing_expert}
        return {"max_steps": self.max_steps}
