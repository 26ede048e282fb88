"""MiniGrid model of appendix A.8: cell embeddings -> LSTM(128) -> main actor, aux actor, critic.

Each of the 7x7 cells' three integer channels (type, colour, state) is embedded in 8 numbers by
its own table (vocabularies from ``coopnav_advisor.grid.crossing.OBS_VOCAB``, which include the
distinct "lights out" codes), giving 7x7x24 = 1176 features; these feed a single-layer
``nn.LSTM`` with a 128-d hidden state, whose output feeds three linear heads (actor, auxiliary
actor, critic).

Same interface as ``coopnav_advisor.ppo.models`` (``initial_state``, ``step``, ``unroll``), with
observations (B, 7, 7, 3) per step and (T, B, 7, 7, 3) per rollout. For speed, ``unroll`` cuts
each env's rollout into its episode segments (the state is reset at every episode start) and runs
them all through ``nn.LSTM`` as one packed batch, so that the time loop runs in C++ rather than
in Python; the result is identical to stepping the cell with resets.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn.utils.rnn import PackedSequence

from coopnav_advisor.grid.crossing import OBS_VOCAB, VIEW
from coopnav_advisor.ppo.models import add_policy_heads

__all__ = ["MiniGridActorCritic"]


class MiniGridActorCritic(nn.Module):
    """Embedding(type/colour/state, 8 each) -> flatten 7x7x24 -> LSTM(128) -> actor, aux actor, critic."""

    def __init__(self, num_actions: int, hidden: int = 128, embed_dim: int = 8, view: int = VIEW) -> None:
        super().__init__()
        self.num_actions = num_actions
        self.hidden = hidden
        # the three tables stored as one, rows offset per channel: the lookup is one gather
        self.embed = nn.Embedding(sum(OBS_VOCAB), embed_dim)
        self.register_buffer("offsets", torch.tensor([0, OBS_VOCAB[0], OBS_VOCAB[0] + OBS_VOCAB[1]]),
                             persistent=False)
        self.lstm = nn.LSTM(view * view * 3 * embed_dim, hidden)
        add_policy_heads(self, hidden, num_actions)

    def initial_state(self, batch: int) -> torch.Tensor:
        """(B, 2 * hidden): the LSTM's h and c side by side."""
        return torch.zeros(batch, 2 * self.hidden)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., 7, 7, 3) int -> (..., 1176) concatenated cell embeddings."""
        return self.embed(obs + self.offsets).flatten(-4)

    def heads(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.actor(h), self.aux_actor(h), self.critic(h).squeeze(-1)

    def step(self, obs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor):
        keep = (~starts).unsqueeze(-1).to(state.dtype)
        h, c = (state * keep).split(self.hidden, dim=-1)
        out, (h, c) = self.lstm(self.encode(obs)[None], (h[None].contiguous(), c[None].contiguous()))
        return (*self.heads(out[0]), torch.cat([h[0], c[0]], dim=-1))

    def unroll(self, obs: torch.Tensor, starts: torch.Tensor, state: torch.Tensor):
        T, B = obs.shape[:2]
        # episode segments, env by env: (env, first step, length); a segment that starts at t = 0
        # without an episode start continues from ``state``, every other one starts from zeros
        st = starts.numpy().T.copy()  # (B, T)
        first = ~st[:, 0]
        st[:, 0] = True
        seg_env, seg_t0 = np.nonzero(st)
        seg_end = np.append(seg_t0[1:], T)
        seg_end[np.append(seg_env[1:] != seg_env[:-1], True)] = T
        lengths = seg_end - seg_t0
        order = np.argsort(-lengths, kind="stable")  # a PackedSequence wants longest first
        seg_env, seg_t0, lengths = seg_env[order], seg_t0[order], lengths[order]
        # packed layout: time-major, at each time the segments still running (a prefix)
        step, seg = np.nonzero(np.arange(lengths[0])[:, None] < lengths[None, :])
        rows = torch.from_numpy((seg_t0[seg] + step) * B + seg_env[seg])
        batch_sizes = torch.from_numpy(np.bincount(step))
        continued = torch.from_numpy(first[seg_env] & (seg_t0 == 0)).unsqueeze(-1).to(state.dtype)
        h0, c0 = (state[torch.from_numpy(seg_env)] * continued).split(self.hidden, dim=-1)
        out, _ = self.lstm(PackedSequence(self.encode(obs.reshape(T * B, *obs.shape[2:])[rows]), batch_sizes), (h0[None].contiguous(), c0[None].contiguous()))
        h = out.data.new_zeros(T * B, self.hidden).index_put((rows,), out.data)
        return self.heads(h.view(T, B, self.hidden))
