"""An LSTM over a rollout with episode resets, with a hand-written backward pass.

``masked_lstm`` runs the recurrence of ``torch.nn.LSTM`` (gate order i, f, g, o) over T steps,
zeroing the state before every step where ``keep`` is 0 (an episode start), and returns every
step's hidden output. It takes the input projection ``x @ W_ih^T + b_ih + b_hh`` already computed
for all steps, as one large matrix product outside the loop.

Why not ``nn.LSTM`` with a PackedSequence: on CPU the packed path slices its input step by step,
and autograd's backward of each slice allocates and zero-fills a tensor the size of the whole
input, so the backward of a 100-step rollout spends most of its time in ``fill_``; and a Python
loop of cell steps pays autograd's per-node cost ~12 times per step. Here the forward loop keeps
the gates it needs, and the backward loop is a dozen small tensor ops per step with no graph;
``W_hh``'s gradient is one matrix product over all steps. ``tests/test_minigrid_ppo.py`` checks
values and gradients against ``nn.LSTM`` and ``torch.autograd.gradcheck``.
"""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

__all__ = ["masked_lstm", "lstm_cell"]


def lstm_cell(xw: torch.Tensor, h: torch.Tensor, c: torch.Tensor, weight_hh: torch.Tensor,
              gates_out: torch.Tensor | None = None, tanh_c_out: torch.Tensor | None = None):
    """One step of ``nn.LSTM``'s cell from the input projection ``xw`` (B, 4H); returns (h, c).

    ``gates_out`` (B, 4H) and ``tanh_c_out`` (B, H), when given, receive the activated gates
    (sigmoid i, sigmoid f, tanh g, sigmoid o) and tanh(c) that the backward pass needs.
    """
    H = h.shape[-1]
    g = torch.addmm(xw, h, weight_hh.t(), out=gates_out)
    if gates_out is None:
        g = torch.cat([torch.sigmoid(g[:, : 2 * H]), torch.tanh(g[:, 2 * H : 3 * H]), torch.sigmoid(g[:, 3 * H :])], -1)
    else:  # in place, inside the no-grad forward of the autograd function
        torch.sigmoid_(g[:, : 2 * H])
        torch.tanh_(g[:, 2 * H : 3 * H])
        torch.sigmoid_(g[:, 3 * H :])
    i, f, gg, o = g.split(H, dim=-1)
    c = torch.addcmul(f * c, i, gg)
    tanh_c = torch.tanh(c, out=tanh_c_out) if tanh_c_out is not None else torch.tanh(c)
    return o * tanh_c, c


class _MaskedLSTM(torch.autograd.Function):
    @staticmethod
    def forward(ctx, xw: torch.Tensor, h0: torch.Tensor, c0: torch.Tensor, keep: torch.Tensor,
                weight_hh: torch.Tensor) -> torch.Tensor:
        T, B, four_h = xw.shape
        H = four_h // 4
        h_prev = xw.new_empty(T, B, H)  # the state each step starts from (after its reset)
        c_prev = xw.new_empty(T, B, H)
        gates = xw.new_empty(T, B, four_h)  # activated: sigmoid(i), sigmoid(f), tanh(g), sigmoid(o)
        tanh_c = xw.new_empty(T, B, H)
        out = xw.new_empty(T, B, H)
        h, c = h0, c0
        for t in range(T):
            h = torch.mul(h, keep[t], out=h_prev[t])
            c = torch.mul(c, keep[t], out=c_prev[t])
            h, c = lstm_cell(xw[t], h, c, weight_hh, gates_out=gates[t], tanh_c_out=tanh_c[t])
            out[t] = h
        ctx.save_for_backward(h_prev, c_prev, gates, tanh_c, keep, weight_hh)
        ctx.mark_non_differentiable(c)
        return out, c  # the last cell state: what a following batch of the same streams starts from

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: torch.Tensor, _grad_c_last: torch.Tensor | None):
        h_prev, c_prev, gates, tanh_c, keep, weight_hh = ctx.saved_tensors
        T, B, H = h_prev.shape
        grad_gates = torch.empty_like(gates)
        dh_next = grad_out.new_zeros(B, H)
        dc_next = grad_out.new_zeros(B, H)
        for t in reversed(range(T)):
            i, f, gg, o = gates[t].split(H, dim=-1)
            dh = grad_out[t] + dh_next
            dc = dc_next + dh * o * (1.0 - tanh_c[t] * tanh_c[t])
            di, df, dg, do = grad_gates[t].split(H, dim=-1)
            torch.mul(dc * gg, i * (1.0 - i), out=di)
            torch.mul(dc * c_prev[t], f * (1.0 - f), out=df)
            torch.mul(dc * i, 1.0 - gg * gg, out=dg)
            torch.mul(dh * tanh_c[t], o * (1.0 - o), out=do)
            # the reset at step t cuts the gradient flowing to the previous step
            dh_next = (grad_gates[t] @ weight_hh) * keep[t]
            dc_next = dc * f * keep[t]
        grad_weight_hh = grad_gates.reshape(T * B, -1).t() @ h_prev.reshape(T * B, H)
        return grad_gates, dh_next, dc_next, None, grad_weight_hh


def masked_lstm(xw: torch.Tensor, h0: torch.Tensor, c0: torch.Tensor, keep: torch.Tensor,
                weight_hh: torch.Tensor, return_cell: bool = False):
    """Hidden outputs (T, B, H) of an LSTM whose state is zeroed wherever ``keep`` is 0.

    ``xw`` (T, B, 4H): input projection plus both biases, gates in ``nn.LSTM``'s order i, f, g, o;
    ``h0``, ``c0`` (B, H): the state before step 0; ``keep`` (T, B, 1): 0 at episode starts, else 1
    (same dtype as ``xw``); ``weight_hh`` (4H, H): ``nn.LSTM.weight_hh_l0``. Differentiable in
    ``xw``, ``h0``, ``c0`` and ``weight_hh``. With ``return_cell``, also the last step's cell state
    (B, H), without gradient (the recurrent state carried into the next batch of the same streams).
    """
    if (xw.dim() != 3 or weight_hh.dim() != 2 or xw.shape[-1] != weight_hh.shape[0]
            or weight_hh.shape[0] != 4 * weight_hh.shape[1]):
        raise ValueError(f"xw must be (T, B, 4H) with weight_hh (4H, H); got {tuple(xw.shape)} and "
                         f"{tuple(weight_hh.shape)}")
    T, B, H = xw.shape[0], xw.shape[1], weight_hh.shape[1]
    if h0.shape != (B, H) or c0.shape != (B, H):
        raise ValueError(f"h0 and c0 must be (B, H) = {(B, H)}; got {tuple(h0.shape)} and {tuple(c0.shape)}")
    if keep.shape != (T, B, 1):  # (T, B) would broadcast silently along the hidden units
        raise ValueError(f"keep must be (T, B, 1) = {(T, B, 1)}; got {tuple(keep.shape)}")
    out, c_last = _MaskedLSTM.apply(xw, h0.contiguous(), c0.contiguous(), keep, weight_hh)
    return (out, c_last) if return_cell else out
