"""PPO with GAE, and the paper's imitation / ADVISOR / demonstration routines, on the grid tasks: ``train``.

One iteration is: collect a rollout (``rollout.RolloutCollector``), compute advantages
(``rollout.gae``), update (``update.ppo_update``; GAIL: ``gail.gail_update``), then the stage's
updates on demonstration batches (``demos.demo_update``), log, and now and then evaluate on the
fixed validation episodes and checkpoint. Which parts run is the stage's (``routines.plan``). The
run directory is written by ``coopnav_advisor.runs``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from coopnav_advisor import checkpoint
from coopnav_advisor.grid import make_batched
from coopnav_advisor.grid.lighthouse import TEST_GOALS, expert_mean_episode_length, released_test_goals
from coopnav_advisor.ppo.config import TrainConfig
from coopnav_advisor.ppo.demos import DemoStreams, demo_update, run_demos
from coopnav_advisor.ppo.gail import Discriminator, RunningMeanStd, gail_update
from coopnav_advisor.ppo.models import build_model
from coopnav_advisor.ppo.recurrence import flushes_subnormals
from coopnav_advisor.ppo.rollout import RolloutCollector, gae, sample_actions
from coopnav_advisor.ppo.routines import plan, stage_index
from coopnav_advisor.ppo.update import STAT_NAMES, UpdateSettings, ppo_update
from coopnav_advisor.runs import RunDirectory, tensorboard_writer_class, write_scalars

__all__ = ["train", "evaluate", "save_checkpoint", "load_checkpoint", "build_run_model", "CHECKPOINT_FORMAT",
           "GRID_KIND", "VALIDATION_SEED", "sampling_seed"]

CHECKPOINT_FORMAT = checkpoint.FORMAT_VERSION  # kept for older imports
GRID_KIND = "grid_ppo_model"
GRID_RUN_KIND = "grid_ppo_run"  # last.pt: everything a resumed run needs
METRIC_FIELDS = [
    "step", "wall_time", "stage", "teacher_forcing", "mean_reward", "mean_episode_length", "episodes",
    "policy_loss", "value_loss", "entropy", "il_loss", "aux_loss", "advisor_weight_mean", "clip", "lr",
    "demo_loss", "demo_weight_mean", "discriminator_loss", "gradient_penalty", "discriminator_reward",
]
EVAL_FIELDS = ["step", "wall_time", "mean_return", "mean_episode_length", "success_rate"]
#: The validation episodes' seed: the same episodes at every evaluation of every run.
VALIDATION_SEED = 2**31 - 1
#: Lighthouse's released early stop (AllenAct's ``StopIfNearOptimal`` as the released configs build it):
#: a memory of 50 episode lengths, 5% above optimal, refreshed every 10 max-length episodes' worth of steps.
EARLY_STOP_EPISODES, EARLY_STOP_TOLERANCE, EARLY_STOP_WINDOW = 50, 0.05, 10


def near_optimal_state(next_check: int) -> dict[str, Any]:
    """A fresh early-stop memory (each stage starts one), next refreshed at step ``next_check``."""
    return {"memory": [0.0] * EARLY_STOP_EPISODES, "filled": False, "window": [], "next_check": next_check}


def near_optimal(state: dict[str, Any], lengths: list, step: int, interval: int, optimal: float) -> bool:
    """Add the episodes that ended in the last update to the window; at the first update at least
    ``interval`` steps after the last refresh (the released configs' logging interval), write the
    window's mean length into the memory as ``StopIfNearOptimal`` does: all of it when the window
    holds at least as many episodes as the memory (which then grows to the window's count), else
    its first slots, one per episode. The run is near optimal once the memory has been filled whole
    and its mean is below ``optimal`` x 1.05."""
    state["window"].extend(lengths)
    if step >= state["next_check"]:
        state["next_check"] = step + interval
        window, state["window"] = state["window"], []
        if window:
            mean = float(np.mean(window))
            if len(window) >= len(state["memory"]):
                state["memory"], state["filled"] = [mean] * len(window), True
            else:
                state["memory"][:len(window)] = [mean] * len(window)
    return state["filled"] and float(np.mean(state["memory"])) < optimal * (1 + EARLY_STOP_TOLERANCE)


def sampling_seed(eval_sampling: str, run_seed: int) -> int:
    """The seed of the evaluation's action-sampling stream for a run seeded ``run_seed``.

    "shared": ``VALIDATION_SEED`` for every run, so the routines of a sweep are compared on common
    random numbers (the same episodes and the same samples; the released tester also samples
    every run from one stream, torch seeded with 12345). "per_run": a stream drawn from the run's
    seed (runs that share a seed share it); use it where runs are counted one by one (Table A.1's
    share of runs near optimal), since shared samples make near-deterministic students fail or
    pass on the same episodes together.
    """
    if eval_sampling == "shared":
        return VALIDATION_SEED
    if eval_sampling == "per_run":
        return int(np.random.SeedSequence([VALIDATION_SEED, int(run_seed)]).generate_state(1)[0])
    raise ValueError(f"eval_sampling must be 'shared' or 'per_run', got {eval_sampling!r}")


def validation_goals(task: str, episodes: int, lighthouse_goals: str = "released") -> np.ndarray | None:
    """The validation episodes' goals. Lighthouse: the released test set's corners
    (``lighthouse_goals="released"``, ``grid.lighthouse.released_test_goals``) or each corner
    equally often ("balanced"). PoisonedDoors: each good door equally often (its rewards do not
    depend on the door). None for the crossings (random layouts from the validation seeds)."""
    if task == "lighthouse":
        if lighthouse_goals not in TEST_GOALS:
            raise ValueError(f"lighthouse_goals must be one of {', '.join(TEST_GOALS)}, got {lighthouse_goals!r}")
        return released_test_goals(episodes) if lighthouse_goals == "released" else np.arange(episodes) % 4
    if task == "poisoned_doors":
        return 1 + np.arange(episodes) % 3
    return None


@torch.no_grad()
def evaluate(
    model: nn.Module, task: str, env_kwargs: dict, episodes: int, seed: int = VALIDATION_SEED,
    deterministic: bool = False, lighthouse_goals: str = "released", samples_seed: int | None = None,
) -> dict[str, float]:
    """Run ``episodes`` episodes of the main policy (one per parallel env, goals from ``validation_goals``).

    The episodes depend on ``seed`` only, the policy's samples on ``samples_seed`` (None: ``seed``;
    see ``sampling_seed``): evaluation draws from its own generators and never touches the
    training's random streams. ``success_rate`` is the fraction
    of episodes ending at the goal (lighthouse, crossing) or with a positive reward
    (poisoned_doors: the good door or the code door).
    """
    env = make_batched(task, episodes, seed=seed, **env_kwargs)
    generator = torch.Generator().manual_seed(seed if samples_seed is None else samples_seed)
    obs = torch.from_numpy(env.reset(goals=validation_goals(task, episodes, lighthouse_goals)))
    state = model.initial_state(episodes)
    starts = torch.ones(episodes, dtype=torch.bool)
    alive = np.ones(episodes, dtype=bool)
    returns = np.zeros(episodes)
    lengths = np.zeros(episodes)
    success = np.zeros(episodes, dtype=bool)
    while alive.any():
        logits, _, _, state = model.step(obs, state, starts)
        action = logits.argmax(-1) if deterministic else sample_actions(logits, generator)
        next_obs, r, term, trunc, _ = env.step(action.numpy())
        returns[alive] += r[alive]
        lengths[alive] += 1
        success |= alive & term & (r > 0)
        alive &= ~(term | trunc)
        if alive.any():  # finished envs idle on a new episode until the last one ends
            obs = torch.from_numpy(env.reset_done(term | trunc))
            starts = torch.from_numpy(term | trunc)
    return {
        "mean_return": float(returns.mean()),
        "mean_episode_length": float(lengths.mean()),
        "success_rate": float(success.mean()),
    }


def build_run_model(cfg: TrainConfig) -> nn.Module:
    """A freshly initialised model for the resolved config ``cfg`` (from torch's global generator)."""
    probe = make_batched(cfg.task, 1, **cfg.env_kwargs())
    return build_model(cfg.task, probe.observation_size, probe.num_actions, head_init=cfg.head_init,
                       start_state=cfg.start_state, lighthouse_features=cfg.lighthouse_features)


def save_checkpoint(path: Path, model: nn.Module | dict[str, torch.Tensor], config: TrainConfig,
                    metrics: dict[str, Any]) -> None:
    """Write ``path`` (.pt state_dict of ``model``, or the state_dict itself) and its JSON card
    (.json), each atomically."""
    state_dict = model.state_dict() if isinstance(model, nn.Module) else model
    checkpoint.save_checkpoint(path, state_dict, {"kind": GRID_KIND, "config": asdict(config), "metrics": metrics})


def load_checkpoint(path: str | os.PathLike) -> tuple[nn.Module, TrainConfig]:
    """Rebuild the model of a checkpoint written by ``save_checkpoint``; returns (model, config).

    Raises ``coopnav_advisor.checkpoint.CheckpointError`` (a ValueError) for a missing, corrupt or
    foreign file.
    """
    state_dict, card = checkpoint.load_checkpoint(path)
    if card.get("kind", GRID_KIND) != GRID_KIND:  # cards written before "kind" existed have none
        raise checkpoint.CheckpointError(f"checkpoint {path} is a {card['kind']!r}, not a grid-task model")
    try:
        config = TrainConfig.from_run_json(card["config"]).resolved()
    except (KeyError, TypeError, ValueError) as exc:
        raise checkpoint.CheckpointError(f"checkpoint {path} has an unusable config in its card: {exc}") from exc
    model = build_run_model(config)
    try:
        model.load_state_dict(state_dict)
    except RuntimeError as exc:  # missing, unexpected or mis-shaped tensors
        raise checkpoint.CheckpointError(f"checkpoint {path} does not fit a {config.task} model: {exc}") from exc
    return model.eval(), config


def train(config: TrainConfig, *, resume: bool = False) -> dict[str, Any]:
    """Train one policy with ``config.method`` on ``config.task``; write the run directory.

    Hyperparameters (the released code's defaults, Table A.3 of the paper):

    - ``num_envs`` = 20 parallel environments, each collecting ``rollout_steps`` = 100 steps per
      update (2000 steps per update; 150 updates for PoisonedDoors' 300k steps).
    - ``epochs`` = 4 passes over the rollout, each split into ``num_minibatches`` = 2 minibatches of
      whole env trajectories (fixed contiguous groups of envs, in random order; the LSTM is
      re-unrolled from the rollout's first state).
    - Adam (eps ``adam_eps`` = 1e-8), learning rate ``lr`` (searched in the paper; per-task
      defaults in ``TASK_DEFAULTS``), decayed linearly to 0 over the whole run on the global step
      count when ``lr_schedule`` = "linear"; gradient norm clipped to ``max_grad_norm`` = 0.5.
    - GAE with ``gamma`` = 0.99 and ``gae_lambda`` = 1.0; an episode's end, truncation included,
      cuts the bootstrap. Advantages normalised over the whole rollout (``adv_norm_scope``).
    - PPO clip ``clip`` = 0.1, decayed linearly to 0 within each stage (``clip_decay``); value loss
      ``vf_coef`` = 0.5 times AllenAct's clipped ``0.5 (V - R)^2`` (``clip_value_loss``), trained
      whenever the stage has an RL term; entropy bonus ``ent_coef`` = 0.01, part of the RL term (so
      ADVISOR scales it by 1 - w).
    - Routines (``method``, ``stage_split``, ``static_weight``, ``alpha``): see
      ``coopnav_advisor.ppo.routines``. Teacher forcing executes the teacher's action with the
      stage's probability at each step. The demonstration routines read their dataset from
      ``demos`` (default ``out_dir/demos/``, generated there if missing; ``ppo.demos``) and take
      batches of ``num_envs // num_minibatches`` streams x ``rollout_steps`` steps; ``bc_demo``
      collects no rollouts (its clock still advances by one rollout's steps per iteration).
    - ``early_stop`` (2D-Lighthouse by default): the run stops, in its last stage, once the
      released ``StopIfNearOptimal`` says so (``near_optimal``): every 10 x ``max_steps`` steps the
      mean length of the training episodes that ended since (those the student acted in alone, no
      teacher forcing) fills a memory of 50, and the run stops when the memory is full and its mean
      within 5% of the optimal episode length. Each stage starts an empty memory; upstream also
      lets the criterion end a first stage early, here it does not.
    - Model (appendix A.8, ``ppo.models``): heads initialised as ``head_init``; the recurrent
      models start every episode from a learned state (``start_state`` = "learned", the released
      code's) or from zeros.
    - Evaluation every ``eval_every`` steps and at the end, on ``eval_episodes`` fixed validation
      episodes (``VALIDATION_SEED``; crossing layouts from the validation half of the seed range;
      Lighthouse goals those of the released test set, ``lighthouse_test_goals``); the policy's
      samples from one stream for every run or from one of the run's own (``eval_sampling``,
      ``sampling_seed``).

    Outputs in ``out_dir/name`` (``coopnav_advisor.runs``): ``config.json``, ``metrics.csv`` (one row
    per update), ``eval.csv``, ``checkpoints/last.pt`` (written at every evaluation: what
    ``resume`` continues from), ``checkpoints/final.pt`` + ``final.json`` (the model) and
    ``summary.json``; ``last.pt`` is also written every tenth of the run. With ``tensorboard``, every
    row of the two CSV logs is also a set of TensorBoard scalars (``update/<column>``,
    ``eval/<column>``) under ``tensorboard/``. Without ``resume`` an existing run is never overwritten
    (``coopnav_advisor.runs.RunExistsError``). A resumed run restores the networks, the optimiser,
    the counters and the random streams, and starts fresh episodes (the envs' mid-episode states
    are not saved). Returns the summary dict.

    Torch runs ``torch_threads`` threads for the rest of the process, and flushes subnormal floats
    to zero while the run trains (``torch.set_flush_denormal``; the earlier setting is restored).
    """
    cfg = config.resolved()
    run = RunDirectory(Path(cfg.out_dir) / cfg.name)
    if resume and run.exists():  # the saved config is the run's; only the machine settings are the caller's
        # where the run lives now (a sweep directory may have moved) is the caller's too
        cfg = TrainConfig.from_run_json({**run.read_config(), "progress": cfg.progress, "torch_threads": cfg.torch_threads,
                                         "out_dir": cfg.out_dir, "name": cfg.name, "demos": cfg.demos}).resolved()
    writer_class = tensorboard_writer_class() if cfg.tensorboard else None  # fails before any file
    T, B = cfg.rollout_steps, cfg.num_envs
    steps_per_update = T * B
    num_updates = math.ceil(cfg.total_steps / steps_per_update)
    stages = plan(cfg.method, cfg.total_steps, cfg.stage_split, epochs=cfg.epochs,
                  num_minibatches=cfg.num_minibatches, steps_per_rollout=steps_per_update)
    # before the run directory exists, so that a wrong dataset leaves no half-started run
    demos, demo_path = run_demos(cfg) if any(st.demo_updates or st.discriminator_epochs for st in stages) else (None, None)
    run.start(asdict(cfg), resume=resume)
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)

    model = build_run_model(cfg)
    extras = _Extras.build(cfg, stages, model, demos, demo_path)
    params = [*model.parameters(), *(extras.discriminator.parameters() if extras.discriminator else ())]
    # fused: Adam's formula in one pass per parameter, 3-5x faster per step than the single-tensor
    # loop on the crossing model's 670k parameters (benchmarks/grid_adam_speed.py)
    optimizer = torch.optim.Adam(params, lr=cfg.lr, eps=cfg.adam_eps, fused=True)
    stop_interval = EARLY_STOP_WINDOW * cfg.max_steps
    counters = {"update": 0, "step": 0, "wall_time": 0.0, "next_eval": cfg.eval_every or math.inf,
                "next_ckpt": cfg.checkpoint_every or math.inf, "early_stop": near_optimal_state(stop_interval)}
    if resume:
        counters = _restore(run, model, optimizer, rng, extras)
        if "early_stop" not in counters:  # a resume point from before the released window was matched
            counters.pop("recent_lengths", None)
            counters["early_stop"] = near_optimal_state(counters["step"] + stop_interval)
    env_seed = cfg.seed if not resume else cfg.seed * 1_000_003 + counters["step"]  # fresh episodes
    collector = RolloutCollector(make_batched(cfg.task, B, seed=env_seed, **cfg.env_kwargs()), model, rng)
    resume_every = max(1, num_updates // 10)  # resume points also between evaluations (Lighthouse has none)
    optimal_length = (expert_mean_episode_length(cfg.world_radius, cfg.view_radius, cfg.max_steps, cfg.lighthouse_teacher)
                      if cfg.early_stop and cfg.task == "lighthouse" else None)

    metrics_log = run.log("metrics.csv", METRIC_FIELDS, keep_until_step=counters["step"] if resume else None)
    eval_log = run.log("eval.csv", EVAL_FIELDS, keep_until_step=counters["step"] if resume else None)
    writer = run.tensorboard(writer_class) if writer_class else None
    start_time = time.time() - counters["wall_time"]
    bar = tqdm(total=num_updates * steps_per_update, initial=counters["step"], disable=not cfg.progress,
               desc=cfg.name, unit="step")

    def run_eval(step: int) -> dict[str, float]:
        model.eval()
        result = evaluate(model, cfg.task, cfg.env_kwargs(validation=True), cfg.eval_episodes,
                          lighthouse_goals=cfg.lighthouse_test_goals,
                          samples_seed=sampling_seed(cfg.eval_sampling, cfg.seed))
        model.train()
        eval_log.write({"step": step, "wall_time": round(time.time() - start_time, 2), **result})
        if writer is not None:
            write_scalars(writer, "eval", result, step)
            writer.flush()
        return result

    # a saturated LSTM's backward produces subnormal floats, which the CPU handles 5-7x slower
    # (some sweep draws ran 4x longer); flushing them to zero changes nothing above 1e-38
    flushing = flushes_subnormals()
    torch.set_flush_denormal(True)
    try:
        last_eval: dict[str, float] = {}
        stopped_early = False
        while counters["update"] < num_updates and not stopped_early:
            step = counters["step"]
            k, taken = stage_index(stages, step)
            stage_plan = stages[k]
            lr = learning_rate(cfg, step)
            for group in optimizer.param_groups:
                group["lr"] = lr
            rollout = (collector.collect(T, [stage_plan.at(taken + t * B).teacher_forcing for t in range(T)])
                       if stage_plan.collects else None)
            step += steps_per_update
            stage = stage_plan.at(taken)
            clip = stage_clip(cfg, stage_plan, taken + steps_per_update)
            stats = _learn(model, optimizer, rollout, stage_plan, stage, update_settings(cfg, stage_plan, clip),
                           extras, cfg)
            counters["update"] += 1
            counters["step"] = step
            lengths = rollout.finished_lengths if rollout is not None else []
            row = metrics_row(step, round(time.time() - start_time, 2), stage,
                              rollout.finished_returns if lengths else [], lengths, clip, lr, stats)
            metrics_log.write(row)
            if writer is not None:
                write_scalars(writer, "update", row, step)
            stopped_early = optimal_length is not None and _update_early_stop(
                counters, stages, k, stage, lengths, step, stop_interval, optimal_length)
            finished = stopped_early or counters["update"] == num_updates
            eval_due, ckpt_due = advance_schedules(counters, step, cfg)
            if not finished:  # the final evaluation and checkpoint come after the loop
                if eval_due:
                    last_eval = run_eval(step)
                if eval_due or counters["update"] % resume_every == 0:
                    counters["wall_time"] = time.time() - start_time
                    _save_resume_point(run, model, optimizer, rng, cfg, counters, last_eval, extras)
                if ckpt_due:
                    save_checkpoint(run.checkpoints / f"step{step}.pt", model, cfg, {"step": step, **last_eval})
            bar.update(steps_per_update)
            if lengths:
                bar.set_postfix(reward=f"{np.mean(rollout.finished_returns):.3f}", length=f"{np.mean(lengths):.1f}")
        final = run_eval(counters["step"])
    finally:
        torch.set_flush_denormal(flushing)
        bar.close()
        metrics_log.close()
        eval_log.close()
        if writer is not None:
            writer.close()
    wall = time.time() - start_time
    step = counters["step"]
    summary = {"name": cfg.name, "task": cfg.task, "method": cfg.method, "seed": cfg.seed, "steps": step,
               "stopped_early": bool(stopped_early), "wall_time": round(wall, 2),
               "steps_per_second": round(step / wall, 1), **extras.demo_info, **final}
    if cfg.task == "lighthouse":
        summary["expert_mean_episode_length"] = expert_mean_episode_length(
            cfg.world_radius, cfg.expert_view_radius, cfg.max_steps, cfg.lighthouse_teacher)
        summary["student_view_expert_mean_episode_length"] = expert_mean_episode_length(
            cfg.world_radius, cfg.view_radius, cfg.max_steps, cfg.lighthouse_teacher)
    save_checkpoint(run.checkpoints / "final.pt", model, cfg, summary)
    run.write_json(run.SUMMARY, summary)
    return summary


def metrics_row(step: int, wall_time: float, stage, returns: list[float], lengths: list[int], clip: float, lr: float,
                stats: dict[str, float]) -> dict[str, Any]:
    """One update's row of ``metrics.csv`` (``METRIC_FIELDS``): its stage, the episodes that ended
    in its rollout, its clip and learning rate, and the update's statistics."""
    return {"step": step, "wall_time": wall_time, "stage": stage.label,
            "teacher_forcing": round(stage.teacher_forcing, 4),
            "mean_reward": float(np.mean(returns)) if lengths else "",
            "mean_episode_length": float(np.mean(lengths)) if lengths else "",
            "episodes": len(lengths), "clip": round(clip, 5), "lr": lr,
            **{name: round(value, 6) for name, value in stats.items()}}


def advance_schedules(counters: dict[str, Any], step: int, cfg: TrainConfig) -> tuple[bool, bool]:
    """Whether an evaluation and a kept checkpoint are due at ``step``; if so, their next steps
    are advanced in ``counters``, before the resume point saves them: once, however many
    intervals the last update spanned."""
    eval_due, ckpt_due = step >= counters["next_eval"], step >= counters["next_ckpt"]
    if eval_due:
        counters["next_eval"] += cfg.eval_every * math.ceil((step - counters["next_eval"] + 1) / cfg.eval_every)
    if ckpt_due:
        counters["next_ckpt"] += cfg.checkpoint_every * math.ceil(
            (step - counters["next_ckpt"] + 1) / cfg.checkpoint_every)
    return eval_due, ckpt_due


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """The learning rate of the update after global step ``step``: ``lr`` decayed linearly to 0
    over the whole run ("linear"), or constant."""
    return cfg.lr * (1.0 - step / cfg.total_steps) if cfg.lr_schedule == "linear" else cfg.lr


def stage_clip(cfg: TrainConfig, stage_plan, stage_steps: int) -> float:
    """PPO's clip for the update made once ``stage_steps`` of the stage have been collected: decayed
    linearly to 0 over the stage's own steps where both the config and the stage decay it (the
    released code counts the stage's steps after the rollout), else ``clip``."""
    if cfg.clip_decay and stage_plan.clip_decay:
        return cfg.clip * max(0.0, 1.0 - stage_steps / stage_plan.steps)
    return cfg.clip


def update_settings(cfg: TrainConfig, stage_plan, clip: float) -> UpdateSettings:
    """The update's hyperparameters: the config's, with the stage's own epoch count where it has one."""
    return UpdateSettings(
        epochs=cfg.epochs if stage_plan.epochs is None else stage_plan.epochs,
        num_minibatches=cfg.num_minibatches, clip=clip, ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef,
        max_grad_norm=cfg.max_grad_norm, alpha=cfg.alpha, static_weight=cfg.static_weight,
        clip_value_loss=cfg.clip_value_loss, norm_adv=cfg.norm_adv, adv_norm_scope=cfg.adv_norm_scope)


def _learn(model, optimizer, rollout, stage_plan, stage, settings: UpdateSettings, extras: "_Extras",
           cfg: TrainConfig) -> dict[str, float]:
    """One iteration's updates, as the stage plans them: GAIL's (discriminator and PPO on its
    rewards) or PPO's loss on the rollout's advantages, then the updates on demonstration batches.
    Returns their statistics."""
    stats: dict[str, float] = {}
    if stage_plan.discriminator_epochs:
        stats.update(gail_update(model, extras.discriminator, optimizer, rollout, extras.streams, stage_plan,
                                 settings, extras.returns_rms, cfg.gamma, cfg.gae_lambda))
    elif stage_plan.loss != "none" and settings.epochs > 0:
        advantages = gae(rollout.rewards, rollout.values, rollout.dones, rollout.next_value, cfg.gamma, cfg.gae_lambda)
        stats.update(ppo_update(model, optimizer, rollout, advantages, stage, settings))
    if stage_plan.demo_updates:
        stats.update(demo_update(model, optimizer, extras.streams, stage_plan.demo_loss, stage_plan.demo_updates,
                                 alpha=cfg.alpha, max_grad_norm=cfg.max_grad_norm))
    return stats


def _update_early_stop(counters: dict[str, Any], stages, k: int, stage, lengths: list, step: int, interval: int,
                       optimal_length: float) -> bool:
    """The released early stop after an update of stage ``k``: updates its memory in ``counters``
    and says whether the run stops now. It watches the student's own episodes (no teacher
    forcing) in the run's last stage; its refresh clock runs through every stage, as the released
    logging interval does, and a new stage starts with an empty memory."""
    watched = k == len(stages) - 1 and stage.teacher_forcing == 0.0
    near = near_optimal(counters["early_stop"], lengths if watched else [], step, interval, optimal_length)
    if stage_index(stages, step)[0] != k:
        counters["early_stop"] = near_optimal_state(counters["early_stop"]["next_check"])
    return watched and near


def resume(run_dir: str | os.PathLike, *, progress: bool = True) -> dict[str, Any]:
    """Continue the killed run in ``run_dir`` from its last evaluation (``advisor-grid-train --resume``)."""
    run = RunDirectory(run_dir)
    run.check_resumable()
    config = TrainConfig.from_run_json({**run.read_config(), "out_dir": str(run.path.parent), "name": run.path.name, "progress": progress})
    return train(config, resume=True)


class _Extras:
    """What the demonstration routines add to a run: the demonstration batches, GAIL's
    discriminator and its returns' running variance (None when the routine has none)."""

    def __init__(self) -> None:
        self.streams: DemoStreams | None = None
        self.discriminator: Discriminator | None = None
        self.returns_rms: RunningMeanStd | None = None
        self.demo_info: dict[str, Any] = {}

    @classmethod
    def build(cls, cfg: TrainConfig, stages, model: nn.Module, demos, demo_path) -> "_Extras":
        """The extras of the resolved config ``cfg``'s routine: demonstration streams of
        ``num_envs // num_minibatches`` x ``rollout_steps`` where there are ``demos``, a fresh
        discriminator where a stage trains one."""
        extras = cls()
        if demos is not None:
            extras.demo_info = {"demos": str(demo_path), "demo_steps": len(demos), "demo_episodes": demos.card["episodes"]}
            extras.streams = DemoStreams(demos, cfg.num_envs // cfg.num_minibatches, cfg.rollout_steps,
                                         np.random.default_rng([cfg.seed, 1]), model.initial_state)
        if any(st.discriminator_epochs for st in stages):
            probe = make_batched(cfg.task, 1, **cfg.env_kwargs())
            extras.discriminator = Discriminator(cfg.task, probe.observation_size, probe.num_actions)
            extras.returns_rms = RunningMeanStd()
        return extras

    def state(self) -> dict[str, Any]:
        state: dict[str, Any] = {}
        if self.streams is not None:  # a resumed run starts a new pass over the demonstrations
            state["demo_rng"] = self.streams.rng.bit_generator.state
        if self.discriminator is not None:
            state["discriminator"] = self.discriminator.state_dict()
            state["returns_rms"] = self.returns_rms.state()
        return state

    def load(self, state: dict[str, Any]) -> None:
        if self.streams is not None:
            self.streams.rng.bit_generator.state = state["demo_rng"]
            self.streams.reset()
        if self.discriminator is not None:
            self.discriminator.load_state_dict(state["discriminator"])
            self.returns_rms.load(state["returns_rms"])


def _save_resume_point(run: RunDirectory, model, optimizer, rng, cfg, counters, last_eval, extras: _Extras) -> None:
    write_resume_point(run, {"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                             "torch_rng": torch.get_rng_state(), "rng": rng.bit_generator.state,
                             "counters": dict(counters), "extras": extras.state()}, cfg, last_eval)


def write_resume_point(run: RunDirectory, state: dict[str, Any], cfg: TrainConfig, last_eval: dict[str, float]) -> None:
    """``checkpoints/last.pt``, what ``train(resume=True)`` continues from: model, optimiser, torch
    and numpy generator states, counters and extras, with its card."""
    checkpoint.save_checkpoint(run.checkpoints / "last.pt", state,
                               {"kind": GRID_RUN_KIND, "config": asdict(cfg), "step": state["counters"]["step"],
                                "metrics": last_eval})


def _restore(run: RunDirectory, model, optimizer, rng, extras: _Extras) -> dict:
    path = run.checkpoints / "last.pt"
    if not path.is_file():  # killed before its first evaluation: nothing to continue from
        raise checkpoint.CheckpointNotFoundError(
            f"cannot resume {str(run.path)!r}: no checkpoint yet (it is written at the first evaluation); "
            "delete the directory and start again")
    tensors, _ = checkpoint.load_checkpoint(path)
    model.load_state_dict(tensors["model"])
    checkpoint.load_fused_adam_state(optimizer, tensors["optimizer"])  # a point saved before it was fused too
    torch.set_rng_state(tensors["torch_rng"])
    rng.bit_generator.state = tensors["rng"]
    extras.load(tensors.get("extras", {}))
    return dict(tensors["counters"])
