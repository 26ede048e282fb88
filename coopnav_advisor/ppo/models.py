"""Actor-critic models of appendix A.8, each with a main actor, an auxiliary actor and a critic.

Both models share one interface so that the PPO loop does not care which task it trains:

- ``initial_state(batch)`` -> recurrent state before the first step (a tensor, possibly empty;
  the first step is an episode start, so the recurrent models replace it by their start state);
- ``step(obs, state, starts)`` -> ``(logits, aux_logits, value, state)`` for one time step,
  ``obs`` (B,) int64, ``starts`` (B,) bool marks the first step of an episode (state reset);
- ``unroll(obs, starts, state, return_state=False)`` -> ``(logits, aux_logits, value)`` of shapes
  (T, B, A) and (T, B) for a rollout ``obs`` (T, B) started from ``state``; with ``return_state``
  also the state after the last step (detached), for a batch that continues the same streams.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from coopnav_advisor.ppo.recurrence import lstm_cell, masked_lstm, reset_state

__all__ = ["OneHotLinearActorCritic", "DesignLinearActorCritic", "LSTMActorCritic", "build_model", "START_STATES",
           "LIGHTHOUSE_FEATURES"]


HEAD_INITS = ("orthogonal", "small")
LIGHTHOUSE_FEATURES = ("design", "one_hot")
START_STATES = ("learned", "zeros")


def add_start_state(model: nn.Module, hidden: int, start_state: str = "learned") -> None:
    """The state an episode starts from: ``"learned"``, a parameter ``start_state`` of ``hidden``
    numbers, drawn from N(0, 0.1^2) and used for both h and c (the released code's models:
    AllenAct's ``RNNStateEncoder(trainable_masked_hidden_state=True)``); ``"zeros"``: no
    parameter, every episode starts from zeros (``model.start_state`` is None).

    Created after every other parameter, so that ``"zeros"`` draws the same initial weights as
    before this option existed.
    """
    if start_state not in START_STATES:
        raise ValueError(f"start_state must be one of {', '.join(START_STATES)}, got {start_state!r}")
    if start_state == "learned":
        model.start_state = nn.Parameter(0.1 * torch.randn(hidden))
    else:
        model.start_state = None


def add_policy_heads(model: nn.Module, hidden: int, num_actions: int, head_init: str = "orthogonal") -> None:
    """The recurrent models' three linear heads on the LSTM output: ``actor``, ADVISOR's
    ``aux_actor`` and ``critic``, zero biases.

    ``head_init="orthogonal"`` (the released code): the three heads are the rows of one
    (2A + 1, hidden) matrix initialised orthogonally with gain 1 (AllenAct's
    ``LinearAdvisorActorCritic``, main and auxiliary actors initialised independently).
    ``"small"``: each head orthogonal on its own, actor gains 0.01 (a common PPO choice).
    """
    if head_init not in HEAD_INITS:
        raise ValueError(f"head_init must be one of {', '.join(HEAD_INITS)}, got {head_init!r}")
    model.actor = nn.Linear(hidden, num_actions)
    model.aux_actor = nn.Linear(hidden, num_actions)
    model.critic = nn.Linear(hidden, 1)
    heads = (model.actor, model.aux_actor, model.critic)
    if head_init == "orthogonal":
        joint = torch.empty(2 * num_actions + 1, hidden)
        nn.init.orthogonal_(joint)
        with torch.no_grad():
            for head, rows in zip(heads, joint.split([num_actions, num_actions, 1])):
                head.weight.copy_(rows)
    else:
        for head, gain in zip(heads, (0.01, 0.01, 1.0)):
            nn.init.orthogonal_(head.weight, gain)
    for head in heads:
        nn.init.zeros_(head.bias)


def init_lstm(weight_ih: torch.Tensor, weight_hh: torch.Tensor, *biases: torch.Tensor) -> None:
    """AllenAct's recurrent initialisation (LSTM or GRU): orthogonal weight matrices, zero biases."""
    with torch.no_grad():
        nn.init.orthogonal_(weight_ih)
        nn.init.orthogonal_(weight_hh)
        for bias in biases:
            bias.zero_()


class OneHotLinearActorCritic(nn.Module):
    """2D-Lighthouse model: main actor, auxiliary actor and critic, each linear in the one-hot obs.

    The observation is the one-hot vector of ``obs_size`` features; ``Linear(onehot(k))`` is
    column ``k`` of the weight plus the bias, so each head is stored as an (obs_size, out) table
    plus a bias and applied by indexing. This is exactly the paper's linear model, without
    materialising 6400-wide one-hot vectors.
    """

    def __init__(self, obs_size: int, num_actions: int) -> None:
        super().__init__()
        self.num_actions = num_actions
        self.actor = nn.Embedding(obs_size, num_actions)
        self.aux_actor = nn.Embedding(obs_size, num_actions)
        self.critic = nn.Embedding(obs_size, 1)
        self.actor_bias = nn.Parameter(torch.zeros(num_actions))
        self.aux_bias = nn.Parameter(torch.zeros(num_actions))
        self.critic_bias = nn.Parameter(torch.zeros(1))
        for table in (self.actor, self.aux_actor, self.critic):
            nn.init.zeros_(table.weight)

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, 0)

    def heads(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return (
            self.actor(obs) + self.actor_bias,
            self.aux_actor(obs) + self.aux_bias,
            (self.critic(obs) + self.critic_bias).squeeze(-1),
        )

    def step(self, obs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor):
        return (*self.heads(obs), state)

    def unroll(self, obs: torch.Tensor, starts: torch.Tensor, state: torch.Tensor, return_state: bool = False):
        return (*self.heads(obs), state) if return_state else self.heads(obs)


class DesignLinearActorCritic(nn.Module):
    """2D-Lighthouse model of the released code: main actor, auxiliary actor and critic are the rows
    of one linear layer on the factorial design features of the observation
    (``grid.lighthouse.design_features``), initialised orthogonally with zero bias
    (``LinearAdvisorActorCritic``). A tuple activates at most 13 of the 6400 features, so the layer
    is applied as a sum of the active rows of its (features, 2A + 1) weight table."""

    def __init__(self, num_actions: int) -> None:
        super().__init__()
        from coopnav_advisor.grid.lighthouse import OBS_SIZE, design_features

        self.num_actions = num_actions
        self.padding = OBS_SIZE
        self.register_buffer("features", torch.from_numpy(design_features()), persistent=False)
        weight = torch.empty(2 * num_actions + 1, OBS_SIZE)
        nn.init.orthogonal_(weight)
        # one extra zero row stands for "no feature" in the padded feature lists (never updated)
        self.weight = nn.Parameter(torch.cat([weight.t(), torch.zeros(1, 2 * num_actions + 1)]))
        self.bias = nn.Parameter(torch.zeros(2 * num_actions + 1))

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, 0)

    def heads(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        feats = self.features[obs.reshape(-1)]
        out = F.embedding_bag(feats, self.weight, mode="sum", padding_idx=self.padding) + self.bias
        out = out.reshape(*obs.shape, -1)
        A = self.num_actions
        return out[..., :A], out[..., A:2 * A], out[..., 2 * A]

    def step(self, obs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor):
        return (*self.heads(obs), state)

    def unroll(self, obs: torch.Tensor, starts: torch.Tensor, state: torch.Tensor, return_state: bool = False):
        return (*self.heads(obs), state) if return_state else self.heads(obs)


class LSTMActorCritic(nn.Module):
    """PoisonedDoors model: Embedding(4, 128) -> LSTM(128) -> main actor, aux actor, critic (linear).

    Every episode starts from the learned ``start_state`` (or zeros; ``add_start_state``).

    ``nn.LSTMCell`` holds the parameters; the recurrence runs in ``coopnav_advisor.ppo.recurrence``
    (the same as the MiniGrid model's).
    """

    def __init__(self, obs_size: int, num_actions: int, hidden: int = 128, head_init: str = "orthogonal",
                 start_state: str = "learned") -> None:
        super().__init__()
        self.num_actions = num_actions
        self.hidden = hidden
        self.embed = nn.Embedding(obs_size, hidden)
        self.cell = nn.LSTMCell(hidden, hidden)
        if head_init == "orthogonal":
            init_lstm(self.cell.weight_ih, self.cell.weight_hh, self.cell.bias_ih, self.cell.bias_hh)
        add_policy_heads(self, hidden, num_actions, head_init)
        add_start_state(self, hidden, start_state)

    def initial_state(self, batch: int) -> torch.Tensor:
        """(B, 2 * hidden): the LSTM's h and c side by side."""
        return torch.zeros(batch, 2 * self.hidden)

    def _gate_inputs(self, obs: torch.Tensor) -> torch.Tensor:
        cell = self.cell
        return nn.functional.linear(self.embed(obs), cell.weight_ih, cell.bias_ih + cell.bias_hh)

    def step(self, obs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor):
        h, c = reset_state(state, starts, self.start_state).split(self.hidden, dim=-1)
        h, c = lstm_cell(self._gate_inputs(obs), h, c, self.cell.weight_hh)
        return self.actor(h), self.aux_actor(h), self.critic(h).squeeze(-1), torch.cat([h, c], dim=-1)

    def unroll(self, obs: torch.Tensor, starts: torch.Tensor, state: torch.Tensor, return_state: bool = False):
        h0, c0 = state.split(self.hidden, dim=-1)
        h, c = masked_lstm(self._gate_inputs(obs), h0, c0, (~starts).float().unsqueeze(-1), self.cell.weight_hh,
                           return_cell=True, start=self.start_state)
        out = self.actor(h), self.aux_actor(h), self.critic(h).squeeze(-1)
        return (*out, torch.cat([h[-1].detach(), c], dim=-1)) if return_state else out


def build_model(task: str, obs_size: int, num_actions: int, head_init: str = "orthogonal",
                start_state: str = "learned", lighthouse_features: str = "design") -> nn.Module:
    """The appendix A.8 model of ``task`` ('lighthouse', 'poisoned_doors' or a MiniGrid crossing task).

    Recurrent models: ``head_init`` "orthogonal" as the released code, or "small" (see
    ``add_policy_heads``); ``start_state`` "learned" as the released code, or "zeros" (see
    ``add_start_state``). Lighthouse: linear on the released factorial design
    (``lighthouse_features="design"``, ``DesignLinearActorCritic``) or on the one-hot tuple
    (``"one_hot"``, ``OneHotLinearActorCritic``, zero-initialised).
    """
    from coopnav_advisor.grid import CROSSING_TASKS

    if task in CROSSING_TASKS:
        from coopnav_advisor.ppo.minigrid_model import MiniGridActorCritic

        return MiniGridActorCritic(num_actions, head_init=head_init, start_state=start_state)
    if task == "lighthouse":
        if lighthouse_features not in LIGHTHOUSE_FEATURES:
            raise ValueError(f"lighthouse_features must be one of {', '.join(LIGHTHOUSE_FEATURES)}, "
                             f"got {lighthouse_features!r}")
        if lighthouse_features == "design":
            return DesignLinearActorCritic(num_actions)
        return OneHotLinearActorCritic(obs_size, num_actions)
    if task == "poisoned_doors":
        return LSTMActorCritic(obs_size, num_actions, head_init=head_init, start_state=start_state)
    raise ValueError(f"unknown task {task!r}; allowed: lighthouse, poisoned_doors, {', '.join(CROSSING_TASKS)}")
