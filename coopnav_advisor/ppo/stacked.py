"""K grid-task models trained side by side: stacked parameters, their optimiser, their clipping.

``StackedModel`` holds the parameters of K models of one architecture (``ppo.models``'s
``LSTMActorCritic`` for PoisonedDoors, ``ppo.minigrid_model.MiniGridActorCritic`` for the
crossings), each stacked along a new leading *draw* dimension, and runs all K with one batched
operation where a single model runs one: per-draw matrix products (``torch.baddbmm``) and the
recurrence of ``ppo.recurrence.masked_lstm`` with its draw dimension. Its ``step`` and
``unroll`` are the single models' with a K after the time dimension: observations (K, B) per
step, (T, K, B) per rollout; outputs (K, B, A) and (T, K, B, A).

Draw k computes exactly what model k alone computes (up to float rounding), and no draw's loss
reaches another draw's parameters: every operation keeps the draws apart.

``StackedAdam`` is ``torch.optim.Adam`` (its single-tensor formula) for every draw at once, with
each draw's own learning rate, and its own step count per parameter: a parameter that a draw's
loss does not reach (the critic in an imitation stage, the auxiliary head in an RL stage) is not
stepped for that draw, as torch skips a parameter without a gradient. ``clip_grad_norm_per_draw``
is ``torch.nn.utils.clip_grad_norm_`` per draw.

Each draw's model and optimiser state convert to and from the single-run formats
(``draw_state_dict``, ``load_draw``; ``StackedAdam.draw_state_dict``, ``load_draw``), so a draw of
a population writes the checkpoints a single run writes, and resumes from them.
"""

from __future__ import annotations

import torch
from torch import nn

from coopnav_advisor.grid.crossing import OBS_VOCAB
from coopnav_advisor.ppo.minigrid_model import CODES, cell_codes, cell_contents
from coopnav_advisor.ppo.recurrence import lstm_cell, masked_lstm, reset_state

__all__ = ["StackedModel", "StackedAdam", "clip_grad_norm_per_draw", "per_draw_linear"]

#: the contents trick of ``MiniGridActorCritic.input_projection`` pays from this many rows per draw (a
#: population finds the contents once for all its draws: it pays earlier than in a single model)
_CONTENTS_TRICK_ROWS = 64


def per_draw_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``x @ weight[k]^T + bias[k]`` for every draw k: ``x`` (..., K, N, in), ``weight`` (K, out, in),
    ``bias`` (K, out) -> (..., K, N, out)."""
    lead = x.shape[:-3]
    K, N = x.shape[-3], x.shape[-2]
    flat = x.movedim(-3, 0).reshape(K, -1, x.shape[-1])  # (K, ... * N, in)
    out = torch.baddbmm(bias.unsqueeze(1), flat, weight.transpose(1, 2))
    return out.reshape(K, *lead, N, -1).movedim(0, -3)


class StackedModel(nn.Module):
    """The parameters of ``models`` stacked along a leading draw dimension; see the module docstring."""

    def __init__(self, models: list[nn.Module]) -> None:
        super().__init__()
        first = models[0]
        kind = type(first).__name__
        if kind not in ("LSTMActorCritic", "MiniGridActorCritic"):
            raise ValueError(f"a population trains the recurrent grid models, not a {kind}")
        if any(type(m) is not type(first) for m in models):
            raise ValueError("every model of a population must have the same architecture")
        self.kind = kind
        self.K = len(models)
        self.hidden, self.num_actions = first.hidden, first.num_actions
        self.names = [name for name, _ in first.named_parameters()]  # the single model's order
        self.stacked = nn.ParameterDict({
            self._key(name): nn.Parameter(torch.stack([dict(m.named_parameters())[name].detach() for m in models]))
            for name in self.names})
        self.learned_start = "start_state" in self.names

    @staticmethod
    def _key(name: str) -> str:
        return name.replace(".", "__")

    def p(self, name: str) -> torch.Tensor:
        """The stacked parameter (K, *shape) of the single models' parameter ``name``."""
        return self.stacked[self._key(name)]

    def named_stacked(self) -> list[tuple[str, nn.Parameter]]:
        """(single-model name, stacked parameter), in the single model's parameter order."""
        return [(name, self.p(name)) for name in self.names]

    # ---- conversion to and from one draw's single model --------------------------------------
    def draw_state_dict(self, k: int) -> dict[str, torch.Tensor]:
        """Draw ``k``'s parameters as the single model's ``state_dict``."""
        return {name: self.p(name)[k].detach().clone() for name in self.names}

    @torch.no_grad()
    def load_draw(self, k: int, state_dict: dict[str, torch.Tensor]) -> None:
        """Set draw ``k``'s parameters from a single model's ``state_dict``."""
        if set(state_dict) != set(self.names):
            raise ValueError(f"a state_dict with {sorted(state_dict)} does not fit parameters {self.names}")
        for name in self.names:
            self.p(name)[k].copy_(state_dict[name])

    # ---- the forward pass -----------------------------------------------------------------------
    @property
    def _weights(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        if self.kind == "LSTMActorCritic":
            return (self.p("cell.weight_ih"), self.p("cell.weight_hh"), self.p("cell.bias_ih"), self.p("cell.bias_hh"))
        return (self.p("lstm.weight_ih_l0"), self.p("lstm.weight_hh_l0"), self.p("lstm.bias_ih_l0"),
                self.p("lstm.bias_hh_l0"))

    @property
    def start(self) -> torch.Tensor | None:
        return self.p("start_state") if self.learned_start else None

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(self.K, batch, 2 * self.hidden)

    def gate_inputs(self, obs: torch.Tensor) -> torch.Tensor:
        """Observations (..., K, N[, 7, 7, 3]) -> the LSTM's gate inputs (..., K, N, 4H), both biases in."""
        weight_ih, _, bias_ih, bias_hh = self._weights
        bias = bias_ih + bias_hh
        embed = self.p("embed.weight")  # (K, V, E)
        K, V = embed.shape[:2]
        draw_offset = (torch.arange(K) * V).view(K, 1)
        if self.kind == "LSTMActorCritic":
            # PoisonedDoors has 4 observations: project each once, then look the rows up
            table = torch.baddbmm(bias.unsqueeze(1), embed, weight_ih.transpose(1, 2))  # (K, V, 4H)
            return table.reshape(K * V, -1)[obs + draw_offset]
        lead = obs.shape[:-5]
        flat = obs.reshape(-1, K, *obs.shape[-4:]).movedim(1, 0).reshape(K, -1, *obs.shape[-3:])  # (K, M, 7, 7, 3)
        offsets = torch.tensor([0, OBS_VOCAB[0], OBS_VOCAB[0] + OBS_VOCAB[1]])
        xw = self._minigrid_projection(flat, offsets, draw_offset, embed, weight_ih, bias)  # (K, M, 4H)
        return xw.reshape(K, *lead, obs.shape[-4], -1).movedim(0, -3)

    def _minigrid_projection(self, obs: torch.Tensor, offsets: torch.Tensor, draw_offset: torch.Tensor,
                             embed: torch.Tensor, weight_ih: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        """``MiniGridActorCritic.input_projection`` for every draw: obs (K, M, 7, 7, 3) -> (K, M, 4H)."""
        K, M = obs.shape[:2]
        cells = obs.shape[2] * obs.shape[3]
        table = embed.reshape(-1, embed.shape[-1])
        dense = M < _CONTENTS_TRICK_ROWS
        if not dense:  # the distinct cell contents across all draws (see MiniGridActorCritic)
            code = cell_codes(obs)  # (K, M, cells)
            present = torch.zeros(CODES, dtype=torch.bool)
            present[code] = True
            content_codes = present.nonzero().squeeze(-1)
            dense = content_codes.shape[0] * cells * 2 > weight_ih.shape[-1]
        if dense:
            x = table[(obs + offsets).view(K, M, -1) + draw_offset.view(K, 1, 1)].reshape(K, M, -1)
            return torch.baddbmm(bias.unsqueeze(1), x, weight_ih.transpose(1, 2))
        which = (present.cumsum(0) - 1)[code]  # (K, M, cells)
        contents = cell_contents(content_codes)
        U = contents.shape[0]
        content_embed = table[(contents + offsets).view(1, U, 3) + draw_offset.view(K, 1, 1)].reshape(K, U, -1)
        w = weight_ih.view(K, -1, cells, weight_ih.shape[-1] // cells).permute(0, 2, 1, 3)  # (K, cells, 4H, 24)
        per_cell = (w @ content_embed.transpose(1, 2).unsqueeze(1)).transpose(2, 3)  # (K, cells, U, 4H)
        uses = bias.new_zeros(K, M, cells * U)
        uses.view(K, M, cells, U).scatter_(3, which.view(K, M, cells, 1), 1.0)
        return torch.baddbmm(bias.unsqueeze(1), uses, per_cell.reshape(K, cells * U, -1))

    def heads(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        # the three heads as one (2A + 1)-row product: one batched matmul over h instead of three
        weight = torch.cat([self.p("actor.weight"), self.p("aux_actor.weight"), self.p("critic.weight")], 1)
        bias = torch.cat([self.p("actor.bias"), self.p("aux_actor.bias"), self.p("critic.bias")], 1)
        logits, aux, value = per_draw_linear(h, weight, bias).split([self.num_actions, self.num_actions, 1], -1)
        return logits, aux, value.squeeze(-1)

    def step(self, obs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor):
        """One step of every draw: obs (K, B, ...), state (K, B, 2H), starts (K, B) -> (logits, aux, value, state)."""
        h, c = reset_state(state, starts, self.start).split(self.hidden, dim=-1)
        h, c = lstm_cell(self.gate_inputs(obs), h, c, self._weights[1])
        return (*self.heads(h), torch.cat([h, c], dim=-1))

    def unroll(self, obs: torch.Tensor, starts: torch.Tensor, state: torch.Tensor):
        """Every draw over a rollout: obs (T, K, B, ...), starts (T, K, B), state (K, B, 2H)."""
        xw = self.gate_inputs(obs)
        keep = (~starts).to(xw.dtype).unsqueeze(-1)
        h0, c0 = state.split(self.hidden, dim=-1)
        h = masked_lstm(xw, h0, c0, keep, self._weights[1], start=self.start)
        return self.heads(h)


def _per_draw(value: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(K,) -> (K, 1, ..., 1), broadcastable against ``like`` (K, ...)."""
    return value.view(-1, *([1] * (like.dim() - 1)))


@torch.no_grad()
def clip_grad_norm_per_draw(params: list[torch.Tensor], max_norm: float) -> torch.Tensor:
    """``torch.nn.utils.clip_grad_norm_`` for each draw's slice of ``params``; returns the (K,) norms."""
    grads = [p.grad for p in params if p.grad is not None]
    norms = torch.stack([g.pow(2).flatten(1).sum(1) for g in grads]).sum(0).sqrt()
    coef = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(_per_draw(coef, g))
    return norms


class StackedAdam:
    """``torch.optim.Adam`` for stacked parameters; see the module docstring."""

    def __init__(self, params: list[tuple[str, nn.Parameter]], lr: torch.Tensor, eps: float = 1e-8,
                 betas: tuple[float, float] = (0.9, 0.999)) -> None:
        self.params = params
        self.lr = lr.to(torch.float64)  # (K,)
        self.eps, self.betas = eps, betas
        K = lr.shape[0]
        self.steps = {name: torch.zeros(K, dtype=torch.float64) for name, _ in params}
        self.exp_avg = {name: torch.zeros_like(p) for name, p in params}
        self.exp_avg_sq = {name: torch.zeros_like(p) for name, p in params}

    def zero_grad(self) -> None:
        for _, p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, active: dict[str, torch.Tensor]) -> None:
        """One Adam step of each draw whose loss reached the parameter: ``active[name]`` (K,) bool."""
        beta1, beta2 = self.betas
        for name, p in self.params:
            on = active[name]
            if p.grad is None or not bool(on.any()):
                continue
            steps = self.steps[name] + on.to(torch.float64)
            # torch's bias corrections, in double precision as its Python floats; 1 where not stepped
            safe = steps.clamp(min=1.0)
            step_size = (self.lr / (1.0 - beta1 ** safe)).to(p.dtype)
            correction2_sqrt = (1.0 - beta2 ** safe).sqrt().to(p.dtype)
            m = self.exp_avg[name].lerp(p.grad, 1.0 - beta1)
            v = self.exp_avg_sq[name].mul(beta2).addcmul_(p.grad, p.grad, value=1.0 - beta2)
            denom = (v.sqrt() / _per_draw(correction2_sqrt, v)).add_(self.eps)
            updated = p - _per_draw(step_size, p) * (m / denom)
            mask = _per_draw(on, p)
            p.copy_(torch.where(mask, updated, p))
            self.exp_avg[name] = torch.where(mask, m, self.exp_avg[name])
            self.exp_avg_sq[name] = torch.where(mask, v, self.exp_avg_sq[name])
            self.steps[name] = steps

    # ---- one draw in torch.optim.Adam's state_dict format -------------------------------------------
    def draw_state_dict(self, k: int, lr: float) -> dict:
        """Draw ``k``'s optimiser as ``torch.optim.Adam(model.parameters()).state_dict()`` of its single run."""
        probes = [torch.zeros(1) for _ in self.params]
        reference = torch.optim.Adam(probes, lr=lr, eps=self.eps, betas=self.betas).state_dict()
        for i, (name, _) in enumerate(self.params):
            if self.steps[name][k] > 0:  # torch keeps no state for a parameter never stepped
                reference["state"][i] = {"step": torch.tensor(float(self.steps[name][k])),
                                         "exp_avg": self.exp_avg[name][k].clone(),
                                         "exp_avg_sq": self.exp_avg_sq[name][k].clone()}
        return reference

    @torch.no_grad()
    def load_draw(self, k: int, state_dict: dict) -> None:
        """Set draw ``k``'s optimiser from a single run's ``torch.optim.Adam`` state_dict."""
        state = state_dict["state"]
        if len(state_dict["param_groups"][0]["params"]) != len(self.params):
            raise ValueError(f"an optimiser state over {len(state_dict['param_groups'][0]['params'])} parameters does "
                             f"not fit {len(self.params)}")
        for i, (name, _) in enumerate(self.params):
            entry = state.get(i, state.get(str(i)))
            if entry is None:
                self.steps[name][k] = 0.0
                self.exp_avg[name][k].zero_()
                self.exp_avg_sq[name][k].zero_()
            else:
                self.steps[name][k] = float(entry["step"])
                self.exp_avg[name][k].copy_(entry["exp_avg"])
                self.exp_avg_sq[name][k].copy_(entry["exp_avg_sq"])

    def set_lr(self, lr: torch.Tensor) -> None:
        self.lr = lr.to(torch.float64)

