"""The shared loss core: imitation distances, ADVISOR weights and the IL/RL mix.

Every function is pure, works on tensors of any leading shape (batch, agents, time ...) and
returns one value per sample so that the caller decides how to reduce. Both learners use these
functions: MADDPG on CoopNav (``coopnav_advisor.maddpg``) and PPO on the grid tasks
(``coopnav_advisor.ppo``). Nothing here knows about environments or networks.

ADVISOR in one line (paper, Sec. 3.2): with ``d(s)`` the distance between the teacher and an
auxiliary imitation-only policy at state ``s``, the student minimises

    w(s) * imitation(s) + (1 - w(s)) * rl(s),    w(s) = exp(-alpha * d(s)),

so it imitates where imitation is attainable from its own observation and falls back to RL where
the teacher relies on information the student cannot see.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "squared_l2_distance",
    "cross_entropy",
    "advisor_weight",
    "mix_losses",
]


def squared_l2_distance(probs: torch.Tensor, target_probs: torch.Tensor) -> torch.Tensor:
    """Squared L2 distance between two probability vectors over the last dim (CoopNav's choice)."""
    if probs.shape != target_probs.shape:
        raise ValueError(
            f"probs and target_probs must have the same shape, got {tuple(probs.shape)} "
            f"and {tuple(target_probs.shape)}"
        )
    return (probs - target_probs).pow(2).sum(dim=-1)


def cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the policy given by ``logits`` against the teacher (the grid tasks' choice).

    ``target`` is either integer action indices with the shape of ``logits`` minus its last dim,
    or a probability distribution with the same shape as ``logits``.
    """
    log_probs = F.log_softmax(logits, dim=-1)
    if target.dtype in (torch.int64, torch.int32, torch.int16, torch.uint8):
        if target.shape != logits.shape[:-1]:
            raise ValueError(
                f"integer targets must have shape {tuple(logits.shape[:-1])}, got {tuple(target.shape)}"
            )
        return -log_probs.gather(-1, target.long().unsqueeze(-1)).squeeze(-1)
    if target.shape != logits.shape:
        raise ValueError(
            f"distribution targets must have shape {tuple(logits.shape)}, got {tuple(target.shape)}"
        )
    # 0 * log(p) must stay 0 where the teacher puts no mass, even if the policy does not.
    return -(target * log_probs).nan_to_num(nan=0.0, neginf=0.0).sum(dim=-1)


def advisor_weight(distance: torch.Tensor, alpha: float, threshold: float = 0.0) -> torch.Tensor:
    """ADVISOR's per-sample imitation weight ``exp(-alpha * distance)``, detached.

    ``distance`` is how far the auxiliary imitation-only policy is from the teacher. The weight is
    a constant to the optimiser: no gradient may flow from it into the auxiliary policy or the
    student. Weights below ``threshold`` are set to 0 (the paper's on-policy code uses a small
    bound this way; 0 disables it, as in the paper's CoopNav runs).
    """
    if bool((torch.as_tensor(alpha) < 0).any()):  # a number, or one per draw of a population
        raise ValueError(f"alpha must be >= 0, got {alpha}")
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f"threshold must be in [0, 1), got {threshold}")
    weight = torch.exp(-alpha * distance.detach())
    if threshold > 0.0:
        weight = torch.where(weight < threshold, torch.zeros_like(weight), weight)
    return weight


def mix_losses(
    imitation: torch.Tensor, rl: torch.Tensor, weight: torch.Tensor | float
) -> torch.Tensor:
    """Per-sample ``weight * imitation + (1 - weight) * rl``.

    ``weight`` is ADVISOR's per-sample weight, or a number for the static IL+RL mix (0.5 in the
    paper's CoopNav baseline); ``weight = 1`` is pure imitation and ``weight = 0`` pure RL.
    """
    if isinstance(weight, (int, float)):
        if not 0.0 <= weight <= 1.0:
            raise ValueError(f"weight must be in [0, 1], got {weight}")
    return weight * imitation + (1.0 - weight) * rl
