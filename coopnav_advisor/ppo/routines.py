"""The paper's training routines (appendix A.7, Table A.2) as schedules over one loss composition.

A routine says, at each point of training (``progress`` in [0, 1)), which loss to use and with
which probability the teacher's action is executed instead of the student's (teacher forcing):

=====================  ==========================================  ==========================
method                 loss                                        teacher forcing
=====================  ==========================================  ==========================
ppo                    rl                                          0
bc                     il (student acts: on-policy BC)             0
bc_tf1                 il                                          1
dagger                 il                                          1 -> 0 linearly over the
                                                                   first ``stage_split``, then 0
bc_ppo                 static: mix(il, rl, static_weight)          0
bc_then_ppo            il, then rl after ``stage_split``           0
dagger_then_ppo        il (DAgger), then rl after ``stage_split``  1 -> 0 over stage 1, then 0
advisor                advisor                                     0
dagger_then_advisor    il (DAgger), then advisor                   1 -> 0 over stage 1, then 0
=====================  ==========================================  ==========================

Per-sample losses (``compose_policy_loss``), all from ``coopnav_advisor.losses``:

- ``il``  = CE(main, teacher action);
- ``rl``  = PPO clipped surrogate - ent_coef * entropy(main);
- ``static`` = mix_losses(il, rl, static_weight) (with Adam this is the paper's plain sum
  il + rl up to a constant factor);
- ``advisor``: w = advisor_weight(CE(aux, teacher), alpha); main = mix_losses(il, rl, w).

The auxiliary head is trained with pure imitation, CE(aux, teacher), in every ``advisor`` stage
and in the DAgger stage of ``dagger_then_advisor`` (so that it is ready when ADVISOR starts).
The critic is trained (value loss) whenever the stage has an RL term.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from coopnav_advisor.losses import advisor_weight, cross_entropy, mix_losses

__all__ = ["METHODS", "LOSS_KINDS", "Stage", "stage_at", "compose_policy_loss", "ppo_surrogate"]

METHODS = (
    "ppo",
    "bc",
    "dagger",
    "bc_tf1",
    "bc_ppo",
    "bc_then_ppo",
    "dagger_then_ppo",
    "advisor",
    "dagger_then_advisor",
)
LOSS_KINDS = ("rl", "il", "static", "advisor")


@dataclass(frozen=True)
class Stage:
    """What a routine does at one point of training."""

    loss: str  # one of LOSS_KINDS
    teacher_forcing: float  # probability of executing the teacher's action
    train_aux: bool  # whether the auxiliary head gets its imitation loss
    uses_rl: bool  # whether the critic is trained


def check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    return method


def stage_at(method: str, progress: float, stage_split: float = 0.5) -> Stage:
    """The stage of ``method`` at ``progress`` (fraction of training done, in [0, 1])."""
    check_method(method)
    if not 0.0 < stage_split < 1.0:
        raise ValueError(f"stage_split must be in (0, 1), got {stage_split}")
    first = progress < stage_split
    decay = max(0.0, 1.0 - progress / stage_split)  # DAgger's teacher forcing
    if method == "ppo":
        return Stage("rl", 0.0, False, True)
    if method == "bc":
        return Stage("il", 0.0, False, False)
    if method == "bc_tf1":
        return Stage("il", 1.0, False, False)
    if method == "dagger":
        return Stage("il", decay, False, False)
    if method == "bc_ppo":
        return Stage("static", 0.0, False, True)
    if method == "bc_then_ppo":
        return Stage("il", 0.0, False, False) if first else Stage("rl", 0.0, False, True)
    if method == "dagger_then_ppo":
        return Stage("il", decay, False, False) if first else Stage("rl", 0.0, False, True)
    if method == "advisor":
        return Stage("advisor", 0.0, True, True)
    # dagger_then_advisor
    return Stage("il", decay, True, False) if first else Stage("advisor", 0.0, True, True)


def ppo_surrogate(
    logits: torch.Tensor, actions: torch.Tensor, old_log_probs: torch.Tensor, advantages: torch.Tensor, clip: float
) -> torch.Tensor:
    """Per-sample PPO clipped surrogate loss ``-min(r A, clip(r, 1 - eps, 1 + eps) A)``."""
    log_probs = torch.log_softmax(logits, dim=-1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    ratio = torch.exp(log_probs - old_log_probs)
    return -torch.min(ratio * advantages, ratio.clamp(1.0 - clip, 1.0 + clip) * advantages)


def entropy(logits: torch.Tensor) -> torch.Tensor:
    """Per-sample entropy of the categorical policy given by ``logits``."""
    log_p = torch.log_softmax(logits, dim=-1)
    return -(log_p.exp() * log_p).sum(-1)


def compose_policy_loss(
    kind: str,
    logits: torch.Tensor,
    aux_logits: torch.Tensor,
    teacher_actions: torch.Tensor,
    actions: torch.Tensor,
    old_log_probs: torch.Tensor,
    advantages: torch.Tensor,
    *,
    clip: float,
    ent_coef: float,
    alpha: float,
    static_weight: float = 0.5,
    train_aux: bool = False,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Scalar actor loss (main head + auxiliary head) of one minibatch, and per-sample parts.

    Returns ``(loss, parts)`` with ``parts`` holding the per-sample ``main``, ``aux``, ``il``,
    ``weight`` (imitation weight per sample) and ``entropy`` tensors, for logging and tests.
    """
    if kind not in LOSS_KINDS:
        raise ValueError(f"unknown loss kind {kind!r}; allowed: {', '.join(LOSS_KINDS)}")
    il = cross_entropy(logits, teacher_actions)
    ent = entropy(logits)
    aux = cross_entropy(aux_logits, teacher_actions)
    if kind == "il":
        main, weight = il, torch.ones_like(il)
    else:
        rl = ppo_surrogate(logits, actions, old_log_probs, advantages, clip) - ent_coef * ent
        if kind == "rl":
            main, weight = rl, torch.zeros_like(rl)
        elif kind == "static":
            main, weight = mix_losses(il, rl, static_weight), torch.full_like(il, static_weight)
        else:  # advisor
            weight = advisor_weight(aux, alpha)
            main = mix_losses(il, rl, weight)
    loss = main.mean() + (aux.mean() if train_aux else 0.0)
    return loss, {"main": main, "aux": aux, "il": il, "weight": weight, "entropy": ent}
