"""The compiled CoopNav networks (``networks_kernels.cpp``) against their Python forms: the PIC
critic and the actor MLP.

The extension must build here: a machine where it does not would train at the Python forms'
speed, so its absence fails this file instead of skipping it.
"""

from __future__ import annotations

import collections

import pytest
import torch

from coopnav_advisor import kernels
from coopnav_advisor.actors import Actor
from coopnav_advisor.critics import PICCritic, compiled


@pytest.fixture
def calls(monkeypatch):
    """How often each compiled function ran during the test."""
    module, counts = kernels.build("networks"), collections.Counter()

    class Counting:
        def __getattr__(self, name):
            def counted(*args):
                counts[name] += 1
                return getattr(module, name)(*args)
            return counted

    counting, real = Counting(), kernels.compiled
    monkeypatch.setattr(kernels, "compiled", lambda name: counting if name == "networks" and real(name) else real(name))
    return counts


def _inputs(batch, agents, obs_dim, seed, hidden=128):
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    critic = PICCritic(agents, obs_dim, 5, hidden)
    obs = torch.randn(batch, agents, obs_dim, generator=g)
    actions = torch.softmax(torch.randn(batch, agents, 5, generator=g), -1)
    return critic, obs, actions


def _value_and_grads(critic, obs, actions, python: bool):
    actions = actions.clone().requires_grad_(True)
    params = list(critic.parameters())
    with kernels.python_loops() if python else torch.enable_grad():
        q = critic(obs, actions)
        # a loss that weighs the samples differently, so that every gradient path is exercised
        loss = (q.squeeze(-1) * torch.linspace(-1.0, 2.0, q.shape[0])).sum() + q.pow(2).mean()
        grads = torch.autograd.grad(loss, [actions, *params])
    return q.detach(), grads


def test_the_extension_builds_and_is_used(calls):
    critic, obs, actions = _inputs(8, 3, 14, seed=0)
    assert compiled.usable(torch.cat([obs, actions], -1))
    q = critic(obs, actions.requires_grad_(True))
    q.sum().backward()
    assert calls == {"pic_forward": 1, "pic_backward": 1}
    with kernels.python_loops():
        critic(obs, actions)
        assert not compiled.usable(torch.cat([obs, actions], -1))
    assert calls == {"pic_forward": 1, "pic_backward": 1}


@pytest.mark.parametrize("batch, agents, obs_dim, hidden", [(256, 3, 14, 128), (64, 5, 9, 13), (33, 2, 4, 20)])
def test_values_and_every_gradient_equal_the_python_form(calls, batch, agents, obs_dim, hidden):
    critic, obs, actions = _inputs(batch, agents, obs_dim, seed=1, hidden=hidden)
    q, grads = _value_and_grads(critic, obs, actions, python=False)
    q_ref, grads_ref = _value_and_grads(critic, obs, actions, python=True)
    assert calls == {"pic_forward": 1, "pic_backward": 1}
    torch.testing.assert_close(q, q_ref, rtol=1e-5, atol=1e-6)
    names = ["actions"] + [name for name, _ in critic.named_parameters()]
    for name, grad, ref in zip(names, grads, grads_ref):
        torch.testing.assert_close(grad, ref, rtol=1e-4, atol=1e-6, msg=f"gradient of {name}")
        assert ref.abs().max() > 0, name  # every gradient is exercised


def test_ties_at_the_max_split_the_gradient_as_amax_does():
    # two agents with the same observation and action have the same second-layer outputs: every
    # unit's max is tied between them, and each gets half of its gradient
    critic, obs, actions = _inputs(16, 3, 6, seed=2)
    obs[:, 1], actions[:, 1] = obs[:, 0], actions[:, 0]
    _, grads = _value_and_grads(critic, obs, actions, python=False)
    _, grads_ref = _value_and_grads(critic, obs, actions, python=True)
    for grad, ref in zip(grads, grads_ref):
        torch.testing.assert_close(grad, ref, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(grads[0][:, 0], grads[0][:, 1])


def test_only_the_action_gradient_when_the_weights_are_frozen(calls):
    # the actor loss's dQ/da: the critic's weights do not require grad for that forward
    critic, obs, actions = _inputs(64, 3, 14, seed=3)
    critic.requires_grad_(False)
    probe = actions.clone().requires_grad_(True)
    (dq_da,) = torch.autograd.grad(critic(obs, probe).sum(), probe)
    with kernels.python_loops():
        probe_ref = actions.clone().requires_grad_(True)
        (ref,) = torch.autograd.grad(critic(obs, probe_ref).sum(), probe_ref)
    torch.testing.assert_close(dq_da, ref, rtol=1e-5, atol=1e-7)
    assert all(p.grad is None for p in critic.parameters())


def test_without_grad_the_forward_saves_nothing_and_gives_the_same_value(calls):
    critic, obs, actions = _inputs(32, 3, 14, seed=4)
    with torch.no_grad():
        q = critic(obs, actions)
        with kernels.python_loops():
            ref = critic(obs, actions)
    assert not q.requires_grad and q.grad_fn is None
    torch.testing.assert_close(q, ref, rtol=1e-5, atol=1e-6)
    assert calls == {"pic_forward": 1}


def test_inputs_it_does_not_take_go_to_the_python_form(calls):
    critic, obs, actions = _inputs(8, 3, 14, seed=5)
    critic.double()(obs.double(), actions.double())  # float64
    PICCritic(3, 14, 5, pool="mean")(obs, actions)  # mean pooling
    assert not calls


def test_the_entry_points_refuse_tensors_that_do_not_fit():
    module = kernels.build("networks")
    critic, obs, actions = _inputs(4, 3, 14, seed=6)
    weights = [p.detach() for p in critic.parameters()]
    x = torch.cat([obs, actions], -1)
    with pytest.raises(RuntimeError, match="contiguous float32"):
        module.pic_forward(x.double(), *weights)
    with pytest.raises(RuntimeError, match="weight shapes do not fit"):
        module.pic_forward(x[..., :-1].contiguous(), *weights)


# ---- the actor -------------------------------------------------------------------------------

def _actor_value_and_grads(actor, obs, python: bool):
    params = list(actor.parameters())
    with kernels.python_loops() if python else torch.enable_grad():
        logits = actor(obs)
        loss = (torch.softmax(logits, -1) * torch.linspace(-1.0, 1.0, logits.shape[-1])).sum() + logits.pow(2).mean()
        grads = torch.autograd.grad(loss, params)
    return logits.detach(), grads


@pytest.mark.parametrize("lead, obs_dim, hidden", [((512, 3), 14, 128), ((7,), 9, 13), ((2, 5, 3), 4, 20)])
def test_the_actor_s_logits_and_every_gradient_equal_the_python_form(calls, lead, obs_dim, hidden):
    torch.manual_seed(7)
    actor = Actor(obs_dim, hidden)
    obs = torch.randn(*lead, obs_dim)
    logits, grads = _actor_value_and_grads(actor, obs, python=False)
    logits_ref, grads_ref = _actor_value_and_grads(actor, obs, python=True)
    assert calls == {"mlp_forward": 1, "mlp_backward": 1}
    assert logits.shape == (*lead, 5)
    torch.testing.assert_close(logits, logits_ref, rtol=1e-5, atol=1e-6)
    for (name, _), grad, ref in zip(actor.named_parameters(), grads, grads_ref):
        torch.testing.assert_close(grad, ref, rtol=1e-4, atol=1e-7, msg=f"gradient of {name}")
        assert ref.abs().max() > 0, name


def test_the_actor_s_input_gradient_and_its_forward_without_grad(calls):
    torch.manual_seed(8)
    actor = Actor(14)
    obs = torch.randn(300, 14, requires_grad=True)  # more rows than one block of the bias sums
    (grad,) = torch.autograd.grad(actor(obs).pow(2).sum(), obs)
    with kernels.python_loops():
        (ref,) = torch.autograd.grad(actor(obs).pow(2).sum(), obs)
    torch.testing.assert_close(grad, ref, rtol=1e-4, atol=1e-7)
    with torch.no_grad():
        acting = actor(obs)
    assert acting.grad_fn is None
    torch.testing.assert_close(acting, actor(obs).detach())
    assert calls["mlp_backward"] == 1


def test_the_actor_s_other_inputs_go_to_the_python_form(calls):
    actor = Actor(14, aux_head=True)
    actor.forward_with_aux(torch.randn(4, 14))  # the auxiliary head: Python
    Actor(14).double()(torch.randn(4, 14, dtype=torch.float64))
    assert not calls
