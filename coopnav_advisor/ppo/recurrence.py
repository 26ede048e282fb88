"""An LSTM (and GAIL's GRU) over a rollout with episode resets, with a hand-written backward pass.

``masked_lstm`` runs the recurrence of ``torch.nn.LSTM`` (gate order i, f, g, o) over T steps.
Before every step where ``keep`` is 0 (an episode start) the state is replaced by the start
state: zeros, or a learned vector ``start`` used for both h and c (AllenAct's
``trainable_masked_hidden_state``, which the released code's models use). It returns every
step's hidden output, and takes the input projection ``x @ W_ih^T + b_ih + b_hh`` already
computed for all steps, as one large matrix product outside the loop.

The same function trains a *population* of K independent LSTMs side by side: give ``weight_hh``
a leading draw dimension (K, 4H, H) and every other tensor the matching K after the time
dimension; each step then runs one batched matrix product for all K draws.

Why not ``nn.LSTM`` with a PackedSequence: on CPU the packed path slices its input step by step,
and autograd's backward of each slice allocates and zero-fills a tensor the size of the whole
input, so the backward of a 100-step rollout spends most of its time in ``fill_``; and a Python
loop of cell steps pays autograd's per-node cost ~12 times per step. Here the forward loop keeps
the gates it needs, and the backward loop is a dozen small tensor ops per step with no graph;
``W_hh``'s gradient is one matrix product over all steps.

Both loops, forward and backward, also exist compiled (``coopnav_advisor.ppo.kernels``): one
matrix product and one or two fused passes per step. They run whenever they are available and
the inputs are contiguous, non-empty float32 or float64 CPU tensors; the Python loops below are
the reference and the fallback. ``tests/test_minigrid_ppo.py`` and ``tests/test_recurrence.py``
check values and gradients against ``nn.LSTM`` and ``torch.autograd.gradcheck`` (the compiled
path, where it is available); ``tests/test_recurrence_kernels.py`` checks that it is, holds the
two paths equal and gradchecks both.
"""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

from coopnav_advisor.ppo import kernels

__all__ = ["masked_lstm", "lstm_cell", "reset_state", "masked_gru", "flushes_subnormals"]

#: the backward computes its local derivatives this many steps at a time
_BLOCK = 16


def flushes_subnormals() -> bool:
    """Whether torch flushes subnormal floats to zero now (``torch.set_flush_denormal``). The
    trainers turn it on while they train: a saturated LSTM's backward fills with subnormals, which
    the CPU handles several times slower."""
    return torch.tensor([1e-40]).mul(1.0).item() == 0.0  # 1e-40 is subnormal in float32


def _recurrent_product(xw: torch.Tensor, h: torch.Tensor, weight_hh_t: torch.Tensor,
                       out: torch.Tensor | None = None) -> torch.Tensor:
    """``xw + h @ W_hh^T`` from ``W_hh^T`` (H, 4H): one matrix product, or one per draw (K, H, 4H)."""
    if weight_hh_t.dim() == 2:
        return torch.addmm(xw, h, weight_hh_t, out=out)
    return torch.baddbmm(xw, h, weight_hh_t, out=out)


def lstm_cell(xw: torch.Tensor, h: torch.Tensor, c: torch.Tensor, weight_hh: torch.Tensor,
              gates_out: torch.Tensor | None = None, tanh_c_out: torch.Tensor | None = None,
              weight_hh_t: torch.Tensor | None = None, h_out: torch.Tensor | None = None):
    """One step of ``nn.LSTM``'s cell from the input projection ``xw`` (B, 4H); returns (h, c).

    With ``weight_hh`` (K, 4H, H), ``xw`` is (K, B, 4H) and ``h``, ``c`` (K, B, H): K cells at once.
    ``gates_out`` (..., 4H) and ``tanh_c_out`` (..., H), when given, receive the activated gates
    (sigmoid i, sigmoid f, tanh g, sigmoid o) and tanh(c) that the backward pass needs.
    ``weight_hh_t``: ``weight_hh`` transposed and contiguous, if the caller has it (a batched
    product runs faster on it than on a transposed view). ``h_out`` receives the new h.
    """
    H = h.shape[-1]
    if weight_hh_t is None:
        weight_hh_t = weight_hh.transpose(-1, -2)
    g = _recurrent_product(xw, h, weight_hh_t, out=gates_out)
    if gates_out is None:
        g = torch.cat([torch.sigmoid(g[..., : 2 * H]), torch.tanh(g[..., 2 * H : 3 * H]),
                       torch.sigmoid(g[..., 3 * H :])], -1)
    else:  # in place, inside the no-grad forward of the autograd function
        torch.sigmoid_(g[..., : 2 * H])
        torch.tanh_(g[..., 2 * H : 3 * H])
        torch.sigmoid_(g[..., 3 * H :])
    i, f, gg, o = g.split(H, dim=-1)
    c = torch.addcmul(f * c, i, gg)
    tanh_c = torch.tanh(c, out=tanh_c_out) if tanh_c_out is not None else torch.tanh(c)
    return torch.mul(o, tanh_c, out=h_out) if h_out is not None else o * tanh_c, c


def reset_state(state: torch.Tensor, starts: torch.Tensor, start: torch.Tensor | None) -> torch.Tensor:
    """The recurrent state (..., B, 2H) (h and c side by side) after the episode starts ``starts``
    (..., B) bool: kept where False, else zeros (``start`` None) or the learned ``start`` (..., H),
    used for both h and c. Differentiable in ``start``; what a model's single ``step`` uses."""
    keep = (~starts).unsqueeze(-1).to(state.dtype)
    if start is None:
        return state * keep
    both = torch.cat([start, start], -1)
    if both.dim() == 2:  # (K, 2H) -> (K, 1, 2H): one start per draw, broadcast over its envs
        both = both.unsqueeze(-2)
    return state * keep + both * (1.0 - keep)


def _compiled_for(*tensors: torch.Tensor | None):
    """The compiled loops (``ppo.kernels``) if they are available and take these tensors (one
    float dtype, contiguous, on the CPU, none empty), else None: the Python loops run."""
    given = [t for t in tensors if t is not None]
    if given[0].dtype not in (torch.float32, torch.float64) or any(
            t.dtype != given[0].dtype or not t.is_contiguous() or t.device.type != "cpu" or t.numel() == 0
            for t in given):
        return None
    return kernels.compiled()


class _MaskedLSTM(torch.autograd.Function):
    @staticmethod
    def forward(ctx, xw: torch.Tensor, h0: torch.Tensor, c0: torch.Tensor, keep: torch.Tensor,
                weight_hh: torch.Tensor, start: torch.Tensor | None) -> torch.Tensor:
        ctx.has_start = start is not None
        ctx.compiled = _compiled_for(xw, h0, c0, keep, weight_hh, start)
        if ctx.compiled is not None:
            out, c, h_prev, c_prev, gates, tanh_c = ctx.compiled.lstm_forward(xw, h0, c0, keep, weight_hh, start)
            ctx.save_for_backward(h_prev, c_prev, gates, tanh_c, keep, weight_hh)
            ctx.mark_non_differentiable(c)
            return out, c
        T, H = xw.shape[0], weight_hh.shape[-1]
        state_shape = (T, *xw.shape[1:-1], H)
        h_prev = xw.new_empty(state_shape)  # the state each step starts from (after its reset)
        c_prev = xw.new_empty(state_shape)
        gates = torch.empty_like(xw)  # activated: sigmoid(i), sigmoid(f), tanh(g), sigmoid(o)
        tanh_c = xw.new_empty(state_shape)
        out = xw.new_empty(state_shape)
        # the start state's share of each step's entering state, zero where the episode goes on
        start_part = None if start is None else (1.0 - keep) * start.unsqueeze(-2)
        h, c = h0, c0
        weight_hh_t = weight_hh.transpose(-1, -2)
        if weight_hh.dim() == 3:  # once per rollout, not once per step
            weight_hh_t = weight_hh_t.contiguous()
        for t in range(T):
            if start_part is None:
                h = torch.mul(h, keep[t], out=h_prev[t])
                c = torch.mul(c, keep[t], out=c_prev[t])
            else:
                h = torch.addcmul(start_part[t], h, keep[t], out=h_prev[t])
                c = torch.addcmul(start_part[t], c, keep[t], out=c_prev[t])
            h, c = lstm_cell(xw[t], h, c, weight_hh, gates_out=gates[t], tanh_c_out=tanh_c[t],
                             weight_hh_t=weight_hh_t, h_out=out[t])
        ctx.save_for_backward(h_prev, c_prev, gates, tanh_c, keep, weight_hh)
        ctx.mark_non_differentiable(c)
        return out, c  # the last cell state: what a following batch of the same streams starts from

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: torch.Tensor, _grad_c_last: torch.Tensor | None):
        h_prev, c_prev, gates, tanh_c, keep, weight_hh = ctx.saved_tensors
        T, H = h_prev.shape[0], h_prev.shape[-1]
        batched = weight_hh.dim() == 3
        if ctx.compiled is not None:
            grad_gates, dh_next, dc_next, grad_entering = ctx.compiled.lstm_backward(
                grad_out.contiguous(), c_prev, gates, tanh_c, keep, weight_hh, ctx.has_start)
            # grad_entering arrives as None without a start state (an undefined tensor)
            return grad_gates, dh_next, dc_next, None, *_lstm_parameter_grads(grad_gates, h_prev, keep, grad_entering)
        grad_gates = torch.empty_like(gates)
        grad_ifg = grad_gates[..., : 3 * H].unflatten(-1, (3, H))
        grad_o = grad_gates[..., 3 * H :]
        # gradient reaching each step's entering state (h and c summed), for the learned start
        grad_entering = torch.empty_like(h_prev) if ctx.has_start else None
        dh_next = grad_out.new_zeros(h_prev.shape[1:])
        dc_next = grad_out.new_zeros(h_prev.shape[1:])
        for first in range((T - 1) // _BLOCK * _BLOCK, -1, -_BLOCK):
            # a block of steps' local derivatives at once: few ops, on tensors small enough to stay
            # in cache. d(i, f, g pre-activations) = dc * dc_coef, d(o) = dh * dh_coef, dc += dh * dc_from_dh
            block = slice(first, min(first + _BLOCK, T))
            i, f, gg, o = gates[block].split(H, dim=-1)
            tc = tanh_c[block]
            dc_coef = torch.cat([gg * i * (1.0 - i), c_prev[block] * f * (1.0 - f), i * (1.0 - gg * gg)], -1)
            dc_coef = dc_coef.unflatten(-1, (3, H))
            dh_coef = tc * o * (1.0 - o)
            dc_from_dh = o * (1.0 - tc * tc)
            for j in reversed(range(block.stop - first)):
                t = first + j
                dh = grad_out[t] + dh_next
                dc = torch.addcmul(dc_next, dh, dc_from_dh[j])
                torch.mul(dc_coef[j], dc.unsqueeze(-2), out=grad_ifg[t])
                torch.mul(dh_coef[j], dh, out=grad_o[t])
                dh_entering = torch.bmm(grad_gates[t], weight_hh) if batched else grad_gates[t] @ weight_hh
                dc_entering = dc * f[j]
                if grad_entering is not None:
                    torch.add(dh_entering, dc_entering, out=grad_entering[t])
                # the reset at step t cuts the gradient flowing to the previous step
                dh_next = dh_entering * keep[t]
                dc_next = dc_entering * keep[t]
        return grad_gates, dh_next, dc_next, None, *_lstm_parameter_grads(grad_gates, h_prev, keep, grad_entering)


def _lstm_parameter_grads(grad_gates: torch.Tensor, h_prev: torch.Tensor, keep: torch.Tensor,
                          grad_entering: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``W_hh``'s gradient, one product over all steps, and the learned start state's."""
    H = h_prev.shape[-1]
    if grad_gates.dim() == 4:  # per draw: (4H, T*B) @ (T*B, H)
        K = grad_gates.shape[1]
        gg_k = grad_gates.transpose(0, 1).reshape(K, -1, 4 * H)
        grad_weight_hh = gg_k.transpose(1, 2) @ h_prev.transpose(0, 1).reshape(K, -1, H)
    else:
        grad_weight_hh = grad_gates.reshape(-1, 4 * H).t() @ h_prev.reshape(-1, H)
    grad_start = None
    if grad_entering is not None:  # summed over the steps and envs where an episode starts
        grad_start = ((1.0 - keep) * grad_entering).sum(0)
        grad_start = grad_start.sum(-2)  # over the envs: (H,) or (K, H)
    return grad_weight_hh, grad_start


def masked_lstm(xw: torch.Tensor, h0: torch.Tensor, c0: torch.Tensor, keep: torch.Tensor,
                weight_hh: torch.Tensor, return_cell: bool = False, start: torch.Tensor | None = None):
    """Hidden outputs (T, B, H) of an LSTM whose state is reset wherever ``keep`` is 0.

    ``xw`` (T, B, 4H): input projection plus both biases, gates in ``nn.LSTM``'s order i, f, g, o;
    ``h0``, ``c0`` (B, H): the state before step 0; ``keep`` (T, B, 1): 0 at episode starts, else 1
    (same dtype as ``xw``); ``weight_hh`` (4H, H): ``nn.LSTM.weight_hh_l0``; ``start`` (H,): the
    learned state an episode starts from (h and c alike), or None for zeros. A population of K
    LSTMs: ``weight_hh`` (K, 4H, H), ``xw`` (T, K, B, 4H), ``h0``, ``c0`` (K, B, H), ``keep``
    (T, K, B, 1), ``start`` (K, H). Differentiable in ``xw``, ``h0``, ``c0``, ``weight_hh`` and
    ``start``. With ``return_cell``, also the last step's cell state (B, H), without gradient (the
    recurrent state carried into the next batch of the same streams).
    """
    batched = weight_hh.dim() == 3
    lead = 2 if batched else 1  # dims before the batch of envs: T, (K)
    if (xw.dim() != 2 + lead or weight_hh.dim() not in (2, 3) or xw.shape[-1] != weight_hh.shape[-2]
            or weight_hh.shape[-2] != 4 * weight_hh.shape[-1] or (batched and xw.shape[1] != weight_hh.shape[0])):
        raise ValueError(f"xw must be (T, B, 4H) with weight_hh (4H, H), or (T, K, B, 4H) with (K, 4H, H); got "
                         f"{tuple(xw.shape)} and {tuple(weight_hh.shape)}")
    H = weight_hh.shape[-1]
    state_shape = (*xw.shape[1:-1], H)
    if h0.shape != state_shape or c0.shape != state_shape:
        raise ValueError(f"h0 and c0 must be {'(K, B, H)' if batched else '(B, H)'} = {state_shape}; got "
                         f"{tuple(h0.shape)} and {tuple(c0.shape)}")
    if keep.shape != (*xw.shape[:-1], 1):  # (T, B) would broadcast silently along the hidden units
        raise ValueError(f"keep must be {'(T, K, B, 1)' if batched else '(T, B, 1)'} = {(*xw.shape[:-1], 1)}; "
                         f"got {tuple(keep.shape)}")
    if start is not None and start.shape != weight_hh.shape[:-2] + (H,):
        raise ValueError(f"start must be {'(K, H)' if batched else '(H,)'} = {(*weight_hh.shape[:-2], H)}; "
                         f"got {tuple(start.shape)}")
    contiguous = lambda x: None if x is None else x.contiguous()  # noqa: E731  (the compiled loops' layout)
    out, c_last = _MaskedLSTM.apply(*map(contiguous, (xw, h0, c0, keep, weight_hh, start)))
    return (out, c_last) if return_cell else out


class _MaskedGRU(torch.autograd.Function):
    """``nn.GRUCell``'s recurrence over T steps, the state multiplied by ``keep`` before each step."""

    @staticmethod
    def forward(ctx, gi: torch.Tensor, h0: torch.Tensor, keep: torch.Tensor, weight_hh: torch.Tensor,
                bias_hh: torch.Tensor) -> torch.Tensor:
        ctx.compiled = _compiled_for(gi, h0, keep, weight_hh, bias_hh)
        if ctx.compiled is not None:
            out, entering, gates, hidden_n = ctx.compiled.gru_forward(gi, h0, keep, weight_hh, bias_hh)
            ctx.save_for_backward(entering, gates, hidden_n, keep, weight_hh)
            return out
        T, B, three_h = gi.shape
        H = three_h // 3
        entering = gi.new_empty(T, B, H)  # the state each step starts from (after its reset)
        gates = gi.new_empty(T, B, three_h)  # r, z, n (activated)
        hidden_n = gi.new_empty(T, B, H)  # W_hn h + b_hn: what r multiplies
        out = gi.new_empty(T, B, H)
        h = h0
        for t in range(T):
            h = torch.mul(h, keep[t], out=entering[t])
            gh = torch.addmm(bias_hh, h, weight_hh.t())
            r, z, n = gates[t].split(H, dim=-1)
            torch.sigmoid(gi[t, :, :H] + gh[:, :H], out=r)
            torch.sigmoid(gi[t, :, H:2 * H] + gh[:, H:2 * H], out=z)
            hidden_n[t] = gh[:, 2 * H:]
            torch.tanh(torch.addcmul(gi[t, :, 2 * H:], r, hidden_n[t]), out=n)
            h = torch.addcmul(n, z, h - n, out=out[t])  # (1 - z) n + z h
        ctx.save_for_backward(entering, gates, hidden_n, keep, weight_hh)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        entering, gates, hidden_n, keep, weight_hh = ctx.saved_tensors
        T, B, H = entering.shape
        if ctx.compiled is not None:
            grad_gi, grad_gh, dh_next = ctx.compiled.gru_backward(grad_out.contiguous(), entering, gates, hidden_n,
                                                                  keep, weight_hh)
            return grad_gi, dh_next, None, *_gru_parameter_grads(grad_gh, entering)
        r, z, n = gates.split(H, dim=-1)
        # every step's local derivatives at once
        dn_pre_coef = (1.0 - z) * (1.0 - n * n)  # dh -> d(n's pre-activation)
        dz_pre_coef = (entering - n) * z * (1.0 - z)  # dh -> d(z's pre-activation)
        dr_pre_coef = hidden_n * r * (1.0 - r)  # d(n's pre-activation) -> d(r's pre-activation)
        grad_gi = torch.empty_like(gates)
        grad_gh = torch.empty_like(gates)
        dh_next = grad_out.new_zeros(B, H)
        for t in reversed(range(T)):
            dh = grad_out[t] + dh_next
            dn_pre = torch.mul(dh, dn_pre_coef[t], out=grad_gi[t, :, 2 * H:])
            torch.mul(dn_pre, dr_pre_coef[t], out=grad_gi[t, :, :H])
            torch.mul(dh, dz_pre_coef[t], out=grad_gi[t, :, H:2 * H])
            grad_gh[t, :, :2 * H] = grad_gi[t, :, :2 * H]
            torch.mul(dn_pre, r[t], out=grad_gh[t, :, 2 * H:])
            dh_entering = torch.addcmul(grad_gh[t] @ weight_hh, dh, z[t])
            dh_next = dh_entering * keep[t]  # a reset cuts the gradient to the previous step
        return grad_gi, dh_next, None, *_gru_parameter_grads(grad_gh, entering)


def _gru_parameter_grads(grad_gh: torch.Tensor, entering: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``W_hh``'s and ``b_hh``'s gradients from every step's hidden-projection gradient, one product."""
    flat = grad_gh.reshape(-1, grad_gh.shape[-1])
    return flat.t() @ entering.reshape(-1, entering.shape[-1]), flat.sum(0)


def masked_gru(gi: torch.Tensor, h0: torch.Tensor, keep: torch.Tensor, weight_hh: torch.Tensor,
               bias_hh: torch.Tensor) -> torch.Tensor:
    """Outputs (T, B, H) of ``nn.GRUCell``'s equations over T steps, with a hand-written backward
    (as ``masked_lstm``). ``gi`` (T, B, 3H): the input projection ``x @ W_ih^T + b_ih`` of every
    step, gates r, z, n; ``h0`` (B, H); ``keep`` (T, B, 1) multiplies the state before each step
    (0 at an episode start); ``weight_hh`` (3H, H) and ``bias_hh`` (3H,) are ``nn.GRUCell``'s.
    Differentiable in ``gi``, ``h0``, ``weight_hh`` and ``bias_hh``."""
    T, B, three_h = gi.shape
    H = weight_hh.shape[1]
    if weight_hh.shape != (three_h, H) or three_h != 3 * H or bias_hh.shape != (three_h,):
        raise ValueError(f"gi must be (T, B, 3H) with weight_hh (3H, H) and bias_hh (3H,); got {tuple(gi.shape)}, "
                         f"{tuple(weight_hh.shape)} and {tuple(bias_hh.shape)}")
    if h0.shape != (B, H) or keep.shape != (T, B, 1):
        raise ValueError(f"h0 must be (B, H) = {(B, H)} and keep (T, B, 1) = {(T, B, 1)}; got {tuple(h0.shape)} and "
                         f"{tuple(keep.shape)}")
    return _MaskedGRU.apply(*(x.contiguous() for x in (gi, h0, keep, weight_hh, bias_hh)))
