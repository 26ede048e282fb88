"""Centralized critics ``critic(obs (B, N, O), actions (B, N, A)) -> (B, 1)``: plain networks."""

from __future__ import annotations

import torch
import torch.nn as nn

from . import compiled  # the compiled PIC critic; beside coopnav_advisor.kernels, critics import nothing of the project
from .graph_ops import graph_conv, max_over_agents

__all__ = ["MLPCritic", "PICCritic", "ReleasedPICCritic", "make_critic"]
CRITICS = ("pic", "mlp", "pic_released")


class MLPCritic(nn.Module):
    """MADDPG's centralized critic: one MLP over every agent's observation and action, concatenated.

    Its input order is the agents' order, so it is not invariant to permuting agents.
    """

    def __init__(self, num_agents: int, obs_dim: int, action_dim: int, hidden: int = 128) -> None:
        super().__init__()
        self.num_agents = num_agents
        self.net = nn.Sequential(
            nn.Linear(num_agents * (obs_dim + action_dim), hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, 1),
        )

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, actions], dim=-1)
        return self.net(x.flatten(start_dim=-2))


class GraphConv(nn.Module):
    """One graph convolution on the fully connected agent graph.

    ``h_i' = relu(W_self h_i + W_pool mean_j h_j + b)``: every agent is updated by the same
    weights from itself and the mean over agents, so permuting agents permutes the outputs. (The
    mean over the others, ``(sum - h_i) / (n - 1)``, is the same family of functions with
    re-mixed weights; pooling first lets ``W_pool`` act on one row per sample, not one per agent.)
    """

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.self_linear = nn.Linear(in_dim, out_dim)
        self.pool_linear = nn.Linear(in_dim, out_dim, bias=False)

    def forward(self, h: torch.Tensor, relu: bool = True) -> torch.Tensor:
        """``h`` (..., N, in) -> (..., N, out); ``relu=False`` returns the pre-activation."""
        return graph_conv(h, self.self_linear.weight, self.self_linear.bias, self.pool_linear.weight,
                          relu)


class PICCritic(nn.Module):
    """Permutation-invariant critic (Liu et al., CoRL 2019): graph convolutions over agents,
    pooling over agents, a linear value head.

    Each agent's node holds ``[obs_i, action_i]``; two graph convolutions of ``hidden`` units on
    the fully connected graph, then max (or mean) pooling make the value the same for every
    ordering of the agents. With max pooling on float32 inputs it runs compiled
    (:mod:`coopnav_advisor.critics.compiled`), elsewhere as the Python below.
    """

    def __init__(self, num_agents: int, obs_dim: int, action_dim: int, hidden: int = 128,
                 pool: str = "max") -> None:
        super().__init__()
        if pool not in ("max", "mean"):
            raise ValueError(f"pool must be 'max' or 'mean', got {pool!r}")
        if num_agents < 2:
            raise ValueError(f"num_agents must be >= 2 for a graph critic, got {num_agents}")
        self.num_agents = num_agents
        self.pool = pool
        self.gc1 = GraphConv(obs_dim + action_dim, hidden)
        self.gc2 = GraphConv(hidden, hidden)
        self.value = nn.Linear(hidden, 1)
        self.value.weight.data.mul_(0.1)
        self.value.bias.data.mul_(0.1)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, actions], dim=-1)
        if self.pool == "max" and compiled.usable(x):
            return compiled.compiled_pic_forward(self, x)  # the same function, in one pass per layer
        h = self.gc1(x)
        if self.pool == "max":
            # max_i relu(z_i) = relu(max_i z_i): one ReLU per sample instead of one per agent
            pooled = torch.relu(max_over_agents(self.gc2(h, relu=False)))
        else:
            pooled = self.gc2(h).mean(dim=-2)
        return self.value(pooled)


class ReleasedGraphConv(nn.Module):
    """The graph convolution of the paper's released PIC critic, in its own form.

    ``h' = (relu(A W_n h + b_n) + relu(W_o h + b_o)) / n`` with ``A = (1 - I) / n``: one linear map
    whose outputs are averaged over the *other* agents (bias included), one applied to the agent
    itself, each through its own ReLU, the sum divided by the number of agents.
    """

    def __init__(self, in_dim: int, out_dim: int, num_agents: int) -> None:
        super().__init__()
        self.num_agents = num_agents
        self.neighbours = nn.Linear(in_dim, out_dim)
        self.own = nn.Linear(in_dim, out_dim)
        adjacency = (torch.ones(num_agents, num_agents) - torch.eye(num_agents)) / num_agents
        self.register_buffer("adjacency", adjacency)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        neighbours = torch.relu(torch.matmul(self.adjacency, self.neighbours(h)))
        return (neighbours + torch.relu(self.own(h))) / self.num_agents


class ReleasedPICCritic(PICCritic):
    """The paper's released PIC critic: two :class:`ReleasedGraphConv` layers, pooling over
    agents, a linear value head (``critic="pic_released"``)."""

    def __init__(self, num_agents: int, obs_dim: int, action_dim: int, hidden: int = 128,
                 pool: str = "max") -> None:
        super().__init__(num_agents, obs_dim, action_dim, hidden, pool)
        self.gc1 = ReleasedGraphConv(obs_dim + action_dim, hidden, num_agents)
        self.gc2 = ReleasedGraphConv(hidden, hidden, num_agents)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        h = self.gc2(self.gc1(torch.cat([obs, actions], dim=-1)))
        pooled = max_over_agents(h) if self.pool == "max" else h.mean(dim=-2)
        return self.value(pooled)


def make_critic(kind: str, num_agents: int, obs_dim: int, action_dim: int, hidden: int = 128,
                pool: str = "max") -> nn.Module:
    """``kind`` one of :data:`CRITICS`; the one place a critic is chosen by name."""
    if kind == "pic":
        return PICCritic(num_agents, obs_dim, action_dim, hidden, pool)
    if kind == "pic_released":
        return ReleasedPICCritic(num_agents, obs_dim, action_dim, hidden, pool)
    if kind == "mlp":
        return MLPCritic(num_agents, obs_dim, action_dim, hidden)
    raise ValueError(f"critic must be one of {CRITICS}, got {kind!r}")
