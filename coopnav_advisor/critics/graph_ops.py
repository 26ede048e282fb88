"""The PIC critic's two hot operations with hand-written backward passes.

Why by hand: on a CPU the critic's update time goes mostly to elementwise passes over its
(batch, agents, hidden) activations, not to its matrix products. Written as ordinary autograd ops,
one graph convolution costs a mean, a broadcast add and a ReLU forward, and a ReLU backward, two
reductions, an expanded division and a gradient sum backward, each a new (batch, agents, hidden)
tensor; max pooling backward (``amax``) builds and counts a boolean mask, which PyTorch's CPU
kernels process several times slower than floats. Here each operation works in place on tensors
it owns, and the mask is a float tensor. The arithmetic is the same; only the rounding order of a
few sums differs (tests/test_fast_ops.py compares both with the plain autograd form).
"""

from __future__ import annotations

import torch


class GraphConvFunction(torch.autograd.Function):
    """``relu(h_i W_self^T + b + mean_j(h_j) W_pool^T)`` over the agents' dim -2 (ReLU optional).

    ``h`` is (..., N, in); the output (..., N, out). The pooled term is computed once per sample
    and broadcast over the agents, in place, as is the ReLU.
    """

    @staticmethod
    def forward(ctx, h, weight_self, bias, weight_pool, relu: bool):
        *lead, n, in_dim = h.shape
        out_dim = weight_self.shape[0]
        rows = h.reshape(-1, in_dim)  # (M * N, in)
        pooled_in = h.mean(dim=-2).reshape(-1, in_dim)  # (M, in)
        z = torch.addmm(bias, rows, weight_self.t())  # (M * N, out), a tensor of its own
        z.view(-1, n, out_dim).add_(torch.mm(pooled_in, weight_pool.t()).unsqueeze(1))
        if relu:
            z.relu_()
        ctx.relu, ctx.n = relu, n
        ctx.save_for_backward(rows, pooled_in, weight_self, weight_pool, z if relu else None)
        return z.view(*lead, n, out_dim)

    @staticmethod
    def backward(ctx, grad):
        rows, pooled_in, weight_self, weight_pool, out = ctx.saved_tensors
        n, out_dim = ctx.n, weight_self.shape[0]
        g = grad.reshape(-1, out_dim)  # (M * N, out)
        if ctx.relu:  # what relu's own backward computes: grad where the output is positive
            g = torch.ops.aten.threshold_backward(g, out, 0)
        g_pooled = g.view(-1, n, out_dim).sum(dim=1)  # (M, out): the pooled term's gradient
        grad_h = grad_weight_self = grad_bias = grad_weight_pool = None
        if ctx.needs_input_grad[0]:
            grad_h = torch.mm(g, weight_self).view(-1, n, rows.shape[1])
            # the mean's gradient: 1/N of the pooled term's, to every agent
            grad_h.add_(torch.mm(g_pooled, weight_pool).div_(n).unsqueeze(1))
            grad_h = grad_h.view(grad.shape[:-1] + (rows.shape[1],))
        if ctx.needs_input_grad[1]:
            grad_weight_self = torch.mm(g.t(), rows)
        if ctx.needs_input_grad[2]:
            grad_bias = g_pooled.sum(dim=0)
        if ctx.needs_input_grad[3]:
            grad_weight_pool = torch.mm(g_pooled.t(), pooled_in)
        return grad_h, grad_weight_self, grad_bias, grad_weight_pool, None


class MaxOverAgents(torch.autograd.Function):
    """``z.amax(dim=-2)``, whose gradient goes to the maximal agents (split evenly among ties,
    as ``amax``'s does), through a float mask instead of a boolean one."""

    @staticmethod
    def forward(ctx, z):
        pooled = z.amax(dim=-2)
        ctx.save_for_backward(z, pooled)
        return pooled

    @staticmethod
    def backward(ctx, grad):
        z, pooled = ctx.saved_tensors
        mask = torch.eq(z, pooled.unsqueeze(-2), out=torch.empty_like(z))  # 1.0 at the maxima
        if mask.sum().item() > pooled.numel():  # ties (rare): split like amax
            return mask.mul_((grad / mask.sum(dim=-2)).unsqueeze(-2))
        return mask.mul_(grad.unsqueeze(-2))


def graph_conv(h, weight_self, bias, weight_pool, relu: bool = True):
    """See :class:`GraphConvFunction`."""
    return GraphConvFunction.apply(h, weight_self, bias, weight_pool, relu)


def max_over_agents(z):
    """See :class:`MaxOverAgents`."""
    return MaxOverAgents.apply(z)
