"""MiniGrid model of appendix A.8: cell embeddings -> LSTM(128) -> main actor, aux actor, critic.

Each of the 7x7 cells' three integer channels (type, colour, state) is embedded in 8 numbers by
its own table (vocabularies from ``coopnav_advisor.grid.crossing.OBS_VOCAB``, which include the
distinct "lights out" codes, used with ``lights_out="distinct"``), giving 7x7x24 = 1176 features; these feed a single-layer
``nn.LSTM`` with a 128-d hidden state, whose output feeds three linear heads (actor, auxiliary
actor, critic). Every episode starts from a learned state (``models.add_start_state``).

Same interface as ``coopnav_advisor.ppo.models`` (``initial_state``, ``step``, ``unroll``), with
observations (B, 7, 7, 3) per step and (T, B, 7, 7, 3) per rollout.

Exact rewrites (the same parameters, ``nn.LSTM``'s, and the same values up to float rounding) make
``unroll`` (the PPO update's forward and backward) about 3x faster on CPU than ``nn.LSTM`` over a
PackedSequence, and acting faster than the dense input layer:

- The input layer, ``W_ih @ concat(embeddings)``, is a sum over the 49 cells of
  ``W_ih[:, cell] @ embedding(cell's content)``. A crossing observation holds only a handful of
  distinct cell contents (unseen, empty, wall, lava, goal, lights out), so ``input_projection``
  computes one 4H-vector per (cell, distinct content) and sums the ones each observation uses, a
  matrix product about 1176 / (49 x #contents) times smaller than the dense one, then sums the 49
  rows each observation selects (``sum_selected_rows``: compiled, forward and backward, where the
  compiled loops run; a one-hot product otherwise). A small batch, or one with too many distinct
  contents to gain (e.g. random test inputs), uses the dense product.
- Acting (no gradient: rollout steps, evaluation) folds the embeddings into the input layer:
  ``folded_table`` holds, per (cell, channel, value), the 4H-vector that value adds to the gate
  inputs, and an observation's gate inputs are one ``embedding_bag`` sum of the 147 rows its cells
  select: 3x faster than the dense product on a rollout step of 20 envs, 2x on an evaluation
  batch of 200. ``content_table`` folds once more, per (cell, cell content) over the few contents
  seen so far (at most ``MAX_CONTENTS``), so that an observation sums 49 rows; inputs with more
  contents than that use the 147 rows. Both tables are rebuilt when the parameters change (once
  per update). The whole acting step (those 49 rows' sum, the reset to the start state, the LSTM
  cell, the heads) runs as one compiled call where it can (``lstm_act`` in
  ``recurrence_kernels.cpp``): 2.3x faster on a rollout's 20 rows, 1.1-1.3x on an evaluation.
- The recurrence with episode resets runs in ``coopnav_advisor.ppo.recurrence.masked_lstm``, whose
  backward pass is hand-written.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

from coopnav_advisor.grid.crossing import OBS_VOCAB, VIEW
from coopnav_advisor.ppo import kernels
from coopnav_advisor.ppo.models import add_policy_heads, add_start_state, init_lstm
from coopnav_advisor.ppo.recurrence import lstm_cell, masked_lstm, reset_state

__all__ = ["MiniGridActorCritic", "cell_gate_inputs", "cell_codes", "cell_contents", "load_released_weights",
           "MAX_CONTENTS", "sum_selected_rows", "one_hot_rows_sum"]

#: Distinct cell contents ``content_table`` folds (a crossing task shows about six); beyond them
#: acting sums the 147 rows of ``folded_table``.
MAX_CONTENTS = 16
#: Cell contents (type, colour, state) as one code each: there are this many codes.
CODES = OBS_VOCAB[0] * OBS_VOCAB[1] * OBS_VOCAB[2]
_CODE_WEIGHTS = torch.tensor([OBS_VOCAB[1] * OBS_VOCAB[2], OBS_VOCAB[2], 1])


def cell_codes(obs: torch.Tensor) -> torch.Tensor:
    """(..., 7, 7, 3) int observations -> (..., 49) int64: each cell's content as one code."""
    return obs.reshape(*obs.shape[:-3], -1, 3).long() @ _CODE_WEIGHTS  # a product is the fastest way


def cell_contents(codes: torch.Tensor) -> torch.Tensor:
    """(...,) content codes -> (..., 3): the (type, colour, state) each code stands for."""
    return torch.stack([codes // (OBS_VOCAB[1] * OBS_VOCAB[2]), codes // OBS_VOCAB[2] % OBS_VOCAB[1],
                        codes % OBS_VOCAB[2]], -1)


class MiniGridActorCritic(nn.Module):
    """Embedding(type/colour/state, 8 each) -> flatten 7x7x24 -> LSTM(128) -> actor, aux actor, critic."""

    def __init__(self, num_actions: int, hidden: int = 128, embed_dim: int = 8, view: int = VIEW,
                 head_init: str = "orthogonal", start_state: str = "learned") -> None:
        super().__init__()
        self.num_actions = num_actions
        self.hidden = hidden
        # the three tables stored as one, rows offset per channel: the lookup is one gather
        self.embed = nn.Embedding(sum(OBS_VOCAB), embed_dim)
        self.register_buffer("offsets", torch.tensor([0, OBS_VOCAB[0], OBS_VOCAB[0] + OBS_VOCAB[1]]),
                             persistent=False)
        # an observation's (cell, channel) entries as rows of ``folded_table``
        self.register_buffer("folded_offsets", (torch.arange(view * view).repeat_interleave(3) * sum(OBS_VOCAB)
                                                + self.offsets.repeat(view * view)), persistent=False)
        self._folded: tuple | None = None
        # the contents content_table folds, in the order of its rows, and each code's slot (-1: none)
        self._contents = torch.zeros(0, dtype=torch.long)
        self._slot_of = torch.full((CODES,), -1, dtype=torch.long)
        self._content: tuple | None = None
        self.lstm = nn.LSTM(view * view * 3 * embed_dim, hidden)
        if head_init == "orthogonal":
            lstm = self.lstm
            init_lstm(lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0)
        add_policy_heads(self, hidden, num_actions, head_init)
        add_start_state(self, hidden, start_state)

    def initial_state(self, batch: int) -> torch.Tensor:
        """(B, 2 * hidden): the LSTM's h and c side by side."""
        return torch.zeros(batch, 2 * self.hidden)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., 7, 7, 3) int -> (..., 1176) concatenated cell embeddings (the LSTM's input)."""
        return self.embed(obs + self.offsets).flatten(-4)

    def input_projection(self, obs: torch.Tensor) -> torch.Tensor:
        """(N, 7, 7, 3) int -> (N, 4H): ``encode(obs) @ W_ih^T + b_ih + b_hh``, the LSTM's gate inputs."""
        lstm = self.lstm
        if not torch.is_grad_enabled():  # acting (rollouts, evaluation): the folded tables
            N = obs.shape[0]
            table, rows = self.content_table(cell_codes(obs))
            if table is None:  # too many distinct contents
                table, rows = self.folded_table(), obs.reshape(N, -1) + self.folded_offsets
            return F.embedding_bag(rows, table, mode="sum") + (lstm.bias_ih_l0 + lstm.bias_hh_l0)
        self._folded = None  # a forward with gradient comes before every update: act on a fresh table
        return cell_gate_inputs(obs, self.embed, self.offsets, lstm.weight_ih_l0, lstm.bias_ih_l0 + lstm.bias_hh_l0)

    def folded_table(self) -> torch.Tensor:
        """(cells x sum(OBS_VOCAB), 4H): row ``c * V + offsets[k] + v`` is what value v of channel k
        in cell c adds to the gate inputs, ``W_ih[:, (c, k)] @ embed(v)``; an observation's gate
        inputs are the sum of the 147 rows its cells select (``folded_offsets``).

        Built without gradient and kept until the parameters may have changed: until the next
        forward with gradient (every update starts with one; an optimiser step need not bump a
        version counter: the fused Adam does not), or until a parameter is replaced or changed in
        place through autograd's eyes (``load_state_dict``, the default Adam: its version counter
        moves). Writes through ``.data`` are not seen; call ``input_projection`` with gradient, or
        set ``_folded = None``, after such surgery.
        """
        lstm, table = self.lstm, self.embed.weight
        key = tuple((id(p), p.data_ptr(), p._version) for p in (lstm.weight_ih_l0, table))
        if self._folded is None or self._folded[0] != key:
            with torch.no_grad():
                w = lstm.weight_ih_l0.view(lstm.weight_ih_l0.shape[0], -1, 3, table.shape[1])  # (4H, cells, 3, E)
                bounds = [0, *torch.cumsum(torch.tensor(OBS_VOCAB), 0).tolist()]
                parts = [torch.einsum("gce,ve->cvg", w[:, :, k], table[bounds[k]:bounds[k + 1]]) for k in range(3)]
                folded = torch.cat(parts, dim=1).reshape(-1, w.shape[0])  # (cells * V, 4H)
            self._folded = (key, folded)
        return self._folded[1]

    def content_table(self, code: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """(cells x U, 4H) and the rows (N, cells) that observations with cell content codes
        ``code`` (N, cells) select: row ``c * U + u`` is what content u in cell c adds to the gate
        inputs, the sum of its three ``folded_table`` rows. U grows as new contents appear;
        (None, None) once more than ``MAX_CONTENTS`` would be needed. Rebuilt with ``folded_table``.
        """
        if not self._add_contents(code):
            return None, None
        table, cell_rows = self._current_content_table()
        return table, self._slot_of[code] + cell_rows

    def _add_contents(self, code: torch.Tensor) -> bool:
        """Give every content in ``code`` a slot of ``content_table``; False if that would take
        more than ``MAX_CONTENTS``."""
        slot = self._slot_of[code]
        if (slot < 0).any():
            new = torch.unique(code[slot < 0])
            if len(self._contents) + len(new) > MAX_CONTENTS:
                return False
            self._slot_of[new] = torch.arange(len(self._contents), len(self._contents) + len(new))
            self._contents = torch.cat([self._contents, new])
            self._content = None
        return True

    def _current_content_table(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``content_table``'s table for the contents seen so far, and the index of each cell's
        first row in it (c x U)."""
        folded = self.folded_table()
        cells, U = self.folded_offsets.numel() // 3, len(self._contents)
        if self._content is None or self._content[0] is not folded:
            per_value = folded.view(cells, sum(OBS_VOCAB), -1)
            rows = cell_contents(self._contents) + self.offsets  # (U, 3) rows of per_value
            table = per_value[:, rows[:, 0]] + per_value[:, rows[:, 1]] + per_value[:, rows[:, 2]]
            self._content = (folded, table.reshape(cells * U, -1), torch.arange(cells) * U)
        return self._content[1], self._content[2]

    def heads(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.actor(h), self.aux_actor(h), self.critic(h).squeeze(-1)

    def _run(self, obs: torch.Tensor, starts: torch.Tensor, state: torch.Tensor):
        """Hidden outputs (T, B, H) from ``state``, the state reset to the start state at every
        episode start, and the last step's cell state (B, H)."""
        T, B = obs.shape[:2]
        xw = self.input_projection(obs.reshape(T * B, *obs.shape[2:])).view(T, B, -1)
        keep = (~starts).to(xw.dtype).unsqueeze(-1)
        h0, c0 = state.split(self.hidden, dim=-1)
        return masked_lstm(xw, h0, c0, keep, self.lstm.weight_hh_l0, return_cell=True, start=self.start_state)

    def step(self, obs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor):
        if not torch.is_grad_enabled():
            acted = self._compiled_step(obs, state, starts)
            if acted is not None:
                return acted
        h, c = reset_state(state, starts, self.start_state).split(self.hidden, dim=-1)
        h, c = lstm_cell(self.input_projection(obs), h, c, self.lstm.weight_hh_l0)
        return (*self.heads(h), torch.cat([h, c], dim=-1))

    def _compiled_step(self, obs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor):
        """``step`` without gradient in one compiled call (``recurrence_kernels.cpp``, ``lstm_act``):
        the same equations up to float rounding, about 2.3x faster on a rollout's 20 rows. None
        where it cannot run (no compiled loops, more distinct contents than ``content_table``
        folds, other dtypes or layouts)."""
        compiled = kernels.compiled()
        N = obs.shape[0]
        if (compiled is None or state.dtype != torch.float32 or obs.dtype != torch.int64 or starts.dtype != torch.bool
                or not (state.is_contiguous() and obs.is_contiguous() and starts.is_contiguous())
                or N == 0 or state.shape != (N, 2 * self.hidden) or starts.shape != (N,)):
            return None  # a broadcast state or an empty batch: the Python step
        lstm = self.lstm

        def act() -> list:  # empty where a cell shows a content that has no rows yet
            table, _ = self._current_content_table()
            return compiled.lstm_act(
                obs, self._slot_of, len(self._contents), list(OBS_VOCAB), table, lstm.bias_ih_l0, lstm.bias_hh_l0,
                state, starts, self.start_state, lstm.weight_hh_l0, self.actor.weight, self.actor.bias,
                self.aux_actor.weight, self.aux_actor.bias, self.critic.weight, self.critic.bias)

        acted = act() if len(self._contents) else []
        if not acted:
            if not self._add_contents(cell_codes(obs)):  # more contents than the table folds
                return None
            acted = act()
        return tuple(acted) if acted else None

    def unroll(self, obs: torch.Tensor, starts: torch.Tensor, state: torch.Tensor, return_state: bool = False):
        h, c = self._run(obs, starts, state)
        return (*self.heads(h), torch.cat([h[-1].detach(), c], dim=-1)) if return_state else self.heads(h)


def cell_gate_inputs(obs: torch.Tensor, embed: nn.Embedding, offsets: torch.Tensor, weight: torch.Tensor,
                     bias: torch.Tensor | None) -> torch.Tensor:
    """(N, 7, 7, 3) int -> (N, G): ``flatten(embed(obs + offsets)) @ weight^T + bias``, a linear
    layer (``weight`` (G, 7 x 7 x 3 x E)) on the concatenated cell embeddings, by way of the
    observations' distinct cell contents where that is cheaper (see the module docstring)."""
    N, cells = obs.shape[0], obs.shape[1] * obs.shape[2]
    in_size = weight.shape[1]

    def dense() -> torch.Tensor:
        x = embed(obs + offsets).flatten(-4)
        return x @ weight.t() if bias is None else torch.addmm(bias, x, weight.t())

    if N < 256:  # the fixed cost of finding the contents outweighs the saving
        return dense()
    # each cell's content as one code, then the distinct codes numbered 0..U-1 (no sort needed)
    code = cell_codes(obs)
    present = torch.zeros(CODES, dtype=torch.bool, device=obs.device)
    present[code] = True
    content_codes = present.nonzero().squeeze(-1)
    which = (present.cumsum(0) - 1)[code]  # (N, cells) index into content_codes
    contents = cell_contents(content_codes)
    if contents.shape[0] * cells * 2 > in_size:  # too many contents to gain
        return dense()
    # per_cell[g, c, u] = weight[g, cell c] @ concat(embeddings of content u): one product over the
    # weight's own rows, whose gradient arrives in the weight's layout (no transposed copy of a
    # contiguous weight; GAIL's, a slice of its GRU's input weight, is copied once)
    U = contents.shape[0]
    per_cell = weight.reshape(-1, in_size // cells) @ embed(contents + offsets).flatten(1).t()  # (G x cells, U)
    flat = per_cell.view(-1, cells * U).t()  # (cells x U, G): row c * U + u, content u in cell c
    out = sum_selected_rows(which + torch.arange(cells, device=obs.device) * U, flat)
    return out if bias is None else out + bias


def sum_selected_rows(rows: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """(N, G): row n the sum of the R rows of ``table`` (T, G) that ``rows`` (N, R) selects, with
    ``table``'s gradient. By the compiled loops (``rows_sum`` in ``recurrence_kernels.cpp``) where
    they run: on a crossing's update about 1/U of the arithmetic of the one-hot product
    (``one_hot_rows_sum``, the reference and the fallback), for U distinct cell contents. Where no
    table row is selected from two columns of ``rows`` (a crossing's table: cell c's rows are its
    own), they sum only the cells that differ from their column's most frequent row, onto the sum
    of those rows: about a third of a crossing minibatch's cells."""
    compiled = kernels.compiled()
    if (compiled is None or table.dtype not in (torch.float32, torch.float64) or table.device.type != "cpu"
            or rows.shape[1] == 0):  # no rows to sum: zeros, which the compiled loops do not make
        return one_hot_rows_sum(rows, table)
    return _RowsSum.apply(rows.contiguous(), table, compiled)


def one_hot_rows_sum(rows: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """``sum_selected_rows`` as a product: a matrix of how often each observation selects each row,
    times the table."""
    uses = table.new_zeros(rows.shape[0], table.shape[0])
    uses.scatter_add_(1, rows, torch.ones_like(rows, dtype=table.dtype))
    return uses @ table


class _RowsSum(torch.autograd.Function):
    @staticmethod
    def forward(ctx, rows: torch.Tensor, table: torch.Tensor, compiled) -> torch.Tensor:
        ctx.save_for_backward(rows)
        ctx.compiled, ctx.table_rows = compiled, table.shape[0]
        return compiled.rows_sum(rows, table.contiguous())

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: torch.Tensor):
        (rows,) = ctx.saved_tensors
        return None, ctx.compiled.rows_sum_backward(rows, grad.contiguous(), ctx.table_rows), None


#: The released code's parameter names for our LSTM's (AllenAct's ``RNNStateEncoder``).
RELEASED_LSTM = {k: f"actor_critic.state_encoder.rnn.{k}"
                 for k in ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")}


def load_released_weights(model: MiniGridActorCritic, weights: dict[str, torch.Tensor]) -> MiniGridActorCritic:
    """Copy a released MiniGrid model's parameters into ``model``; returns it.

    ``weights`` is the ``model_state_dict`` of the released code's checkpoint: AllenAct's
    ``MiniGridSimpleConvRNN`` with an LSTM, three embedding tables (object, colour, state; ours
    holds them as one, at ``offsets``), the learned start state, and one linear head whose rows are
    the actor, then ADVISOR's auxiliary actor (``LinearAdvisorActorCritic``; absent in
    ``LinearActorCritic``), then the critic. The two models then compute the same outputs
    (``tests/test_released_advisor_gradients.py``).
    """
    head_w = weights["actor_critic.ac_nonrecurrent_head.linear.weight"]
    head_b = weights["actor_critic.ac_nonrecurrent_head.linear.bias"]
    a = model.num_actions
    if len(head_b) == 2 * a + 1:
        heads = (model.actor, model.aux_actor, model.critic)
    elif len(head_b) == a + 1:
        heads = (model.actor, model.critic)
    else:
        raise ValueError(f"a released head of {len(head_b)} rows fits neither {a + 1} (actor, critic) "
                         f"nor {2 * a + 1} (actor, auxiliary actor, critic) for {a} actions")
    with torch.no_grad():
        for name, offset in zip(("object", "color", "state"), model.offsets.tolist()):
            table = weights[f"{name}_embedding.weight"]
            model.embed.weight[offset:offset + len(table)] = table
        for ours, theirs in RELEASED_LSTM.items():
            getattr(model.lstm, ours).copy_(weights[theirs])
        model.start_state.copy_(weights["actor_critic.state_encoder.init_hidden_state"].view(-1))
        start = 0
        for head in heads:
            rows = head.weight.shape[0]
            head.weight.copy_(head_w[start:start + rows])
            head.bias.copy_(head_b[start:start + rows])
            start += rows
    model._folded = None  # the acting tables hold the old parameters
    return model
