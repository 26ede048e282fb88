"""The PPO update of one rollout: epochs over minibatches of whole env trajectories.

Every loss comes from ``coopnav_advisor.ppo.routines`` (and through it the shared loss core);
this module only batches, re-unrolls the recurrent model from the rollout's first state, and
steps the optimiser.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from coopnav_advisor.ppo.rollout import Rollout
from coopnav_advisor.ppo.routines import Stage, compose_policy_loss, value_loss

__all__ = ["UpdateSettings", "normalise", "minibatch_groups", "minibatch_loss", "ppo_update", "STAT_NAMES"]

STAT_NAMES = ("policy_loss", "value_loss", "entropy", "il_loss", "aux_loss", "advisor_weight_mean")


@dataclass(frozen=True)
class UpdateSettings:
    """What one update needs from the run's config (see ``TrainConfig``)."""

    epochs: int
    num_minibatches: int
    clip: float  # this update's PPO clip (after the stage's decay)
    ent_coef: float
    vf_coef: float
    max_grad_norm: float
    alpha: float
    static_weight: float | None
    clip_value_loss: bool
    norm_adv: bool
    adv_norm_scope: str  # "rollout" or "minibatch"


def normalise(advantages: torch.Tensor, dim: tuple[int, ...] | None = None) -> torch.Tensor:
    """(A - mean) / (std + 1e-5), AllenAct's normalisation (sample std), over all of ``advantages``
    or, for a population, over ``dim`` (each draw's own statistics)."""
    if dim is None:
        return (advantages - advantages.mean()) / (advantages.std() + 1e-5)
    return (advantages - advantages.mean(dim, keepdim=True)) / (advantages.std(dim, keepdim=True) + 1e-5)


def minibatch_groups(num_envs: int, num_minibatches: int, generator: torch.Generator | None = None) -> list[torch.Tensor]:
    """The envs of each minibatch: fixed contiguous groups, visited in a random order per epoch
    (AllenAct's ``batched_experience_generator``)."""
    bounds = torch.linspace(0, num_envs, num_minibatches + 1).round().long().tolist()
    groups = [torch.arange(a, b) for a, b in zip(bounds[:-1], bounds[1:])]
    order = torch.randperm(num_minibatches, generator=generator).tolist()
    return [groups[k] for k in order]


def minibatch_loss(model: nn.Module, rollout: Rollout, mb: torch.Tensor, advantages: torch.Tensor,
                   returns: torch.Tensor, stage: Stage, s: UpdateSettings):
    """The scalar loss of the envs ``mb`` of ``rollout`` (re-unrolled from the rollout's first state),
    the policy loss's per-sample parts and the mean critic loss. ``advantages`` are as the update
    uses them (normalised over the rollout when ``adv_norm_scope`` says so)."""
    logits, aux_logits, values = model.unroll(rollout.obs[:, mb], rollout.starts[:, mb], rollout.state0[mb])
    adv = advantages[:, mb].reshape(-1)
    if s.norm_adv and stage.uses_rl and s.adv_norm_scope == "minibatch":
        adv = normalise(adv)
    policy_loss, parts = compose_policy_loss(
        stage.loss,
        logits.reshape(-1, logits.shape[-1]),
        aux_logits.reshape(-1, aux_logits.shape[-1]),
        rollout.teacher[:, mb].reshape(-1),
        rollout.actions[:, mb].reshape(-1),
        rollout.log_probs[:, mb].reshape(-1),
        adv,
        clip=s.clip,
        ent_coef=s.ent_coef,
        alpha=s.alpha,
        static_weight=s.static_weight,
        train_aux=stage.train_aux,
    )
    value_clip = s.clip if s.clip_value_loss else None
    critic = value_loss(values.reshape(-1), rollout.values[:, mb].reshape(-1),
                        returns[:, mb].reshape(-1), value_clip).mean()
    return policy_loss + (s.vf_coef * critic if stage.uses_rl else 0.0), parts, critic


def ppo_update(model: nn.Module, optimizer: torch.optim.Optimizer, rollout: Rollout, advantages: torch.Tensor,
               stage: Stage, s: UpdateSettings) -> dict[str, float]:
    """Update ``model`` on ``rollout`` with the losses of ``stage``; returns the mean of each statistic."""
    returns = advantages + rollout.values
    if s.norm_adv and stage.uses_rl and s.adv_norm_scope == "rollout":
        advantages = normalise(advantages)
    sums = dict.fromkeys(STAT_NAMES, 0.0)
    n = 0
    T, B = rollout.shape
    for _ in range(s.epochs):
        for mb in minibatch_groups(B, s.num_minibatches):
            loss, parts, critic = minibatch_loss(model, rollout, mb, advantages, returns, stage, s)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), s.max_grad_norm)
            optimizer.step()
            for name, value in (("policy_loss", parts["main"]), ("value_loss", critic), ("entropy", parts["entropy"]),
                                ("il_loss", parts["il"]), ("aux_loss", parts["aux"]),
                                ("advisor_weight_mean", parts["weight"])):
                sums[name] += float(value.detach().mean())
            n += 1
    return {k: v / n for k, v in sums.items()}
