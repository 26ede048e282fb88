"""The update's fast operations against their straightforward autograd forms.

The graph convolution and max pooling with hand-written backward passes, the transposed softmax,
the actor's in-place ReLUs, fused Adam and the critic frozen for dQ/da change how the update
computes, not what: each is compared here with the plain form (values and gradients), and one
whole update of every method with an update built from the plain forms alone (the compiled
networks on one side, off on the other; tests/test_compiled_networks.py compares them alone).
"""

from __future__ import annotations

import copy
import types

import pytest
import torch
import torch.nn.functional as F

import coopnav_advisor.maddpg.learner as learner_module
from coopnav_advisor import kernels
from coopnav_advisor.actors import Actor, action_softmax
from coopnav_advisor.critics import PICCritic
from coopnav_advisor.critics.graph_ops import graph_conv, max_over_agents
from coopnav_advisor.maddpg import LearnerSettings, MADDPGLearner

from batches import N, OBS, make_batch


def plain_graph_conv(h, weight_self, bias, weight_pool, relu=True):
    z = F.linear(h, weight_self, bias) + F.linear(h.mean(dim=-2, keepdim=True), weight_pool)
    return torch.relu(z) if relu else z


def plain_pic_forward(critic: PICCritic, obs, actions):
    """The PIC critic as ordinary autograd ops: two graph convolutions, pooling, the value head."""
    h = torch.cat([obs, actions], dim=-1)
    for gc in (critic.gc1, critic.gc2):
        h = plain_graph_conv(h, gc.self_linear.weight, gc.self_linear.bias, gc.pool_linear.weight)
    pooled = h.amax(dim=-2) if critic.pool == "max" else h.mean(dim=-2)
    return critic.value(pooled)


def values_and_grads(fn, inputs):
    """fn(*inputs) and the gradient of a fixed random projection of it w.r.t. every input."""
    out = fn(*inputs)
    weights = torch.randn(out.shape, generator=torch.Generator().manual_seed(9), dtype=out.dtype)
    return [out, *torch.autograd.grad((out * weights).sum(), inputs)]


@pytest.mark.parametrize("relu", [True, False])
@pytest.mark.parametrize("shape", [(16, 3, 7), (2, 5, 4, 7), (3, 7)])
def test_graph_conv_matches_its_autograd_form(relu: bool, shape: tuple) -> None:
    g = torch.Generator().manual_seed(0)
    inputs = [torch.randn(shape, generator=g, dtype=torch.float64), torch.randn(6, 7, generator=g, dtype=torch.float64),
              torch.randn(6, generator=g, dtype=torch.float64), torch.randn(6, 7, generator=g, dtype=torch.float64)]
    inputs = [x.requires_grad_(True) for x in inputs]
    fast = values_and_grads(lambda *x: graph_conv(*x, relu=relu), inputs)
    plain = values_and_grads(lambda *x: plain_graph_conv(*x, relu=relu), inputs)
    for a, b in zip(fast, plain):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    assert torch.autograd.gradcheck(lambda *x: graph_conv(*x, relu=relu), inputs)


def test_max_over_agents_matches_amax_ties_included() -> None:
    z = torch.randn(8, 4, 6, dtype=torch.float64)
    z[:4, 2] = z[:4, 0]  # two agents alike: amax splits the gradient between them
    z[0, 3] = z[0, 0]  # and three
    z.requires_grad_(True)
    fast = values_and_grads(max_over_agents, [z])
    plain = values_and_grads(lambda x: x.amax(dim=-2), [z])
    for a, b in zip(fast, plain):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-15)
    assert (fast[1][:4, 0] != 0).any() and torch.equal(fast[1][:4, 0], fast[1][:4, 2])


@pytest.mark.parametrize("pool", ["max", "mean"])
def test_pic_critic_matches_its_autograd_form(pool: str) -> None:
    torch.manual_seed(0)
    critic = PICCritic(N, OBS, 5, hidden=32, pool=pool)
    batch = make_batch(1)
    obs, actions = batch["obs"].requires_grad_(True), batch["actions"].requires_grad_(True)
    inputs = [obs, actions, *critic.parameters()]
    fast = values_and_grads(lambda o, a, *_: critic(o, a), inputs)
    plain = values_and_grads(lambda o, a, *_: plain_pic_forward(critic, o, a), inputs)
    for a, b in zip(fast, plain):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("shape", [(5,), (7, 5), (4, 3, 5)])
def test_action_softmax_is_softmax(shape: tuple) -> None:
    logits = (3 * torch.randn(shape)).requires_grad_(True)
    fast = values_and_grads(action_softmax, [logits])
    plain = values_and_grads(lambda x: F.softmax(x, dim=-1), [logits])
    for a, b in zip(fast, plain):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("shape", [(OBS,), (9, OBS), (9, N, OBS)])
def test_actor_with_in_place_relus_matches_its_layers(shape: tuple) -> None:
    torch.manual_seed(0)
    actor = Actor(OBS, aux_head=True)
    obs = torch.randn(shape)
    params = list(actor.parameters())

    def plain(*_):
        features = obs
        for layer in actor.body:
            features = torch.relu(features) if isinstance(layer, torch.nn.ReLU) else layer(features)
        return torch.cat([actor.head(features), actor.aux(features)], -1)

    fast = values_and_grads(lambda *_: torch.cat(actor.forward_with_aux(obs), -1), params)
    for a, b in zip(fast, values_and_grads(plain, params)):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert actor(obs).shape == shape[:-1] + (5,)


def test_dq_da_leaves_the_critic_untouched() -> None:
    torch.manual_seed(0)
    learner = MADDPGLearner(N, OBS, LearnerSettings(method="rl"))
    batch = make_batch()
    actions = action_softmax(learner.actor(batch["obs"]))
    rl, _ = learner._policy_gradient_surrogate(batch["obs"], actions)
    rl.sum().backward()
    assert all(p.grad is None and p.requires_grad for p in learner.critic.parameters())
    assert all(p.grad is not None for p in learner.actor.parameters())


def plain_learner(learner: MADDPGLearner) -> MADDPGLearner:
    """A copy of ``learner`` whose critics run as plain autograd ops and whose Adams are the
    textbook per-parameter loop."""
    plain = copy.deepcopy(learner)
    for critic in (plain.critic, plain.critic_target):
        critic.forward = types.MethodType(plain_pic_forward, critic)
    for name in ("actor_optim", "critic_optim", "aux_optim"):
        net = {"actor_optim": plain.actor, "critic_optim": plain.critic, "aux_optim": plain.aux_actor}[name]
        if net is not None:
            setattr(plain, name, torch.optim.Adam(net.parameters(), lr=learner.settings.lr, foreach=False))
    return plain


@pytest.mark.parametrize("method", ["rl", "dagger", "bc_rl_static", "advisor"])
def test_one_update_matches_the_plain_update(method: str, monkeypatch) -> None:
    torch.manual_seed(0)
    fast = MADDPGLearner(N, OBS, LearnerSettings(method=method))
    plain = plain_learner(fast)
    batch, critic_batch = make_batch(0, batch=256), make_batch(1, batch=256)
    fast_stats = fast.update(batch, critic_batch)
    monkeypatch.setattr(learner_module, "action_softmax", lambda x: F.softmax(x, dim=-1))
    with kernels.python_loops():  # the actor's Python form too (the compiled networks off)
        plain_stats = plain.update(batch, critic_batch)
    assert fast_stats.keys() == plain_stats.keys()
    for key in fast_stats:
        assert fast_stats[key] == pytest.approx(plain_stats[key], rel=1e-5, abs=1e-7), key
    # the gradients: after the steps, Adam's g / (|g| + eps) turns rounding noise in a gradient
    # that is practically zero into a visible step, so the steps are compared on their own below
    for name in ("actor", "critic", "aux_actor"):
        if getattr(fast, name) is None:
            continue
        for (pname, a), b in zip(getattr(fast, name).named_parameters(), getattr(plain, name).parameters()):
            assert (a.grad is None) == (b.grad is None), f"{name}.{pname}"
            if a.grad is not None:
                torch.testing.assert_close(a.grad, b.grad, rtol=1e-4, atol=1e-7, msg=f"{name}.{pname}.grad")


def test_fused_adam_steps_like_the_textbook_loop() -> None:
    torch.manual_seed(0)
    nets = [PICCritic(N, OBS, 5, hidden=32) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    optims = [learner_module._adam(nets[0].parameters(), 1e-2),
              torch.optim.Adam(nets[1].parameters(), lr=1e-2, foreach=False)]
    g = torch.Generator().manual_seed(1)
    for _ in range(5):
        for a, b in zip(*(net.parameters() for net in nets)):
            a.grad = torch.randn(a.shape, generator=g)
            b.grad = a.grad.clone()
        for optim in optims:
            optim.step()
    for a, b in zip(*(net.parameters() for net in nets)):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)
    assert optims[0].param_groups[0]["fused"]


def test_a_state_saved_by_foreach_adam_resumes_fused() -> None:
    torch.manual_seed(0)
    learner = MADDPGLearner(N, OBS, LearnerSettings(method="advisor"))
    learner.update(make_batch(0))
    state = copy.deepcopy(learner.state_dict())
    for name in ("actor_optim", "critic_optim", "aux_optim"):  # as the earlier code wrote them
        for group in state[name]["param_groups"]:
            group.update(foreach=True, fused=None)
    resumed = MADDPGLearner(N, OBS, LearnerSettings(method="advisor"))
    resumed.load_state_dict(state)
    for optim in (resumed.actor_optim, resumed.critic_optim, resumed.aux_optim):
        assert all(g["fused"] and not g["foreach"] for g in optim.param_groups)
    learner.update(make_batch(1))
    resumed.update(make_batch(1))
    for a, b in zip(learner.actor.parameters(), resumed.actor.parameters()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
