"""The masked LSTM's learned start state and its population (draw) dimension, against references."""

import pytest
import torch

from coopnav_advisor.ppo.models import build_model
from coopnav_advisor.ppo.recurrence import lstm_cell, masked_lstm, reset_state


def _inputs(T=6, B=3, H=2, K=None, seed=0, dtype=torch.double):
    g = torch.Generator().manual_seed(seed)
    lead = (K,) if K else ()
    xw = torch.randn(T, *lead, B, 4 * H, dtype=dtype, generator=g, requires_grad=True)
    h0, c0 = (torch.randn(*lead, B, H, dtype=dtype, generator=g, requires_grad=True) for _ in range(2))
    keep = (torch.rand(T, *lead, B, 1, generator=g) > 0.35).to(dtype)
    keep[0, ..., 0, :] = 0.0  # the first env starts an episode at step 0
    weight = torch.randn(*lead, 4 * H, H, dtype=dtype, generator=g, requires_grad=True)
    start = torch.randn(*lead, H, dtype=dtype, generator=g, requires_grad=True)
    return xw, h0, c0, keep, weight, start


def _reference(xw, h0, c0, keep, weight, start):
    """The recurrence written with autograd, step by step: the entering state is reset to ``start``."""
    h, c, outs = h0, c0, []
    for t in range(xw.shape[0]):
        h = keep[t] * h + (1 - keep[t]) * start
        c = keep[t] * c + (1 - keep[t]) * start
        h, c = lstm_cell(xw[t], h, c, weight)
        outs.append(h)
    return torch.stack(outs)


def test_learned_start_gradients_are_exact():
    xw, h0, c0, keep, weight, start = _inputs()
    assert torch.autograd.gradcheck(lambda *a: masked_lstm(*a[:5], start=a[5]), (xw, h0, c0, keep, weight, start))


def test_learned_start_matches_the_autograd_reference():
    args = _inputs(T=37, B=4, H=3, seed=1)  # more steps than the backward's blocks of 16
    ours = masked_lstm(*args[:5], start=args[5])
    reference = _reference(*args)
    torch.testing.assert_close(ours, reference)
    grads = torch.autograd.grad(ours.pow(2).sum(), [args[i] for i in (0, 1, 2, 4, 5)])
    expected = torch.autograd.grad(reference.pow(2).sum(), [args[i] for i in (0, 1, 2, 4, 5)])
    for a, b in zip(grads, expected):
        torch.testing.assert_close(a, b)
    assert grads[-1].abs().sum() > 0  # episodes start inside the rollout: the start state learns


def test_population_gradients_are_exact():
    xw, h0, c0, keep, weight, start = _inputs(T=5, B=2, H=2, K=3, seed=2)
    assert torch.autograd.gradcheck(lambda *a: masked_lstm(*a[:5], start=a[5]), (xw, h0, c0, keep, weight, start))


@pytest.mark.parametrize("learned", [True, False])
def test_population_equals_each_draw_alone(learned):
    """Draw k of a stacked call gives draw k's own call: values and every gradient."""
    K = 3
    xw, h0, c0, keep, weight, start = _inputs(T=20, B=4, H=3, K=K, seed=3, dtype=torch.float)
    start = start if learned else None
    out = masked_lstm(xw, h0, c0, keep, weight, start=start)
    loss_weights = torch.randn(out.shape)
    leaves = [xw, h0, c0, weight] + ([start] if learned else [])
    grads = torch.autograd.grad((out * loss_weights).sum(), leaves)
    for k in range(K):
        alone = [t.detach()[..., k, :, :].clone().requires_grad_() if t.dim() == 4 else t.detach()[k].clone().requires_grad_()
                 for t in (xw, h0, c0)]
        w_k = weight.detach()[k].clone().requires_grad_()
        s_k = start.detach()[k].clone().requires_grad_() if learned else None
        out_k = masked_lstm(alone[0], alone[1], alone[2], keep[:, k], w_k, start=s_k)
        torch.testing.assert_close(out[:, k], out_k, atol=1e-6, rtol=1e-5)
        leaves_k = [*alone, w_k] + ([s_k] if learned else [])
        grads_k = torch.autograd.grad((out_k * loss_weights[:, k]).sum(), leaves_k)
        for g, g_k in zip(grads, grads_k):
            torch.testing.assert_close(g[:, k] if g.dim() == 4 else g[k], g_k, atol=1e-5, rtol=1e-4)


def test_start_shape_is_checked():
    xw, h0, c0, keep, weight, _ = _inputs()
    with pytest.raises(ValueError, match="start must be"):
        masked_lstm(xw, h0, c0, keep, weight, start=torch.zeros(3, dtype=torch.double))


@pytest.mark.parametrize("task", ["poisoned_doors", "lc_once_switch"])
def test_models_start_every_episode_from_the_learned_state(task):
    """The single step (rollouts, evaluation) and the unroll (updates) reset to the same state,
    and a zero-start model is the model of before (no extra parameter)."""
    torch.manual_seed(0)
    model = build_model(task, 4, 7 if task == "poisoned_doors" else 3)
    assert model.start_state is not None and model.start_state.requires_grad
    T, B = 6, 3
    obs = (torch.randint(0, 4, (T, B)) if task == "poisoned_doors" else torch.randint(0, 3, (T, B, 7, 7, 3)))
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[0] = True
    starts[3, 1] = True
    state = torch.randn(B, 2 * model.hidden)  # whatever came before is forgotten at a start
    logits, _, values = model.unroll(obs, starts, state)
    for t in range(T):
        lt, _, vt, state = model.step(obs[t], state, starts[t])
        torch.testing.assert_close(logits[t], lt, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(values[t], vt, atol=1e-5, rtol=1e-5)
    start_state = reset_state(torch.zeros(1, 2 * model.hidden), torch.ones(1, dtype=torch.bool), model.start_state)
    torch.testing.assert_close(start_state[0], torch.cat([model.start_state, model.start_state]).detach(),
                               check_dtype=False)
    torch.manual_seed(0)
    zeros = build_model(task, 4, 7 if task == "poisoned_doors" else 3, start_state="zeros")
    assert zeros.start_state is None
    learned_weights = {k: v for k, v in model.state_dict().items() if k != "start_state"}
    assert learned_weights.keys() == zeros.state_dict().keys()
    for name, value in zeros.state_dict().items():  # the start state is drawn last: the rest is unchanged
        torch.testing.assert_close(value, learned_weights[name])
    with pytest.raises(ValueError, match="start_state must be one of learned, zeros"):
        build_model(task, 4, 7, start_state="random")
