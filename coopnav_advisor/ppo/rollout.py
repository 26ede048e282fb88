"""Rollout collection and advantages: the first half of a PPO iteration, as plain functions.

``RolloutCollector`` owns a batched env and what carries over between rollouts (the current
observations, episode-start flags, the recurrent state and the returns of unfinished episodes);
``collect`` runs the policy for ``T`` steps and returns a ``Rollout``. ``gae`` turns a rollout's
rewards and values into advantages.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch
from torch import nn

__all__ = ["Rollout", "RolloutCollector", "gae", "sample_actions"]


def sample_actions(logits: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Categorical samples by the Gumbel-max trick (argmax of logits - log Exp(1))."""
    noise = torch.empty_like(logits).exponential_(generator=generator)
    return (logits - noise.log()).argmax(-1)


@dataclass
class Rollout:
    """``T`` steps of ``B`` envs; every tensor is (T, B) (observations (T, B, *obs_shape))."""

    obs: torch.Tensor
    starts: torch.Tensor  # bool: the step begins an episode (the recurrent state is reset)
    actions: torch.Tensor  # the executed actions
    teacher: torch.Tensor  # the expert's actions
    log_probs: torch.Tensor  # the student's log-probability of the executed action
    values: torch.Tensor
    rewards: torch.Tensor
    dones: torch.Tensor  # float: the episode ended at this step (terminated or truncated)
    state0: torch.Tensor  # (B, S) recurrent state at the rollout's first step
    next_value: torch.Tensor  # (B,) value of the state after the last step (the bootstrap)
    finished_returns: list[float] = field(default_factory=list)
    finished_lengths: list[int] = field(default_factory=list)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.actions.shape)


def gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, next_value: torch.Tensor,
        gamma: float, lam: float) -> torch.Tensor:
    """Generalised advantage estimates (T, B).

    An episode's end (``dones`` = 1) cuts both the bootstrap and the accumulation, truncation
    included: the time limit is part of the grid tasks, as in the released code (whose masks do
    not tell the two apart). The last step bootstraps from ``next_value``.
    """
    T = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(T)):
        nonterminal = 1.0 - dones[t]
        next_v = next_value if t == T - 1 else values[t + 1]
        delta = rewards[t] + gamma * next_v * nonterminal - values[t]
        last = delta + gamma * lam * nonterminal * last
        advantages[t] = last
    return advantages


class RolloutCollector:
    """Steps ``env`` with a model's policy, rollout after rollout (no learning here)."""

    def __init__(self, env, model: nn.Module, rng: np.random.Generator) -> None:
        self.env, self.model, self.rng = env, model, rng
        self.B = env.num_envs
        self.obs = torch.from_numpy(env.reset())
        self.starts = torch.ones(self.B, dtype=torch.bool)
        self.state = model.initial_state(self.B)
        self.ep_return = np.zeros(self.B)
        self.ep_length = np.zeros(self.B, dtype=np.int64)

    @torch.no_grad()
    def collect(self, T: int, teacher_forcing: Sequence[float]) -> Rollout:
        """``T`` steps; at step t the teacher's action is executed with probability ``teacher_forcing[t]``.

        The student's log-probability of the executed action is stored, so that an RL stage (whose
        teacher forcing is always 0) stays on-policy.
        """
        B, env, model = self.B, self.env, self.model
        obs_buf = torch.zeros(T, B, *self.obs.shape[1:], dtype=self.obs.dtype)
        starts_buf = torch.zeros(T, B, dtype=torch.bool)
        act_buf, teach_buf = torch.zeros(T, B, dtype=torch.long), torch.zeros(T, B, dtype=torch.long)
        logp_buf, val_buf, rew_buf, done_buf = (torch.zeros(T, B) for _ in range(4))
        rollout = Rollout(obs_buf, starts_buf, act_buf, teach_buf, logp_buf, val_buf, rew_buf, done_buf,
                          state0=self.state.clone(), next_value=torch.zeros(B))
        for t in range(T):
            logits, _, value, self.state = model.step(self.obs, self.state, self.starts)
            teacher = torch.from_numpy(env.expert_actions())
            action = sample_actions(logits)
            if teacher_forcing[t] > 0.0:
                forced = torch.from_numpy(self.rng.random(B) < teacher_forcing[t])
                action = torch.where(forced, teacher, action)
            obs_buf[t], starts_buf[t], act_buf[t], teach_buf[t] = self.obs, self.starts, action, teacher
            logp_buf[t] = torch.log_softmax(logits, -1).gather(-1, action[:, None]).squeeze(-1)
            val_buf[t] = value
            _, reward, term, trunc, _ = env.step(action.numpy())
            done = term | trunc
            rew_buf[t] = torch.from_numpy(reward)
            done_buf[t] = torch.from_numpy(done.astype(np.float32))
            self.ep_return += reward
            self.ep_length += 1
            if done.any():
                rollout.finished_returns.extend(self.ep_return[done].tolist())
                rollout.finished_lengths.extend(self.ep_length[done].tolist())
                self.ep_return[done] = 0.0
                self.ep_length[done] = 0
            self.obs = torch.from_numpy(env.reset_done(done))
            self.starts = torch.from_numpy(done)
        rollout.next_value = model.step(self.obs, self.state, self.starts)[2]  # the state is not advanced
        return rollout
