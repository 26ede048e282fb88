"""The CoopNav actor network, shared by all agents, and Gumbel-softmax exploration.

It sits below the learners on purpose: the teacher loader and the evaluation load actors
without importing anything of MADDPG.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from coopnav_advisor import kernels

ACTION_DIM = 5


class Actor(nn.Module):
    """MLP ``obs (..., obs_dim) -> logits (..., 5)``: obs -> 128 -> 128 -> 5, ReLU.

    With ``aux_head=True`` it also carries ADVISOR's auxiliary imitation-only head, a second
    linear layer on the same hidden representation (the paper's appendix A.8); ``forward``
    returns the main logits only, ``forward_with_aux`` returns both.
    """

    def __init__(self, obs_dim: int, hidden: int = 128, action_dim: int = ACTION_DIM,
                 aux_head: bool = False) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.hidden = hidden
        self.action_dim = action_dim
        # In-place ReLUs: forward runs the layers on 2-D rows, where each Linear's output is a
        # tensor of its own (on a 3-D input it is a view, and autograd would copy it back).
        self.body = nn.Sequential(
            nn.Linear(obs_dim, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, hidden),
            nn.ReLU(inplace=True),
        )
        self.head = nn.Linear(hidden, action_dim)
        self.aux = nn.Linear(hidden, action_dim) if aux_head else None
        # Small initial logits: the first policies act close to uniformly (as in the PIC code).
        for layer in (self.head, self.aux):
            if layer is not None:
                layer.weight.data.mul_(0.1)
                layer.bias.data.mul_(0.1)

    @property
    def has_aux_head(self) -> bool:
        return self.aux is not None

    def _features(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(obs.reshape(-1, obs.shape[-1]))

    def _unflatten(self, rows: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        return rows.view(*obs.shape[:-1], rows.shape[-1])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        rows = obs.reshape(-1, obs.shape[-1])
        if rows.dtype == torch.float32 and rows.device.type == "cpu" and kernels.compiled("networks") is not None:
            return self._unflatten(_compiled_mlp(self, rows.contiguous()), obs)  # the same function, fused
        return self._unflatten(self.head(self.body(rows)), obs)

    def forward_with_aux(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.aux is None:
            raise RuntimeError("this Actor was built without an auxiliary head (aux_head=False)")
        features = self._features(obs)
        return self._unflatten(self.head(features), obs), self._unflatten(self.aux(features), obs)

    def main_state_dict(self) -> dict[str, torch.Tensor]:
        """The weights of the acting policy alone (no auxiliary head): what a checkpoint ships."""
        return {k: v for k, v in self.state_dict().items() if not k.startswith("aux.")}


class _CompiledMLP(torch.autograd.Function):
    """The actor's three layers as one compiled forward and backward (``networks_kernels.cpp``):
    each hidden layer's bias and ReLU in one pass after its product, and in the backward its mask
    and bias gradient in one; one autograd node instead of six."""

    @staticmethod
    def forward(ctx, x, w1, b1, w2, b2, w3, b3):
        ctx.module = kernels.compiled("networks")
        logits, h1, h2 = ctx.module.mlp_forward(x, w1, b1, w2, b2, w3, b3)
        ctx.save_for_backward(x, w1, w2, w3, h1, h2)
        return logits

    @staticmethod
    def backward(ctx, grad):
        grads = ctx.module.mlp_backward(grad.contiguous(), *ctx.saved_tensors, ctx.needs_input_grad[0])
        return tuple(g if needed else None for g, needed in zip(grads, ctx.needs_input_grad))


def _compiled_mlp(actor: Actor, rows: torch.Tensor) -> torch.Tensor:
    layers = (actor.body[0], actor.body[2], actor.head)
    weights = [t for layer in layers for t in (layer.weight, layer.bias)]
    if torch.is_grad_enabled() and (rows.requires_grad or any(w.requires_grad for w in weights)):
        return _CompiledMLP.apply(rows, *weights)
    return kernels.compiled("networks").mlp_forward(rows, *weights)[0]  # acting: nothing to differentiate


def action_softmax(logits: torch.Tensor) -> torch.Tensor:
    """``softmax(logits, dim=-1)``, computed over a leading dim of the transposed view.

    Same values (to float rounding); much faster on a CPU, forward and backward: PyTorch's CPU
    softmax over a short last dim (5 actions) works row by row, over a leading dim it vectorises
    across the rows. The result is a transposed (non-contiguous) view.
    """
    return F.softmax(logits.transpose(0, -1), dim=0).transpose(0, -1)


def gumbel_softmax_sample(logits: torch.Tensor, temperature: float = 1.0,
                          generator: torch.Generator | None = None) -> torch.Tensor:
    """A soft Gumbel-softmax sample, ``softmax((logits + g) / temperature)`` with g ~ Gumbel(0, 1).

    Differentiable in ``logits``; the MADDPG exploration of the paper's code (temperature 1).
    """
    uniform = torch.rand(logits.shape, generator=generator, dtype=logits.dtype, device=logits.device)
    exponential = -torch.log(uniform.clamp_min(1e-20))  # Exp(1) samples, > 0
    gumbel = -torch.log(exponential.clamp_min(1e-20))
    return F.softmax((logits + gumbel) / temperature, dim=-1)


ACTOR_KIND = "coopnav_actor"
RUN_KIND = "coopnav_run"  # a full training checkpoint (see maddpg/train.py)


def save_actor(path, actor: Actor, card: dict) -> None:
    """Write the acting policy (no auxiliary head) as a state_dict + JSON card."""
    from coopnav_advisor.checkpoint import save_checkpoint

    save_checkpoint(path, actor.main_state_dict(),
                    {"kind": ACTOR_KIND, "obs_dim": actor.obs_dim, "hidden": actor.hidden, **card})


def load_actor(path, obs_dim: int | None = None) -> Actor:
    """Load an actor written by :func:`save_actor`, in eval mode.

    ``obs_dim`` checks that it acts on the observation you will give it (a clear
    :class:`~coopnav_advisor.checkpoint.CheckpointError` otherwise).
    """
    from coopnav_advisor.checkpoint import CheckpointError, load_checkpoint

    tensors, card = load_checkpoint(path)
    if card.get("kind") == RUN_KIND:  # a training checkpoint: take its (online) actor
        tensors = {k: v for k, v in tensors["learner"]["actor"].items() if not k.startswith("aux.")}
    elif card.get("kind") != ACTOR_KIND:
        raise CheckpointError(f"{str(path)!r} is a {card.get('kind')!r} checkpoint, not an actor")
    try:
        hidden, stored_obs_dim = tensors["body.0.weight"].shape
    except (KeyError, ValueError):
        raise CheckpointError(f"{str(path)!r} does not hold CoopNav actor weights") from None
    if obs_dim is not None and stored_obs_dim != obs_dim:
        raise CheckpointError(
            f"actor {str(path)!r} takes observations of size {stored_obs_dim}, expected {obs_dim}"
        )
    actor = Actor(int(stored_obs_dim), int(hidden))
    try:
        actor.load_state_dict(tensors)
    except RuntimeError as err:
        raise CheckpointError(f"actor {str(path)!r} does not match its card: {err}") from None
    return actor.eval()
