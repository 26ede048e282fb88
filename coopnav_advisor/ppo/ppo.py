"""PPO with GAE, and the paper's imitation routines, on the grid tasks: one function, ``train``."""

from __future__ import annotations

import csv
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
from coopnav_advisor.grid.lighthouse import expert_mean_episode_length
from coopnav_advisor.ppo.config import TrainConfig
from coopnav_advisor.ppo.models import build_model
from coopnav_advisor.ppo.routines import compose_policy_loss, stage_at

__all__ = ["train", "evaluate", "save_checkpoint", "load_checkpoint", "CHECKPOINT_FORMAT", "GRID_KIND"]

CHECKPOINT_FORMAT = checkpoint.FORMAT_VERSION  # kept for older imports
GRID_KIND = "grid_ppo_model"
METRIC_FIELDS = [
    "step", "wall_time", "stage", "teacher_forcing", "mean_reward", "mean_episode_length", "episodes",
    "policy_loss", "value_loss", "entropy", "il_loss", "aux_loss", "advisor_weight_mean", "clip",
]
EVAL_FIELDS = ["step", "wall_time", "mean_return", "mean_episode_length", "success_rate"]


def _sample(logits: torch.Tensor) -> torch.Tensor:
    """Categorical sample by the Gumbel-max trick (argmax of logits - log Exp(1))."""
    return (logits - torch.empty_like(logits).exponential_().log()).argmax(-1)


@torch.no_grad()
def evaluate(
    model: nn.Module, task: str, env_kwargs: dict, episodes: int, seed: int, deterministic: bool = False
) -> dict[str, float]:
    """Run ``episodes`` episodes of the main policy (one per parallel env, goals balanced).

    ``success_rate`` is the fraction of episodes ending at the goal (lighthouse) or with a positive
    reward (poisoned_doors: the good door or the code door).
    """
    env = make_batched(task, episodes, seed=seed, **env_kwargs)
    # balanced goals (each corner / good door equally often) to cut the evaluation's variance
    goals = (np.arange(episodes) % 4 if task == "lighthouse" else
             1 + np.arange(episodes) % 3 if task == "poisoned_doors" else None)  # crossing: random layouts
    obs = torch.from_numpy(env.reset(goals=goals))
    state = model.initial_state(episodes)
    starts = torch.ones(episodes, dtype=torch.bool)
    alive = np.ones(episodes, dtype=bool)
    returns = np.zeros(episodes)
    lengths = np.zeros(episodes)
    success = np.zeros(episodes, dtype=bool)
    while alive.any():
        logits, _, _, state = model.step(obs, state, starts)
        action = logits.argmax(-1) if deterministic else _sample(logits)
        next_obs, r, term, trunc, _ = env.step(action.numpy())
        returns[alive] += r[alive]
        lengths[alive] += 1
        success |= alive & term & (r > 0)
        alive &= ~(term | trunc)
        obs = torch.from_numpy(env.reset_done(term | trunc))  # finished envs idle on a new episode
        starts = torch.from_numpy(term | trunc)
    return {
        "mean_return": float(returns.mean()),
        "mean_episode_length": float(lengths.mean()),
        "success_rate": float(success.mean()),
    }


def save_checkpoint(path: Path, model: nn.Module, config: TrainConfig, metrics: dict[str, Any]) -> None:
    """Write ``path`` (.pt state_dict) and its JSON card (.json), each atomically."""
    checkpoint.save_checkpoint(path, model.state_dict(),
                               {"kind": GRID_KIND, "config": asdict(config), "metrics": metrics})


def load_checkpoint(path: str | os.PathLike) -> tuple[nn.Module, TrainConfig]:
    """Rebuild the model of a checkpoint written by ``save_checkpoint``; returns (model, config).

    Raises ``coopnav_advisor.checkpoint.CheckpointError`` (a ValueError) for a missing, corrupt or
    foreign file.
    """
    state_dict, card = checkpoint.load_checkpoint(path)
    if card.get("kind", GRID_KIND) != GRID_KIND:  # cards written before "kind" existed have none
        raise checkpoint.CheckpointError(f"checkpoint {path} is a {card['kind']!r}, not a grid-task model")
    try:
        config = TrainConfig(**card["config"]).resolved()
    except (KeyError, TypeError, ValueError) as exc:
        raise checkpoint.CheckpointError(f"checkpoint {path} has an unusable config in its card: {exc}") from exc
    env = make_batched(config.task, 1, **config.env_kwargs())
    model = build_model(config.task, env.observation_size, env.num_actions)
    try:
        model.load_state_dict(state_dict)
    except RuntimeError as exc:  # missing, unexpected or mis-shaped tensors
        raise checkpoint.CheckpointError(f"checkpoint {path} does not fit a {config.task} model: {exc}") from exc
    return model.eval(), config


def train(config: TrainConfig) -> dict[str, Any]:
    """Train one policy with ``config.method`` on ``config.task``; write the run directory.

    Hyperparameters (defaults from the paper's Table A.3 unless noted):

    - ``num_envs`` = 20 parallel environments, each collecting ``rollout_steps`` = 100 steps per
      update (2000 steps per update, 150 updates for ``total_steps`` = 300k).
    - ``epochs`` = 4 passes over the rollout, each split into ``num_minibatches`` = 2 minibatches of
      whole env trajectories (10 rollouts each; the LSTM is re-unrolled from the rollout's start).
    - Adam (betas 0.9, 0.999, eps 1e-5), learning rate ``lr`` constant (searched in the paper;
      defaults per task in ``TASK_DEFAULTS``), gradient norm clipped to ``max_grad_norm`` = 0.5.
    - GAE with ``gamma`` = 0.99 and ``gae_lambda`` = 1.0; truncation at the time limit is treated as
      termination (no bootstrap; the time limit is part of the task, e.g. Lighthouse's -1).
      Advantages are normalised per minibatch when ``norm_adv``.
    - PPO clip ``clip`` = 0.1 decayed linearly to 0 over training (``clip_decay``); value loss
      ``vf_coef`` * 0.5 * (V - return)^2 with ``vf_coef`` = 0.5, trained whenever the current stage
      has an RL term; entropy bonus ``ent_coef`` = 0.01, part of the RL term (so ADVISOR scales it by
      1 - w).
    - Routines (``method``, ``stage_split``, ``static_weight``, ``alpha``): see
      ``coopnav_advisor.ppo.routines``. Teacher forcing executes the teacher's action with the
      stage's probability; the student's log-probability of the executed action is stored, and RL
      stages always run with teacher forcing 0, so PPO stays on-policy.

    Outputs in ``out_dir/name``: ``config.json`` (resolved config), ``metrics.csv`` (one row per
    update), ``eval.csv`` (every ``eval_every`` steps and at the end, ``eval_episodes`` stochastic
    episodes on separate seeds), ``checkpoints/final.pt`` + ``final.json`` (and periodic ones) and
    ``summary.json``. Returns the summary dict.
    """
    cfg = config.resolved()
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    run_dir = Path(cfg.out_dir) / cfg.name
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    checkpoint.atomic_write_json(run_dir / "config.json", asdict(cfg))

    env_kwargs = cfg.env_kwargs()
    env = make_batched(cfg.task, cfg.num_envs, seed=cfg.seed, **env_kwargs)
    model = build_model(cfg.task, env.observation_size, env.num_actions)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr, eps=1e-5)

    T, B = cfg.rollout_steps, cfg.num_envs
    steps_per_update = T * B
    num_updates = math.ceil(cfg.total_steps / steps_per_update)
    obs_buf = torch.zeros(T, B, *getattr(env, "observation_shape", ()), dtype=torch.long)  # crossing: 7x7x3
    starts_buf = torch.zeros(T, B, dtype=torch.bool)
    act_buf = torch.zeros(T, B, dtype=torch.long)
    teach_buf = torch.zeros(T, B, dtype=torch.long)
    logp_buf = torch.zeros(T, B)
    val_buf = torch.zeros(T, B)
    rew_buf = torch.zeros(T, B)
    done_buf = torch.zeros(T, B)

    obs = torch.from_numpy(env.reset())
    starts = torch.ones(B, dtype=torch.bool)
    state = model.initial_state(B)
    ep_return = np.zeros(B)
    ep_length = np.zeros(B, dtype=np.int64)
    mb_size = B // cfg.num_minibatches

    metrics_file = open(run_dir / "metrics.csv", "w", newline="")
    eval_file = open(run_dir / "eval.csv", "w", newline="")
    metrics_csv = csv.DictWriter(metrics_file, METRIC_FIELDS)
    eval_csv = csv.DictWriter(eval_file, EVAL_FIELDS)
    metrics_csv.writeheader()
    eval_csv.writeheader()
    start_time = time.time()
    step = 0
    next_eval = cfg.eval_every or math.inf
    next_ckpt = cfg.checkpoint_every or math.inf
    last_eval: dict[str, float] = {}
    bar = tqdm(total=num_updates * steps_per_update, disable=not cfg.progress, desc=cfg.name, unit="step")

    def run_eval() -> dict[str, float]:
        model.eval()
        result = evaluate(model, cfg.task, env_kwargs, cfg.eval_episodes, seed=10_000 + cfg.seed * 997 + step)
        model.train()
        eval_csv.writerow({"step": step, "wall_time": round(time.time() - start_time, 2), **result})
        eval_file.flush()
        return result

    try:
        for update in range(num_updates):
            progress = update / num_updates
            stage = stage_at(cfg.method, progress, cfg.stage_split)
            clip = cfg.clip * (1.0 - progress) if cfg.clip_decay else cfg.clip
            state0 = state.clone()
            finished_returns: list[float] = []
            finished_lengths: list[int] = []

            # ---- rollout ------------------------------------------------------------------------
            with torch.no_grad():
                for t in range(T):
                    logits, _, value, state = model.step(obs, state, starts)
                    teacher = torch.from_numpy(env.expert_actions())
                    action = _sample(logits)
                    if stage.teacher_forcing > 0.0:
                        forced = torch.from_numpy(rng.random(B) < stage.teacher_forcing)
                        action = torch.where(forced, teacher, action)
                    obs_buf[t], starts_buf[t], act_buf[t], teach_buf[t] = obs, starts, action, teacher
                    logp_buf[t] = torch.log_softmax(logits, -1).gather(-1, action[:, None]).squeeze(-1)
                    val_buf[t] = value
                    next_obs, reward, term, trunc, _ = env.step(action.numpy())
                    done = term | trunc
                    rew_buf[t] = torch.from_numpy(reward)
                    done_buf[t] = torch.from_numpy(done.astype(np.float32))
                    ep_return += reward
                    ep_length += 1
                    if done.any():
                        finished_returns.extend(ep_return[done].tolist())
                        finished_lengths.extend(ep_length[done].tolist())
                        ep_return[done] = 0.0
                        ep_length[done] = 0
                    obs = torch.from_numpy(env.reset_done(done))
                    starts = torch.from_numpy(done)
                next_value = model.step(obs, state, starts)[2]  # bootstrap only; state is not advanced

                # ---- GAE ------------------------------------------------------------------------
                advantages = torch.zeros(T, B)
                last = torch.zeros(B)
                for t in reversed(range(T)):
                    nonterminal = 1.0 - done_buf[t]
                    next_v = next_value if t == T - 1 else val_buf[t + 1]
                    delta = rew_buf[t] + cfg.gamma * next_v * nonterminal - val_buf[t]
                    last = delta + cfg.gamma * cfg.gae_lambda * nonterminal * last
                    advantages[t] = last
                returns = advantages + val_buf
            step += steps_per_update

            # ---- update ---------------------------------------------------------------------------
            sums = {k: 0.0 for k in ("policy_loss", "value_loss", "entropy", "il_loss", "aux_loss", "advisor_weight_mean")}
            n_batches = 0
            for _ in range(cfg.epochs):
                perm = torch.randperm(B)
                for k in range(cfg.num_minibatches):
                    mb = perm[k * mb_size : (k + 1) * mb_size]
                    logits, aux_logits, values = model.unroll(obs_buf[:, mb], starts_buf[:, mb], state0[mb])
                    adv = advantages[:, mb].reshape(-1)
                    if cfg.norm_adv and stage.uses_rl:
                        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                    policy_loss, parts = compose_policy_loss(
                        stage.loss,
                        logits.reshape(-1, logits.shape[-1]),
                        aux_logits.reshape(-1, aux_logits.shape[-1]),
                        teach_buf[:, mb].reshape(-1),
                        act_buf[:, mb].reshape(-1),
                        logp_buf[:, mb].reshape(-1),
                        adv,
                        clip=clip,
                        ent_coef=cfg.ent_coef,
                        alpha=cfg.alpha,
                        static_weight=cfg.static_weight,
                        train_aux=stage.train_aux,
                    )
                    value_loss = 0.5 * (values.reshape(-1) - returns[:, mb].reshape(-1)).pow(2).mean()
                    loss = policy_loss + (cfg.vf_coef * value_loss if stage.uses_rl else 0.0)
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
                    optimizer.step()
                    sums["policy_loss"] += float(parts["main"].detach().mean())
                    sums["value_loss"] += float(value_loss.detach())
                    sums["entropy"] += float(parts["entropy"].detach().mean())
                    sums["il_loss"] += float(parts["il"].detach().mean())
                    sums["aux_loss"] += float(parts["aux"].detach().mean())
                    sums["advisor_weight_mean"] += float(parts["weight"].detach().mean())
                    n_batches += 1

            row = {
                "step": step,
                "wall_time": round(time.time() - start_time, 2),
                "stage": stage.loss,
                "teacher_forcing": round(stage.teacher_forcing, 4),
                "mean_reward": float(np.mean(finished_returns)) if finished_returns else "",
                "mean_episode_length": float(np.mean(finished_lengths)) if finished_lengths else "",
                "episodes": len(finished_returns),
                "clip": round(clip, 5),
                **{k: round(v / n_batches, 6) for k, v in sums.items()},
            }
            metrics_csv.writerow(row)
            metrics_file.flush()
            if step >= next_eval and update < num_updates - 1:
                last_eval = run_eval()
                next_eval += cfg.eval_every
            if step >= next_ckpt and update < num_updates - 1:
                save_checkpoint(run_dir / "checkpoints" / f"step{step}.pt", model, cfg, {"step": step, **last_eval})
                next_ckpt += cfg.checkpoint_every
            bar.update(steps_per_update)
            if finished_returns:
                bar.set_postfix(reward=f"{row['mean_reward']:.3f}", length=f"{row['mean_episode_length']:.1f}")

        final = run_eval()
    finally:
        bar.close()
        metrics_file.close()
        eval_file.close()
    wall = time.time() - start_time
    summary = {"name": cfg.name, "task": cfg.task, "method": cfg.method, "seed": cfg.seed, "steps": step,
               "wall_time": round(wall, 2), "steps_per_second": round(step / wall, 1), **final}
    if cfg.task == "lighthouse":
        summary["expert_mean_episode_length"] = expert_mean_episode_length(
            cfg.world_radius, cfg.expert_view_radius, cfg.max_steps)
        summary["student_view_expert_mean_episode_length"] = expert_mean_episode_length(
            cfg.world_radius, cfg.view_radius, cfg.max_steps)
    save_checkpoint(run_dir / "checkpoints" / "final.pt", model, cfg, summary)
    checkpoint.atomic_write_json(run_dir / "summary.json", summary)
    return summary
