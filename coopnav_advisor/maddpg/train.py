"""The CoopNav training loop: batched collection, replay, the MADDPG learner, evaluation, runs.

Data flows one way: ``BatchedCoopNav`` -> actor (Gumbel-softmax; DAgger mixes in the teacher)
-> ``ReplayBuffer`` -> ``MADDPGLearner.update`` -> actor. The paper's schedule is kept step for
step although ``num_envs`` environments are stepped at once: after ``warmup`` transitions, one
update per ``update_every`` environment steps (so 100 environments give one update per batch
step), batch 1024.

A run directory holds ``config.json`` (the resolved config), ``metrics.csv`` (one row per
evaluation), ``actor.pt``/``.json`` (the acting policy at the last evaluation),
``checkpoint.pt``/``.json`` (everything needed to resume) and ``done.json`` when finished.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from coopnav_advisor.actors import RUN_KIND, gumbel_softmax_sample, save_actor
from coopnav_advisor.checkpoint import load_checkpoint, read_json, save_checkpoint
from coopnav_advisor.envs.core import BatchedCoopNav
from coopnav_advisor.evaluation import evaluate
from coopnav_advisor.maddpg.buffer import ReplayBuffer
from coopnav_advisor.maddpg.learner import (
    METHODS,
    PROJECT_V1_SETTINGS,
    TEACHER_METHODS,
    LearnerSettings,
    MADDPGLearner,
)
from coopnav_advisor.runs import CsvLog, RunDirectory, tensorboard_writer_class, write_scalars

DEFAULT_LR = {"rl": 1e-2, "dagger": 1e-2, "bc_rl_static": 5e-3, "advisor": 5e-3}
DEFAULT_LR_DECAY = {"rl": True, "dagger": True, "bc_rl_static": False, "advisor": False}
LR_SCHEDULES = ("linear", "half_linear")
DAGGER_MIXES = ("blend", "switch")
CRITIC_BATCHES = ("separate", "shared")
_LEARNER = LearnerSettings()  # the learner's defaults, shared by TrainConfig's fields
# This project's earlier choices, the learner's and the loop's: what TrainConfig.from_run_json
# fills in for a run trained before the released settings became the defaults.
PROJECT_V1_CONFIG = {**PROJECT_V1_SETTINGS, "lr_schedule": "half_linear", "dagger_mix": "switch",
                     "critic_batch": "shared"}

DONE = "done.json"  # marks a finished CoopNav run
METRIC_FIELDS = [
    "step", "episodes", "updates", "wall_time", "return_mean", "return_std", "mpe2_return",
    "collisions", "covered", "critic_loss", "actor_loss", "imitation", "advisor_weight", "q",
    "beta", "lr",
]


@dataclass
class TrainConfig:
    """Everything that defines a CoopNav run (defaults: the paper's released code, see the README's
    "The released code's settings"; :data:`PROJECT_V1_CONFIG` lists this project's earlier choices).

    method: "rl" (MADDPG), "dagger", "bc_rl_static" or "advisor".
    visibility: the student's visibility radius (> 0; ``math.inf`` for full observation).
    visibility_flags: append visible/unseen flags to the student's observation.
    critic / pool: "pic" (graph critic, "max" or "mean" pooling), "pic_released" (the released
        code's graph convolution, see critics.ReleasedGraphConv) or "mlp" (MADDPG's).
    steps: environment steps (1.5M = 60000 episodes of 25 steps).
    num_envs: environments stepped at once; must divide ``update_every`` or be a multiple of it.
    update_every: environment steps per learner update (the paper: 100).
    warmup: transitions collected before the first update (the paper: 1024).
    batch_size, buffer_size, gamma, tau, hidden, grad_clip: as the paper's code.
    lr: Adam learning rate of actor and critic; None = method default (1e-2 for rl/dagger,
        5e-3 for the static mix and ADVISOR). lr_decay: None = method default (rl and dagger
        decay, the static mix and ADVISOR keep a fixed lr).
    lr_schedule: "linear" (released: from the first episode linearly to 0 at the last) or
        "half_linear" (constant for half the updates, then linearly to 0).
    alpha: ADVISOR's temperature in ``w = exp(-alpha d)`` (released scripts: 0.4; the paper's
        text says 0.01).
    imitation_reduction: "mean" (released) or "sum" of the imitation terms over agents.
    rl_weighting: "batch_mean" (released: the RL term and logit penalty weighted by the batch
        mean of 1 - w) or "per_sample" (each agent's RL term by its own 1 - w).
    aux_policy: ADVISOR's imitation-only policy as a separate "network" with its own optimiser
        (released) or a second "head" on the actor's body.
    update_noise: Gumbel noise on the actions the update differentiates through and the TD
        target's next actions (released: False, plain softmax).
    td_actor: "online" (released) or "target" actor for the TD target's next actions.
    critic_target_updates: soft updates of the target critic per update (released: 2).
    update_order: "actor_first" (released) or "critic_first".
    critic_batch: "separate" (released: the critic samples its own batch) or "shared".
    clip_imitation_grad: clip DAgger's (and the auxiliary network's) gradient norm too
        (released: no).
    advisor_threshold: weights below it become 0 (0 = off, as the paper's CoopNav runs).
    static_weight: the imitation weight of bc_rl_static (0.5).
    logit_penalty: RL methods add ``logit_penalty * mean(logits^2)`` to the actor loss (PIC code).
    dagger_beta: DAgger's teacher share is beta ** episode.
    dagger_mix: "blend" (released: executes beta * a_teacher + (1 - beta) * a_student, both
        Gumbel-softmax samples) or "switch" (each agent executes the teacher's sample with
        probability beta, else its own).
    teacher: path of the teacher actor; None = the shipped full-visibility teacher.
    eval_every / eval_episodes / eval_seed: evaluation schedule (the paper: 25k steps, 200 episodes).
    physics / reward: the environment (the paper: "mpe" / "paper").
    seed: seeds the environments, the networks and the noise.
    torch_threads: intra-op threads for torch (2 on this project's 2-core reference machine).
    """

    method: str = "rl"
    visibility: float = math.inf
    visibility_flags: bool = False
    critic: str = "pic"
    pool: str = "max"
    steps: int = 1_500_000
    num_envs: int = 100
    update_every: int = 100
    warmup: int = 1024
    batch_size: int = 1024
    buffer_size: int = 1_000_000
    gamma: float = 0.95
    tau: float = 0.01
    hidden: int = 128
    grad_clip: float = 0.5
    lr: float | None = None
    lr_decay: bool | None = None
    lr_schedule: str = "linear"
    alpha: float = _LEARNER.alpha
    advisor_threshold: float = _LEARNER.advisor_threshold
    static_weight: float = _LEARNER.static_weight
    logit_penalty: float = _LEARNER.logit_penalty
    imitation_reduction: str = _LEARNER.imitation_reduction
    rl_weighting: str = _LEARNER.rl_weighting
    aux_policy: str = _LEARNER.aux_policy
    update_noise: bool = _LEARNER.update_noise
    td_actor: str = _LEARNER.td_actor
    critic_target_updates: int = _LEARNER.critic_target_updates
    update_order: str = _LEARNER.update_order
    critic_batch: str = "separate"
    clip_imitation_grad: bool = _LEARNER.clip_imitation_grad
    dagger_beta: float = 0.99995
    dagger_mix: str = "blend"
    teacher: str | None = None
    eval_every: int = 25_000
    eval_episodes: int = 200
    eval_seed: int = 12345
    physics: str = "mpe"
    reward: str = "paper"
    N: int = 3
    max_cycles: int = 25
    seed: int = 0
    torch_threads: int = 2

    def resolved(self) -> "TrainConfig":
        """A copy with method defaults filled in and every field checked (clear errors)."""
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        visibility = float(self.visibility)
        if math.isnan(visibility) or visibility <= 0:
            raise ValueError(f"visibility must be a positive number or inf, got {self.visibility!r}")
        for name in ("steps", "num_envs", "update_every", "batch_size", "buffer_size",
                     "eval_every", "eval_episodes", "hidden", "max_cycles", "torch_threads"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.num_envs % self.update_every and self.update_every % self.num_envs:
            raise ValueError(
                f"num_envs ({self.num_envs}) must divide update_every ({self.update_every}) or be a "
                "multiple of it, so that updates keep the paper's ratio to environment steps"
            )
        if not 0.0 < self.dagger_beta <= 1.0:
            raise ValueError(f"dagger_beta must be in (0, 1], got {self.dagger_beta}")
        if self.alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {self.alpha}")
        for name, allowed in (("lr_schedule", LR_SCHEDULES), ("dagger_mix", DAGGER_MIXES),
                              ("critic_batch", CRITIC_BATCHES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        self.learner_settings()  # checks the learner's own choices
        lr = DEFAULT_LR[self.method] if self.lr is None else float(self.lr)
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr!r}")
        lr_decay = DEFAULT_LR_DECAY[self.method] if self.lr_decay is None else bool(self.lr_decay)
        return dataclasses.replace(self, visibility=visibility, lr=lr, lr_decay=lr_decay)

    def to_json(self) -> dict:
        data = dataclasses.asdict(self)
        data["visibility"] = "inf" if math.isinf(self.visibility) else self.visibility
        return data

    def learner_settings(self) -> LearnerSettings:
        """The learner's part of this config."""
        return LearnerSettings(**{f.name: getattr(self, f.name)
                                  for f in dataclasses.fields(LearnerSettings)})

    @classmethod
    def from_json(cls, data: dict) -> "TrainConfig":
        """A config from a dict such as ``to_json`` writes; missing fields take the defaults."""
        data = dict(data)
        data["visibility"] = float(data["visibility"])
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})

    @classmethod
    def from_run_json(cls, data: dict) -> "TrainConfig":
        """The config of an existing run: ``train`` writes every field, so a field its config.json
        lacks did not exist when it was trained, and takes this project's value of that time
        (:data:`PROJECT_V1_CONFIG`); an older run resumes as it was trained."""
        return cls.from_json({**PROJECT_V1_CONFIG, **data})

    @property
    def total_updates(self) -> int:
        return max(1, (self.steps - self.warmup) // self.update_every)

    @property
    def total_episodes(self) -> int:
        return max(1, self.steps // self.max_cycles)


def default_run_name(config: TrainConfig) -> str:
    vis = "inf" if math.isinf(config.visibility) else f"{config.visibility:g}"
    return f"{config.method}_vis{vis}_{config.critic}_seed{config.seed}"


def train(config: TrainConfig, run_dir: str | Path | None = None, *, resume: bool = False,
          progress: bool = True, tensorboard: bool = False) -> Path:
    """Train one run and return its directory; see the module docstring for what it writes.

    With ``resume=True`` the run continues from ``run_dir/checkpoint.pt`` (networks, optimizers,
    counters and random states; the replay buffer is not saved and refills from new experience).
    ``config.json`` records the git commit of the code (``git_commit``; each resume appends to
    ``resumed_at``). ``tensorboard=True`` also writes every evaluation's metrics and ADVISOR's
    weights (a histogram) to ``run_dir/tensorboard`` (needs the ``tensorboard`` package);
    ``metrics.csv`` stays the record.
    """
    writer_class = tensorboard_writer_class() if tensorboard else None  # fails before any file
    if resume:
        if run_dir is None:
            raise ValueError("resume needs the run directory")
        run = RunDirectory(run_dir, finished=DONE)
        run.check_resumable()
        config = TrainConfig.from_run_json(read_json(run.path / run.CONFIG)).resolved()
    else:
        config = config.resolved()
        run = RunDirectory(Path(run_dir) if run_dir is not None else Path("runs") / default_run_name(config),
                           finished=DONE)
    run_dir = run.path
    torch.set_num_threads(config.torch_threads)

    teacher = _load_teacher_for(config)  # before anything is written: a bad teacher leaves no run dir
    run.start(config.to_json(), resume=resume)
    writer = run.tensorboard(writer_class) if writer_class else None

    torch.manual_seed(config.seed)
    env = BatchedCoopNav(num_envs=config.num_envs, N=config.N, visibility=config.visibility,
                         physics=config.physics, reward=config.reward,
                         max_cycles=config.max_cycles, visibility_flags=config.visibility_flags,
                         seed=config.seed)
    learner = MADDPGLearner(config.N, env.obs_dim, config.learner_settings(),
                            total_updates=config.total_updates, lr_decay=config.lr_decay,
                            lr_schedule=config.lr_schedule, total_episodes=config.total_episodes)
    buffer = ReplayBuffer(min(config.buffer_size, config.steps), config.N, env.obs_dim,
                          seed=config.seed + 1)
    mixing_rng = np.random.default_rng(config.seed + 2)
    counters = {"step": 0, "episodes": 0, "updates": 0, "wall_time": 0.0, "next_eval": 0}
    if resume:
        counters = _restore(run_dir, learner, env, buffer, mixing_rng)

    updates_per_batch_step = config.num_envs / config.update_every
    pbar = None
    if progress:
        from tqdm import tqdm

        pbar = tqdm(total=config.steps, initial=counters["step"], unit="step", unit_scale=True,
                    dynamic_ncols=True, desc=default_run_name(config))
    started = time.perf_counter() - counters["wall_time"]
    update_credit = 0.0
    last_stats: dict[str, float] = {}
    metrics_log = run.log("metrics.csv", METRIC_FIELDS, keep_until_step=counters["step"] if resume else None)

    obs, teacher_obs = env.reset()
    while True:
        finished = counters["step"] >= config.steps
        if counters["step"] >= counters["next_eval"] or finished:  # always at an episode boundary
            counters["wall_time"] = time.perf_counter() - started
            counters["next_eval"] = counters["step"] + config.eval_every
            row = _evaluate_and_save(config, run_dir, learner, env, buffer, mixing_rng, counters,
                                     last_stats, metrics_log)
            if writer is not None:
                _write_tensorboard(writer, row, learner)
            if pbar is not None:
                pbar.set_postfix(eval_return=f"{row['return_mean']:.1f}")
        if finished:
            break
        learner.begin_episodes(counters["episodes"])
        for _ in range(config.max_cycles):
            obs, teacher_obs = _collect_step(
                config, env, learner, teacher, buffer, obs, teacher_obs, counters, mixing_rng)
            if len(buffer) >= config.warmup:
                update_credit += updates_per_batch_step
                while update_credit >= 1.0:
                    batch = _to_tensors(buffer.sample(config.batch_size))
                    critic_batch = None  # the released code samples the critic's batch apart
                    if config.critic_batch == "separate" and learner.uses_rl:
                        critic_batch = _to_tensors(buffer.sample(config.batch_size))
                    last_stats = learner.update(batch, critic_batch)
                    counters["updates"] += 1
                    update_credit -= 1.0
            if pbar is not None:
                pbar.update(config.num_envs)
        counters["episodes"] += config.num_envs
        obs, teacher_obs = env.reset()
    if pbar is not None:
        pbar.close()
    if writer is not None:
        writer.close()
    metrics_log.close()
    run.write_json(DONE, {"step": counters["step"], "wall_time": counters["wall_time"]})
    return run_dir


def _write_tensorboard(writer, row: dict, learner: MADDPGLearner) -> None:
    """One evaluation's numbers as scalars, and the last update's ADVISOR weights as a histogram."""
    step = row["step"]
    write_scalars(writer, "coopnav", row, step)
    if learner.last_advisor_weight is not None:
        writer.add_histogram("coopnav/advisor_weight", learner.last_advisor_weight, step)
    writer.flush()


def _load_teacher_for(config: TrainConfig):
    if config.method not in TEACHER_METHODS:
        return None
    from coopnav_advisor.teachers import load_teacher

    return load_teacher(config.teacher, N=config.N)


def dagger_beta(config: TrainConfig, episodes: int) -> float:
    """DAgger's teacher share during episode number ``episodes`` (0 for the other methods)."""
    return config.dagger_beta ** episodes if config.method == "dagger" else 0.0


@torch.inference_mode()
def _collect_step(config, env, learner, teacher, buffer, obs, teacher_obs, counters, mixing_rng):
    """Act in every environment once and store the transitions."""
    logits = learner.actor(torch.from_numpy(obs))
    actions = gumbel_softmax_sample(logits)
    if teacher is not None:
        teacher_logits = teacher(torch.from_numpy(teacher_obs))
        teacher_probs = F.softmax(teacher_logits, dim=-1)
        beta = dagger_beta(config, counters["episodes"])
        if beta > 0:
            teacher_actions = gumbel_softmax_sample(teacher_logits)
            if config.dagger_mix == "blend":  # released: the executed action is the blend
                actions = beta * teacher_actions + (1.0 - beta) * actions
            else:  # each agent executes the teacher's sample with probability beta
                use_teacher = torch.from_numpy(mixing_rng.random(actions.shape[:-1]) < beta)
                actions = torch.where(use_teacher[..., None], teacher_actions, actions)
        teacher_probs = teacher_probs.numpy()
    else:
        teacher_probs = np.zeros(actions.shape, np.float32)
    actions = actions.numpy()
    next_obs, next_teacher_obs, rewards, _, _ = env.step(actions)
    # The paper's reward is shared (identical for every agent); for mpe2's per-agent reward the
    # shared critic learns the agents' mean.
    buffer.add(obs=obs, next_obs=next_obs, teacher_probs=teacher_probs, actions=actions,
               reward=rewards.mean(axis=1))
    counters["step"] += config.num_envs
    return next_obs, next_teacher_obs


def _to_tensors(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {name: torch.from_numpy(value) for name, value in batch.items()}


def _evaluate_and_save(config, run_dir, learner, env, buffer, mixing_rng, counters, last_stats,
                       metrics_log: CsvLog) -> dict:
    result = evaluate(learner.actor, config.visibility, episodes=config.eval_episodes,
                      seed=config.eval_seed, N=config.N, max_cycles=config.max_cycles,
                      physics=config.physics, visibility_flags=config.visibility_flags)
    learner.actor.train()
    row = {
        "step": counters["step"], "episodes": counters["episodes"], "updates": counters["updates"],
        "wall_time": round(counters["wall_time"], 2),
        **{k: result[k] for k in ("return_mean", "return_std", "mpe2_return", "collisions", "covered")},
        **{k: last_stats.get(k, "") for k in ("critic_loss", "actor_loss", "imitation", "advisor_weight", "q")},
        "beta": dagger_beta(config, counters["episodes"]), "lr": learner.lr,
    }
    metrics_log.write(row)
    card = {"config": config.to_json(), "step": counters["step"], "evaluation": result}
    save_actor(run_dir / "actor.pt", learner.actor, card)
    state = {
        "learner": learner.state_dict(),
        "counters": dict(counters),
        "env_rng": env.np_random.bit_generator.state,
        "mixing_rng": mixing_rng.bit_generator.state,
        "buffer_rng": buffer.rng.bit_generator.state,
        "torch_rng": torch.get_rng_state(),
    }
    save_checkpoint(run_dir / "checkpoint.pt", state, {"kind": RUN_KIND, **card})
    return row


def _restore(run_dir, learner, env, buffer, mixing_rng) -> dict:
    tensors, _ = load_checkpoint(run_dir / "checkpoint.pt")
    learner.load_state_dict(tensors["learner"])
    env.np_random.bit_generator.state = tensors["env_rng"]
    mixing_rng.bit_generator.state = tensors["mixing_rng"]
    buffer.rng.bit_generator.state = tensors["buffer_rng"]
    torch.set_rng_state(tensors["torch_rng"])
    return dict(tensors["counters"])
