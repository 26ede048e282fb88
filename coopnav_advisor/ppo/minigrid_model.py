"""MiniGrid model of appendix A.8: cell embeddings -> LSTM(128) -> main actor, aux actor, critic.

Each of the 7x7 cells' three integer channels (type, colour, state) is embedded in 8 numbers by
its own table (vocabularies from ``coopnav_advisor.grid.crossing.OBS_VOCAB``, which include the
distinct "lights out" codes), giving 7x7x24 = 1176 features; these feed a single-layer LSTM with a
128-d hidden state, whose output feeds three linear heads (actor, auxiliary actor, critic).

Same interface as ``coopnav_advisor.ppo.models`` (``initial_state``, ``step``, ``unroll``), with
observations (B, 7, 7, 3) per step and (T, B, 7, 7, 3) per rollout. For speed, ``unroll`` embeds
and projects the whole rollout into the LSTM's gates in one matrix product and runs only the
recurrent part step by step; the LSTM arithmetic is ``nn.LSTMCell``'s.
"""

from __future__ import annotations

import torch
from torch import nn

from coopnav_advisor.grid.crossing import OBS_VOCAB, VIEW

__all__ = ["MiniGridActorCritic"]


class MiniGridActorCritic(nn.Module):
    """Embedding(type/colour/state, 8 each) -> flatten 7x7x24 -> LSTM(128) -> actor, aux actor, critic."""

    def __init__(self, num_actions: int, hidden: int = 128, embed_dim: int = 8, view: int = VIEW) -> None:
        super().__init__()
        self.num_actions = num_actions
        self.hidden = hidden
        # three tables stored as one (rows offset per channel): lookups are one gather
        self.embed = nn.Embedding(sum(OBS_VOCAB), embed_dim)
        self.register_buffer("offsets", torch.tensor([0, OBS_VOCAB[0], OBS_VOCAB[0] + OBS_VOCAB[1]]), persistent=False)
        in_features = view * view * 3 * embed_dim
        self.input_gates = nn.Linear(in_features, 4 * hidden)  # LSTM W_ih, b_ih (+ b_hh folded in)
        self.hidden_gates = nn.Linear(hidden, 4 * hidden, bias=False)  # LSTM W_hh
        self.actor = nn.Linear(hidden, num_actions)
        self.aux_actor = nn.Linear(hidden, num_actions)
        self.critic = nn.Linear(hidden, 1)
        k = hidden**-0.5  # nn.LSTM's default initialisation
        for p in (self.input_gates.weight, self.input_gates.bias, self.hidden_gates.weight):
            nn.init.uniform_(p, -k, k)
        for head, gain in ((self.actor, 0.01), (self.aux_actor, 0.01), (self.critic, 1.0)):
            nn.init.orthogonal_(head.weight, gain)
            nn.init.zeros_(head.bias)

    def initial_state(self, batch: int) -> torch.Tensor:
        """(B, 2 * hidden): the LSTM's h and c side by side."""
        return torch.zeros(batch, 2 * self.hidden)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., 7, 7, 3) int -> the LSTM's input gates (..., 4 * hidden)."""
        x = self.embed(obs + self.offsets)  # (..., 7, 7, 3, E)
        return self.input_gates(x.flatten(-4))

    def _cell(self, gates_x: torch.Tensor, state: torch.Tensor, starts: torch.Tensor) -> torch.Tensor:
        keep = (~starts).unsqueeze(-1).to(state.dtype)
        h, c = (state * keep).split(self.hidden, dim=-1)
        i, f, g, o = (gates_x + self.hidden_gates(h)).chunk(4, dim=-1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        return torch.cat([h, c], dim=-1)

    def heads(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.actor(h), self.aux_actor(h), self.critic(h).squeeze(-1)

    def step(self, obs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor):
        state = self._cell(self.encode(obs), state, starts)
        return (*self.heads(state[:, : self.hidden]), state)

    def unroll(self, obs: torch.Tensor, starts: torch.Tensor, state: torch.Tensor):
        gates_x = self.encode(obs)  # (T, B, 4H), one matrix product for the whole rollout
        hs = []
        for t in range(obs.shape[0]):
            state = self._cell(gates_x[t], state, starts[t])
            hs.append(state[:, : self.hidden])
        return self.heads(torch.stack(hs))
