"""One MADDPG learner for every CoopNav method: RL, DAgger, the static IL+RL mix and ADVISOR.

All agents share one actor (and one centralized critic, the reward being shared). An update is

1. critic (methods with RL): ``y = r + gamma * Q'(o', a')`` with ``a'`` a Gumbel-softmax sample
   of the target actor at ``o'``; mean squared TD error; gradient-norm clipping; Adam.
2. actor: per sample (batch element b, agent i) an imitation term and an RL term, combined by
   the loss core (:mod:`coopnav_advisor.losses`):

   - imitation ``|p_teacher - p_student|^2`` (the paper's CoopNav distance), with the teacher's
     probabilities stored in the buffer;
   - RL: the deterministic-policy-gradient surrogate ``-(dQ/da_i) . a_i`` with ``dQ/da_i``
     evaluated at the actor's own Gumbel-softmax actions and held constant, so that its
     gradient summed over agents is exactly the gradient of ``-Q(o, a(o))``, split per agent;
     that split is what lets ADVISOR weight RL per agent and per state;
   - ``rl``: RL only; ``dagger``: imitation only; ``bc_rl_static``: ``0.5 * IL + 0.5 * RL``;
     ``advisor``: ``w * IL + (1 - w) * RL`` with ``w = exp(-alpha |p_aux - p_teacher|^2)`` from
     an auxiliary imitation-only head trained beside the main head.

   The per-sample losses are summed over agents and averaged over the batch; RL methods add the
   paper code's small logit penalty ``1e-3 * mean(logits^2)``.
3. soft update of both target networks by ``tau``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from coopnav_advisor.actors import Actor, gumbel_softmax_sample
from coopnav_advisor.critics import make_critic
from coopnav_advisor.losses import advisor_weight, mix_losses, squared_l2_distance

METHODS = ("rl", "dagger", "bc_rl_static", "advisor")
TEACHER_METHODS = ("dagger", "bc_rl_static", "advisor")


@dataclass
class LearnerSettings:
    """Hyperparameters of one learner (see :class:`coopnav_advisor.maddpg.train.TrainConfig`)."""

    method: str = "rl"
    critic: str = "pic"
    pool: str = "max"
    hidden: int = 128
    lr: float = 1e-2
    gamma: float = 0.95
    tau: float = 0.01
    grad_clip: float = 0.5
    alpha: float = 0.01
    advisor_threshold: float = 0.0
    static_weight: float = 0.5
    logit_penalty: float = 1e-3


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """``target <- (1 - tau) * target + tau * source``, parameter by parameter."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


class MADDPGLearner:
    """Networks, optimizers and the update of one CoopNav run; see the module docstring."""

    def __init__(self, num_agents: int, obs_dim: int, settings: LearnerSettings,
                 total_updates: int | None = None, lr_decay: bool = False) -> None:
        if settings.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {settings.method!r}")
        self.settings = settings
        self.method = settings.method
        self.uses_rl = settings.method != "dagger"
        self.num_agents = num_agents
        self.actor = Actor(obs_dim, settings.hidden, aux_head=settings.method == "advisor")
        self.actor_target = copy.deepcopy(self.actor)
        # foreach: one fused kernel per step instead of one per parameter (small nets, CPU).
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=settings.lr, foreach=True)
        self.critic = make_critic(settings.critic, num_agents, obs_dim, 5, settings.hidden, settings.pool)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_optim = torch.optim.Adam(self.critic.parameters(), lr=settings.lr, foreach=True)
        for net in (self.actor_target, self.critic_target):
            net.requires_grad_(False)
        self.schedulers = []
        if lr_decay:
            if not total_updates:
                raise ValueError("lr_decay needs total_updates")
            factor = _paper_lr_schedule(total_updates)
            used = (self.actor_optim, self.critic_optim) if self.uses_rl else (self.actor_optim,)
            self.schedulers = [torch.optim.lr_scheduler.LambdaLR(opt, factor) for opt in used]

    # ------------------------------------------------------------------ the update
    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One critic and one actor step on ``batch`` (tensors as stored by the replay buffer)."""
        stats: dict[str, float] = {}
        if self.uses_rl:
            stats.update(self._update_critic(batch))
        stats.update(self._update_actor(batch))
        soft_update(self.actor_target, self.actor, self.settings.tau)
        if self.uses_rl:
            soft_update(self.critic_target, self.critic, self.settings.tau)
        for scheduler in self.schedulers:
            scheduler.step()
        return stats

    def critic_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean squared TD error and the TD target (no gradient through the target)."""
        with torch.no_grad():
            next_actions = gumbel_softmax_sample(self.actor_target(batch["next_obs"]))
            next_q = self.critic_target(batch["next_obs"], next_actions).squeeze(-1)
            target = batch["reward"] + self.settings.gamma * next_q
        q = self.critic(batch["obs"], batch["actions"]).squeeze(-1)
        return F.mse_loss(q, target), target

    def _update_critic(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        loss, target = self.critic_loss(batch)
        self.critic_optim.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.critic.parameters(), self.settings.grad_clip,
                                             foreach=True)
        self.critic_optim.step()
        return {"critic_loss": loss.item(), "critic_grad_norm": grad_norm.item(),
                "td_target": target.mean().item()}

    def actor_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """The method's actor loss (scalar) and its parts; see the module docstring."""
        obs = batch["obs"]
        if self.actor.has_aux_head:
            logits, aux_logits = self.actor.forward_with_aux(obs)
        else:
            logits, aux_logits = self.actor(obs), None
        stats: dict[str, float] = {}
        teacher_probs = batch.get("teacher_probs")
        imitation = None
        if self.method in ("dagger", "bc_rl_static", "advisor"):
            imitation = squared_l2_distance(F.softmax(logits, dim=-1), teacher_probs)  # (B, N)
            stats["imitation"] = imitation.mean().item()
        rl = None
        if self.uses_rl:
            actions = gumbel_softmax_sample(logits)
            rl, q = self._policy_gradient_surrogate(obs, actions)  # (B, N), (B,)
            stats["q"] = q.mean().item()

        if self.method == "rl":
            per_sample = rl
        elif self.method == "dagger":
            per_sample = imitation
        elif self.method == "bc_rl_static":
            per_sample = mix_losses(imitation, rl, self.settings.static_weight)
        else:  # advisor
            aux_distance = squared_l2_distance(F.softmax(aux_logits, dim=-1), teacher_probs)
            weight = advisor_weight(aux_distance, self.settings.alpha, self.settings.advisor_threshold)
            per_sample = mix_losses(imitation, rl, weight) + aux_distance
            stats["advisor_weight"] = weight.mean().item()
            stats["aux_imitation"] = aux_distance.mean().item()

        loss = per_sample.sum(dim=-1).mean()
        if self.uses_rl:
            loss = loss + self.settings.logit_penalty * logits.pow(2).mean()
        stats["actor_loss"] = loss.item()
        return loss, stats

    def _policy_gradient_surrogate(self, obs: torch.Tensor, actions: torch.Tensor
                                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-agent DPG surrogate ``-(dQ/da_i) . a_i`` (its gradient is that of -Q through a_i)."""
        probe = actions.detach().requires_grad_(True)
        q = self.critic(obs, probe).squeeze(-1)
        (dq_da,) = torch.autograd.grad(q.sum(), probe)
        return -(dq_da * actions).sum(dim=-1), q.detach()

    def _update_actor(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        loss, stats = self.actor_loss(batch)
        self.actor_optim.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.actor.parameters(), self.settings.grad_clip,
                                             foreach=True)
        self.actor_optim.step()
        stats["actor_grad_norm"] = grad_norm.item()
        return stats

    # ------------------------------------------------------------------ state
    @property
    def lr(self) -> float:
        return self.actor_optim.param_groups[0]["lr"]

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "schedulers": [s.state_dict() for s in self.schedulers],
        }

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        for scheduler, s in zip(self.schedulers, state["schedulers"]):
            scheduler.load_state_dict(s)


def _paper_lr_schedule(total_updates: int):
    """The PIC code's decay: constant for the first half of the updates, then linear to 0."""
    half = total_updates / 2

    def factor(update: int) -> float:
        if update <= half:
            return 1.0
        return max(0.0, 1.0 - (update - half) / (total_updates - half))

    return factor
