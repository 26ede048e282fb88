"""The PIC critic (max pooling) as one compiled forward and one compiled backward pass.

:class:`~coopnav_advisor.critics.PICCritic` runs it where it can (float32 CPU inputs, the
extension built: ``coopnav_advisor.kernels``), and its Python form elsewhere. Both
compute the same function; the compiled one does each layer's elementwise work (bias, ReLU, the
mean over agents, the max and its gradient) in one pass between the matrix products, and is one
autograd node instead of about fifteen. ``coopnav_advisor/networks_kernels.cpp`` has the equations;
``tests/test_compiled_networks.py`` compares the two forms, values and gradients.
"""

from __future__ import annotations

import torch

from coopnav_advisor import kernels

__all__ = ["compiled_pic_forward", "usable"]


def usable(x: torch.Tensor) -> bool:
    """Whether the compiled critic takes ``x`` (the critic's (batch, agents, features) input)."""
    return (x.dim() == 3 and x.shape[1] >= 2 and x.dtype == torch.float32 and x.device.type == "cpu"
            and kernels.compiled("networks") is not None)


class _CompiledPIC(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, w1s, b1, w1p, w2s, b2, w2p, wv, bv):
        ctx.module = kernels.compiled("networks")
        q, *saved = ctx.module.pic_forward(x, w1s, b1, w1p, w2s, b2, w2p, wv, bv)
        ctx.save_for_backward(x, w1s, w1p, w2s, w2p, wv, *saved)
        return q

    @staticmethod
    def backward(ctx, grad_q):
        need_x, need_weights = ctx.needs_input_grad[0], any(ctx.needs_input_grad[1:])
        grads = ctx.module.pic_backward(grad_q.contiguous(), *ctx.saved_tensors, need_x, need_weights)
        return tuple(g if needed else None for g, needed in zip(grads, ctx.needs_input_grad))


def compiled_pic_forward(critic, x: torch.Tensor) -> torch.Tensor:
    """``critic(obs, actions)`` for ``x = cat([obs, actions], -1)``, (batch, agents, features) -> (batch, 1)."""
    weights = (critic.gc1.self_linear.weight, critic.gc1.self_linear.bias, critic.gc1.pool_linear.weight,
               critic.gc2.self_linear.weight, critic.gc2.self_linear.bias, critic.gc2.pool_linear.weight,
               critic.value.weight, critic.value.bias)
    x = x.contiguous()
    if torch.is_grad_enabled() and (x.requires_grad or any(w.requires_grad for w in weights)):
        return _CompiledPIC.apply(x, *weights)
    return kernels.compiled("networks").pic_forward(x, *weights)[0]  # nothing to differentiate
