"""One MADDPG learner for every CoopNav method: RL, DAgger, the static IL+RL mix and ADVISOR.

All agents share one actor (and one centralized critic, the reward being shared). An update is,
with the defaults (those of the paper's released code, IouJenLiu/advisor_mpe ``maddpg/``):

1. actor, on one sampled batch: per sample (batch element b, agent i) an imitation term and an RL
   term, combined by the loss core (:mod:`coopnav_advisor.losses`):

   - imitation ``|p_teacher - p_student|^2`` (the paper's CoopNav distance), with the teacher's
     probabilities stored in the buffer; averaged over agents (``imitation_reduction="mean"``);
   - RL: the deterministic-policy-gradient surrogate ``-(dQ/da_i) . a_i`` with ``a = softmax(
     logits)`` (no Gumbel noise in the update: ``update_noise=False``) and ``dQ/da_i`` held
     constant, so that its gradient summed over agents is exactly the gradient of ``-Q(o, a(o))``;
     plus the small logit penalty ``logit_penalty * mean(logits^2)``;
   - ``rl``: RL only; ``dagger``: imitation only (its gradient is not clipped:
     ``clip_imitation_grad=False``); ``bc_rl_static``: imitation weighted 0.5, RL 0.5;
     ``advisor``: imitation weighted ``w = exp(-alpha |p_aux - p_teacher|^2)`` per sample, RL
     weighted by the batch mean of ``1 - w`` (``rl_weighting="batch_mean"``, what the released
     code computes), where ``p_aux`` comes from a separate imitation-only network with its own
     Adam optimiser (``aux_policy="network"``), updated after the actor on the same batch.
2. soft update of the target actor and (methods with RL) the target critic by ``tau``.
3. critic (methods with RL), on a second sampled batch: ``y = r + gamma * Q'(o', a')`` with
   ``a' = softmax(actor(o'))`` of the online actor (``td_actor="online"``); mean squared TD error;
   gradient-norm clipping; Adam; another soft update of the target critic (so two per update:
   ``critic_target_updates=2``).

Every released choice is a setting; :data:`PROJECT_V1_SETTINGS` holds this project's earlier
choices (critic first on the same batch, Gumbel noise in the update, the target actor in the TD
target, imitation summed over agents, per-sample RL weights, an auxiliary head).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from coopnav_advisor.actors import Actor, action_softmax, gumbel_softmax_sample
from coopnav_advisor.checkpoint import load_fused_adam_state
from coopnav_advisor.critics import make_critic
from coopnav_advisor.losses import advisor_weight, squared_l2_distance

METHODS = ("rl", "dagger", "bc_rl_static", "advisor")
TEACHER_METHODS = ("dagger", "bc_rl_static", "advisor")
IMITATION_REDUCTIONS = ("mean", "sum")
RL_WEIGHTINGS = ("batch_mean", "per_sample")
AUX_POLICIES = ("network", "head")
TD_ACTORS = ("online", "target")
UPDATE_ORDERS = ("actor_first", "critic_first")

# This project's choices before it followed the released code (runs up to the visibility-1.6
# reproduction); TrainConfig.from_run_json fills them in for such runs.
PROJECT_V1_SETTINGS = {
    "alpha": 0.01,
    "imitation_reduction": "sum",
    "rl_weighting": "per_sample",
    "aux_policy": "head",
    "update_noise": True,
    "td_actor": "target",
    "critic_target_updates": 1,
    "update_order": "critic_first",
    "clip_imitation_grad": True,
}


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
    alpha: float = 0.4
    advisor_threshold: float = 0.0
    static_weight: float = 0.5
    logit_penalty: float = 1e-3
    imitation_reduction: str = "mean"
    rl_weighting: str = "batch_mean"
    aux_policy: str = "network"
    update_noise: bool = False
    td_actor: str = "online"
    critic_target_updates: int = 2
    update_order: str = "actor_first"
    clip_imitation_grad: bool = False

    def __post_init__(self) -> None:
        for name, allowed in (("method", METHODS), ("imitation_reduction", IMITATION_REDUCTIONS),
                              ("rl_weighting", RL_WEIGHTINGS), ("aux_policy", AUX_POLICIES),
                              ("td_actor", TD_ACTORS), ("update_order", UPDATE_ORDERS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.critic_target_updates not in (1, 2):
            raise ValueError(f"critic_target_updates must be 1 or 2, got {self.critic_target_updates!r}")


def soft_update(target: nn.Module | list[torch.Tensor], source: nn.Module | list[torch.Tensor],
                tau: float) -> None:
    """``target <- (1 - tau) * target + tau * source``, parameter by parameter (modules, or lists
    of their parameters)."""
    if isinstance(target, nn.Module):
        target, source = list(target.parameters()), list(source.parameters())
    with torch.no_grad():
        torch._foreach_lerp_(target, source, tau)


class MADDPGLearner:
    """Networks, optimizers and the update of one CoopNav run; see the module docstring.

    ``lr_schedule``: ``None`` (fixed), ``"linear"`` (the released code: the train loop calls
    :meth:`begin_episodes` and the lr falls linearly from the first episode to 0 at
    ``total_episodes``) or ``"half_linear"`` (constant for half of ``total_updates``, then linear
    to 0, stepped per update).
    """

    def __init__(self, num_agents: int, obs_dim: int, settings: LearnerSettings,
                 total_updates: int | None = None, lr_decay: bool = False,
                 lr_schedule: str = "half_linear", total_episodes: int | None = None) -> None:
        self.settings = settings
        self.method = settings.method
        self.uses_rl = settings.method != "dagger"
        self.num_agents = num_agents
        self.last_advisor_weight: torch.Tensor | None = None  # (B, N) of the last ADVISOR update
        head_aux = settings.method == "advisor" and settings.aux_policy == "head"
        self.actor = Actor(obs_dim, settings.hidden, aux_head=head_aux)
        self.actor_target = copy.deepcopy(self.actor)
        self.actor_optim = _adam(self.actor.parameters(), settings.lr)
        self.critic = make_critic(settings.critic, num_agents, obs_dim, 5, settings.hidden, settings.pool)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_optim = _adam(self.critic.parameters(), settings.lr)
        for net in (self.actor_target, self.critic_target):
            net.requires_grad_(False)
        # ADVISOR's auxiliary imitation-only policy as its own network and optimiser (released code)
        self.aux_actor = self.aux_optim = None
        self._aux_distance = None  # (obs, distance with graph) of the last actor loss
        if settings.method == "advisor" and settings.aux_policy == "network":
            self.aux_actor = Actor(obs_dim, settings.hidden)
            self.aux_optim = _adam(self.aux_actor.parameters(), settings.lr)
        # Parameter lists made once (the modules keep their parameter objects, load_state_dict
        # included): listing a module's parameters on every clip and soft update costs time.
        self._params = {name: list(net.parameters()) for name, net in (
            ("actor", self.actor), ("actor_target", self.actor_target), ("critic", self.critic),
            ("critic_target", self.critic_target), ("aux", self.aux_actor)) if net is not None}
        self._decayed = (self.actor_optim, self.critic_optim) if self.uses_rl else (self.actor_optim,)
        self.lr_schedule = lr_schedule if lr_decay else None
        self.total_episodes = total_episodes
        self.schedulers = []
        if self.lr_schedule == "half_linear":
            if not total_updates:
                raise ValueError("lr_schedule 'half_linear' needs total_updates")
            factor = _half_linear_schedule(total_updates)
            self.schedulers = [torch.optim.lr_scheduler.LambdaLR(opt, factor) for opt in self._decayed]
        elif self.lr_schedule == "linear":
            if not total_episodes:
                raise ValueError("lr_schedule 'linear' needs total_episodes")
        elif self.lr_schedule is not None:
            raise ValueError(f"lr_schedule must be 'linear' or 'half_linear', got {lr_schedule!r}")

    # ------------------------------------------------------------------ the update
    def begin_episodes(self, episodes_done: int) -> None:
        """Set the lr for the episodes that start now (``lr_schedule="linear"``; else nothing).

        The released code lowers the lr after every episode i to ``lr * (1 - i / E)``, so episode
        k >= 1 runs at ``lr * (1 - (k - 1) / E)``; here a batch of environments starts its
        episodes together and runs at the value of its first episode.
        """
        if self.lr_schedule != "linear":
            return
        factor = max(0.0, 1.0 - max(episodes_done - 1, 0) / self.total_episodes)
        for optim in self._decayed:
            for group in optim.param_groups:
                group["lr"] = self.settings.lr * factor

    def update(self, batch: dict[str, torch.Tensor],
               critic_batch: dict[str, torch.Tensor] | None = None) -> dict[str, float]:
        """One actor and one critic step; the critic's on ``critic_batch`` when given."""
        critic_batch = batch if critic_batch is None else critic_batch
        stats: dict[str, float] = {}
        if self.settings.update_order == "actor_first":  # the released order
            stats.update(self._update_actor(batch))
            self._soft_update("actor")
            if self.uses_rl:
                if self.settings.critic_target_updates == 2:
                    self._soft_update("critic")
                stats.update(self._update_critic(critic_batch))
                self._soft_update("critic")
        else:
            if self.uses_rl:
                stats.update(self._update_critic(critic_batch))
            stats.update(self._update_actor(batch))
            self._soft_update("actor")
            if self.uses_rl:
                for _ in range(self.settings.critic_target_updates):
                    self._soft_update("critic")
        for scheduler in self.schedulers:
            scheduler.step()
        return stats

    def _soft_update(self, name: str) -> None:
        soft_update(self._params[name + "_target"], self._params[name], self.settings.tau)

    def _policy(self, logits: torch.Tensor) -> torch.Tensor:
        """The actions an update differentiates through: softmax, or a Gumbel-softmax sample."""
        return gumbel_softmax_sample(logits) if self.settings.update_noise else action_softmax(logits)

    def critic_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean squared TD error and the TD target (no gradient through the target)."""
        with torch.no_grad():
            actor = self.actor if self.settings.td_actor == "online" else self.actor_target
            next_actions = self._policy(actor(batch["next_obs"]))
            next_q = self.critic_target(batch["next_obs"], next_actions).squeeze(-1)
            target = batch["reward"] + self.settings.gamma * next_q
        q = self.critic(batch["obs"], batch["actions"]).squeeze(-1)
        return F.mse_loss(q, target), target

    def _update_critic(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        loss, target = self.critic_loss(batch)
        self.critic_optim.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self._params["critic"], self.settings.grad_clip,
                                             foreach=True)
        self.critic_optim.step()
        return {"critic_loss": loss.item(), "critic_grad_norm": grad_norm.item(),
                "td_target": target.mean().item()}

    def _over_agents(self, per_agent: torch.Tensor) -> torch.Tensor:
        """(B, N) -> (B,): the imitation terms' reduction over agents."""
        if self.settings.imitation_reduction == "mean":
            return per_agent.mean(dim=-1)
        return per_agent.sum(dim=-1)

    def actor_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """The method's actor loss (scalar) and its parts; see the module docstring."""
        settings = self.settings
        obs = batch["obs"]
        if self.actor.has_aux_head:
            logits, aux_logits = self.actor.forward_with_aux(obs)
        else:
            logits, aux_logits = self.actor(obs), None
        stats: dict[str, float] = {}
        teacher_probs = batch.get("teacher_probs")
        imitation = probs = None
        if self.method in TEACHER_METHODS:
            probs = action_softmax(logits)
            imitation = squared_l2_distance(probs, teacher_probs)  # (B, N)
            stats["imitation"] = imitation.mean().item()
        if not self.uses_rl:  # dagger
            loss = self._over_agents(imitation).mean()
            stats["actor_loss"] = loss.item()
            return loss, stats

        # the imitation term's softmax is the policy's when the update adds no noise
        actions = probs if probs is not None and not settings.update_noise else self._policy(logits)
        rl, q = self._policy_gradient_surrogate(obs, actions)  # (B, N), (B,)
        stats["q"] = q.mean().item()
        penalty = settings.logit_penalty * logits.pow(2).mean()
        if self.method == "rl":
            loss = rl.sum(dim=-1).mean() + penalty
            stats["actor_loss"] = loss.item()
            return loss, stats

        if self.method == "bc_rl_static":
            weight = torch.full_like(imitation, settings.static_weight)
        else:  # advisor
            if aux_logits is None:  # the separate auxiliary network, trained apart on this batch:
                # its forward runs once, here; the weight reads it detached, its own update
                # (right after the actor's, parameters unchanged in between) back-propagates it
                live = squared_l2_distance(action_softmax(self.aux_actor(obs)), teacher_probs)
                self._aux_distance = (obs, live)
                aux_distance = live.detach()
            else:
                aux_distance = squared_l2_distance(action_softmax(aux_logits), teacher_probs)
            weight = advisor_weight(aux_distance, settings.alpha, settings.advisor_threshold)
            self.last_advisor_weight = weight  # detached; for the weight histogram
            stats["advisor_weight"] = weight.mean().item()
            stats["aux_imitation"] = aux_distance.mean().item()
        loss = self._over_agents(weight * imitation).mean()
        if settings.rl_weighting == "batch_mean":
            # the released code's (B,) RL weights times its (B, 1) policy loss broadcast to
            # (B, B), whose mean is mean(1 - w) * mean(policy loss + penalty)
            loss = loss + (1.0 - weight).mean() * (rl.sum(dim=-1).mean() + penalty)
        else:
            loss = loss + ((1.0 - weight) * rl).sum(dim=-1).mean() + penalty
        if self.actor.has_aux_head:  # the head learns from its own imitation term only
            loss = loss + self._over_agents(aux_distance).mean()
        stats["actor_loss"] = loss.item()
        return loss, stats

    def _policy_gradient_surrogate(self, obs: torch.Tensor, actions: torch.Tensor
                                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-agent DPG surrogate ``-(dQ/da_i) . a_i`` (its gradient is that of -Q through a_i)."""
        probe = actions.detach().requires_grad_(True)
        # Only dQ/da is wanted: with the critic's weights frozen for this forward, no backward
        # step computes (or keeps inputs for) their gradients.
        _set_requires_grad(self._params["critic"], False)
        try:
            q = self.critic(obs, probe).squeeze(-1)
        finally:
            _set_requires_grad(self._params["critic"], True)
        (dq_da,) = torch.autograd.grad(q.sum(), probe)
        return -(dq_da * actions).sum(dim=-1), q.detach()

    def _update_actor(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        loss, stats = self.actor_loss(batch)
        self.actor_optim.zero_grad(set_to_none=True)
        loss.backward()
        if self.uses_rl or self.settings.clip_imitation_grad:  # the released DAgger does not clip
            grad_norm = nn.utils.clip_grad_norm_(self._params["actor"], self.settings.grad_clip,
                                                 foreach=True)
            stats["actor_grad_norm"] = grad_norm.item()
        self.actor_optim.step()
        if self.aux_actor is not None:
            stats.update(self._update_aux(batch))
        return stats

    def aux_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The separate auxiliary policy's imitation loss (released: its own update, unclipped)."""
        cached, self._aux_distance = self._aux_distance, None
        if cached is not None and cached[0] is batch["obs"]:  # the actor loss's forward
            distance = cached[1]
        else:
            probs = action_softmax(self.aux_actor(batch["obs"]))
            distance = squared_l2_distance(probs, batch["teacher_probs"])
        return self._over_agents(distance).mean()

    def _update_aux(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        loss = self.aux_loss(batch)
        self.aux_optim.zero_grad(set_to_none=True)
        loss.backward()
        if self.settings.clip_imitation_grad:
            nn.utils.clip_grad_norm_(self._params["aux"], self.settings.grad_clip, foreach=True)
        self.aux_optim.step()
        return {"aux_loss": loss.item()}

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
            **({"aux_actor": self.aux_actor.state_dict(), "aux_optim": self.aux_optim.state_dict()}
               if self.aux_actor is not None else {}),
        }

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        load_fused_adam_state(self.actor_optim, state["actor_optim"])
        load_fused_adam_state(self.critic_optim, state["critic_optim"])
        for scheduler, s in zip(self.schedulers, state["schedulers"]):
            scheduler.load_state_dict(s)
        if self.aux_actor is not None:
            self.aux_actor.load_state_dict(state["aux_actor"])
            load_fused_adam_state(self.aux_optim, state["aux_optim"])


def _adam(params, lr: float) -> torch.optim.Adam:
    """Adam with its fused kernel: one call per step for all of a network's parameters (the
    small networks' steps are otherwise mostly per-tensor overhead); the same update up to float rounding."""
    return torch.optim.Adam(params, lr=lr, fused=True)


def _set_requires_grad(params: list[torch.Tensor], flag: bool) -> None:
    for param in params:
        param.requires_grad_(flag)


def _half_linear_schedule(total_updates: int):
    """Constant for the first half of the updates, then linear to 0 (this project's earlier decay,
    the unused ``lambda1`` of the released ``ddpg_vec.py``)."""
    half = total_updates / 2

    def factor(update: int) -> float:
        if update <= half:
            return 1.0
        return max(0.0, 1.0 - (update - half) / (total_updates - half))

    return factor
