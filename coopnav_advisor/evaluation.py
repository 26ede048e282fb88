"""Evaluation of a CoopNav policy on a fixed, seeded set of episodes, all run at once.

The protocol of the paper's reference numbers: original physics (``physics="mpe"``), 25-step
episodes, returns in the paper's units (``reward="paper"``: the shared reward summed over steps
and agents), stochastic Gumbel-softmax actions unless ``stochastic=False``.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from coopnav_advisor.actors import gumbel_softmax_sample
from coopnav_advisor.envs.core import BatchedCoopNav

Policy = nn.Module | Callable[[torch.Tensor], torch.Tensor]


@torch.inference_mode()
def evaluate(
    policy: Policy,
    visibility: float = math.inf,
    episodes: int = 200,
    seed: int = 12345,
    stochastic: bool = True,
    *,
    N: int = 3,
    max_cycles: int = 25,
    physics: str = "mpe",
    visibility_flags: bool = False,
    local_ratio: float = 0.5,
) -> dict[str, float]:
    """Run ``episodes`` episodes of ``policy`` (obs -> logits) and summarise them.

    The same ``seed`` gives the same initial states and the same action noise every time, so two
    policies evaluated with one seed face the same episodes. Returns ``return_mean`` and
    ``return_std`` (paper units), ``mpe2_return`` (mpe2's per-agent reward with ``local_ratio``,
    summed over steps, averaged over agents), ``collisions`` (agent pairs touching, summed over
    steps, per episode), ``covered`` (landmarks covered at the last step) and ``episodes``.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env = BatchedCoopNav(num_envs=episodes, N=N, visibility=visibility, physics=physics,
                         reward="paper", max_cycles=max_cycles,
                         visibility_flags=visibility_flags, seed=seed)
    generator = torch.Generator().manual_seed(seed)
    was_training = getattr(policy, "training", False)
    if isinstance(policy, nn.Module):
        policy.eval()
    obs, _ = env.reset(seed=seed)
    returns = np.zeros(episodes)
    mpe2_returns = np.zeros(episodes)
    collisions = np.zeros(episodes)
    done = np.zeros(episodes, dtype=bool)
    info = {}
    while not done[0]:
        logits = policy(torch.from_numpy(obs))
        if stochastic:
            actions = gumbel_softmax_sample(logits, generator=generator)
        else:
            actions = F.softmax(logits, dim=-1)
        obs, _, rewards, done, info = env.step(actions.numpy())
        returns += rewards.sum(axis=1)
        per_agent = (1 - local_ratio) * -info["landmark_distance"][:, None] - local_ratio * info["collisions"]
        mpe2_returns += per_agent.mean(axis=1)
        collisions += info["collisions"].sum(axis=1) / 2
    if isinstance(policy, nn.Module) and was_training:
        policy.train()
    return {
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "mpe2_return": float(mpe2_returns.mean()),
        "collisions": float(collisions.mean()),
        "covered": float(info["covered"].mean()),
        "episodes": episodes,
    }
