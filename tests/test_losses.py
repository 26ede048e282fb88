"""The shared loss core: distances, ADVISOR weights, the IL/RL mix."""

import math

import pytest
import torch

from coopnav_advisor.losses import advisor_weight, cross_entropy, mix_losses, squared_l2_distance


def probs(*shape, seed=0):
    return torch.softmax(torch.randn(*shape, generator=torch.Generator().manual_seed(seed)), dim=-1)


def test_squared_l2_is_per_sample_over_the_last_dim():
    p, q = probs(4, 3, 5), probs(4, 3, 5, seed=1)
    d = squared_l2_distance(p, q)
    assert d.shape == (4, 3)
    torch.testing.assert_close(d[2, 1], ((p[2, 1] - q[2, 1]) ** 2).sum())
    assert torch.all(squared_l2_distance(p, p) == 0)
    with pytest.raises(ValueError, match="same shape"):
        squared_l2_distance(p, q[:, :2])


def test_cross_entropy_against_actions_and_distributions():
    logits = torch.randn(6, 2, 4)
    actions = torch.randint(0, 4, (6, 2))
    ce = cross_entropy(logits, actions)
    assert ce.shape == (6, 2)
    torch.testing.assert_close(ce[3, 1], -torch.log_softmax(logits[3, 1], -1)[actions[3, 1]])
    one_hot = torch.nn.functional.one_hot(actions, 4).float()
    torch.testing.assert_close(cross_entropy(logits, one_hot), ce)
    with pytest.raises(ValueError, match="integer targets"):
        cross_entropy(logits, actions[:, :1])


def test_cross_entropy_ignores_actions_the_teacher_never_takes():
    logits = torch.tensor([[0.0, -math.inf, 1.0]])
    teacher = torch.tensor([[0.3, 0.0, 0.7]])
    assert torch.isfinite(cross_entropy(logits, teacher)).all()


def test_advisor_weight_is_one_at_agreement_and_falls_with_distance():
    teacher = probs(8, 3, 5)
    assert torch.all(advisor_weight(squared_l2_distance(teacher, teacher), alpha=10.0) == 1.0)
    distances = torch.tensor([0.0, 0.1, 0.5, 1.0, 2.0])
    w = advisor_weight(distances, alpha=5.0)
    assert torch.all(w[1:] < w[:-1]) and w[-1] < 1e-4
    torch.testing.assert_close(w, torch.exp(-5.0 * distances))


def test_advisor_weight_carries_no_gradient():
    aux_logits = torch.randn(4, 3, 5, requires_grad=True)
    d = squared_l2_distance(torch.softmax(aux_logits, -1), probs(4, 3, 5))
    w = advisor_weight(d, alpha=1.0)
    assert not w.requires_grad
    student = torch.randn(4, 3, 5, requires_grad=True)
    loss = (w * student.pow(2).sum(-1)).sum()
    loss.backward()
    assert aux_logits.grad is None  # nothing flows back into the auxiliary policy through w


def test_advisor_threshold_zeroes_small_weights():
    w = advisor_weight(torch.tensor([0.0, 1.0, 3.0]), alpha=1.0, threshold=0.1)
    torch.testing.assert_close(w, torch.tensor([1.0, math.exp(-1.0), 0.0]))
    with pytest.raises(ValueError, match="threshold"):
        advisor_weight(torch.zeros(1), alpha=1.0, threshold=1.5)
    with pytest.raises(ValueError, match="alpha"):
        advisor_weight(torch.zeros(1), alpha=-1.0)


def test_mix_is_imitation_at_one_rl_at_zero_and_per_sample_in_between():
    imitation, rl = torch.rand(5, 3), torch.randn(5, 3)
    torch.testing.assert_close(mix_losses(imitation, rl, 1.0), imitation)
    torch.testing.assert_close(mix_losses(imitation, rl, 0.0), rl)
    torch.testing.assert_close(mix_losses(imitation, rl, 0.5), 0.5 * imitation + 0.5 * rl)
    w = torch.rand(5, 3)
    mixed = mix_losses(imitation, rl, w)
    assert mixed.shape == (5, 3)
    torch.testing.assert_close(mixed[4, 2], w[4, 2] * imitation[4, 2] + (1 - w[4, 2]) * rl[4, 2])
    with pytest.raises(ValueError, match="weight"):
        mix_losses(imitation, rl, 1.5)


def test_mix_gradients_follow_the_weights():
    imitation = torch.rand(4, requires_grad=True)
    rl = torch.rand(4, requires_grad=True)
    w = torch.tensor([1.0, 0.0, 0.25, 0.75])
    mix_losses(imitation, rl, w).sum().backward()
    torch.testing.assert_close(imitation.grad, w)
    torch.testing.assert_close(rl.grad, 1 - w)
