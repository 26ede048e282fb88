"""The MADDPG update, term by term: TD target, gradient routing, lr schedules and resuming.

Each test recomputes by hand what the learner should do and compares; none only checks a range.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from coopnav_advisor.maddpg import LearnerSettings, MADDPGLearner, ReplayBuffer
from coopnav_advisor.maddpg.learner import PROJECT_V1_SETTINGS
from coopnav_advisor.maddpg.train import METRIC_FIELDS, TrainConfig, _evaluate_and_save, _restore
from coopnav_advisor.runs import RunDirectory

from batches import N, OBS, make_batch

B = 64


def perturb(module: torch.nn.Module, seed: int, scale: float = 0.1) -> None:
    """Move every parameter: online and target networks must differ for the test to mean anything."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g))


def gumbel(shape, seed: int) -> torch.Tensor:
    """The Gumbel noise gumbel_softmax_sample draws after torch.manual_seed(seed)."""
    torch.manual_seed(seed)
    u = torch.rand(shape)
    return -torch.log(-torch.log(u))


def grads(loss: torch.Tensor, params) -> list[torch.Tensor]:
    return list(torch.autograd.grad(loss, list(params), retain_graph=True, allow_unused=True))


# ------------------------------------------------------------------ the TD target
@pytest.mark.parametrize("overrides, online, noise", [
    ({}, True, False),  # the defaults: the released code's online actor, no noise
    ({"td_actor": "target", "update_noise": True}, False, True),  # this project's earlier choice
    ({"td_actor": "target", "update_noise": False}, False, False),
])
def test_td_target_computed_by_hand(overrides: dict, online: bool, noise: bool) -> None:
    torch.manual_seed(0)
    learner = MADDPGLearner(N, OBS, LearnerSettings(method="rl", gamma=0.95, **overrides))
    perturb(learner.actor_target, 1)  # online and target actors differ, as during training
    perturb(learner.critic_target, 2)
    batch = make_batch()

    torch.manual_seed(5)
    loss, target = learner.critic_loss(batch)

    with torch.no_grad():
        actor = learner.actor if online else learner.actor_target
        logits = actor(batch["next_obs"])
        next_actions = F.softmax(logits + (gumbel(logits.shape, 5) if noise else 0), dim=-1)
        next_q = learner.critic_target(batch["next_obs"], next_actions)[:, 0]
        expected = batch["reward"] + 0.95 * next_q
        q = learner.critic(batch["obs"], batch["actions"])[:, 0]
    torch.testing.assert_close(target, expected)
    torch.testing.assert_close(loss, ((q - expected) ** 2).mean())
    # the other actor gives another target: the test can tell which one was used
    with torch.no_grad():
        other = learner.actor_target if online else learner.actor
        other_target = batch["reward"] + 0.95 * learner.critic_target(
            batch["next_obs"], F.softmax(other(batch["next_obs"]), -1))[:, 0]
    assert not torch.allclose(other_target, expected, atol=1e-3)


# ------------------------------------------------------------------ which terms reach which parameters
def hand_terms(learner: MADDPGLearner, batch: dict, noise_seed: int) -> dict[str, torch.Tensor]:
    """Per-term actor losses, recomputed from the definitions in the learner's docstring."""
    settings = learner.settings
    obs = batch["obs"]
    features = learner.actor.body(obs)
    logits = learner.actor.head(features)
    probs = F.softmax(logits, dim=-1)
    terms = {"imitation": ((probs - batch["teacher_probs"]) ** 2).sum(-1),  # (B, N)
             "penalty": settings.logit_penalty * logits.pow(2).mean()}
    noise = gumbel(logits.shape, noise_seed) if settings.update_noise else 0.0
    actions = F.softmax(logits + noise, dim=-1)
    # -Q through every agent's action at once, split per agent via dQ/da_i . a_i
    probe = actions.detach().requires_grad_(True)
    (dq,) = torch.autograd.grad(learner.critic(obs, probe).sum(), probe)
    terms["rl"] = -(dq * actions).sum(-1)  # (B, N)
    if learner.actor.has_aux_head:
        aux_logits = learner.actor.aux(features)
    elif learner.aux_actor is not None:
        with torch.no_grad():
            aux_logits = learner.aux_actor(obs)
    else:
        return terms
    terms["aux"] = ((F.softmax(aux_logits, -1) - batch["teacher_probs"]) ** 2).sum(-1)
    return terms


def expected_actor_loss(learner: MADDPGLearner, terms: dict) -> torch.Tensor:
    """The actor loss of the released code (defaults) or of this project's earlier choices."""
    settings = learner.settings
    agents = (lambda x: x.mean(-1)) if settings.imitation_reduction == "mean" else (lambda x: x.sum(-1))
    if learner.method == "rl":
        return terms["rl"].sum(-1).mean() + terms["penalty"]
    if learner.method == "dagger":  # imitation only: no RL, no logit penalty
        return agents(terms["imitation"]).mean()
    if learner.method == "bc_rl_static":
        w = torch.full_like(terms["imitation"], 0.5)
    else:
        w = torch.exp(-settings.alpha * terms["aux"].detach())
    loss = agents(w * terms["imitation"]).mean()
    if settings.rl_weighting == "batch_mean":
        loss = loss + (1 - w).mean() * (terms["rl"].sum(-1).mean() + terms["penalty"])
    else:
        loss = loss + ((1 - w) * terms["rl"]).sum(-1).mean() + terms["penalty"]
    if learner.actor.has_aux_head:
        loss = loss + agents(terms["aux"]).mean()
    return loss


def learner_loss(learner: MADDPGLearner, batch: dict, noise_seed: int) -> torch.Tensor:
    # the learner draws its Gumbel noise for the RL term right after its forward pass
    torch.manual_seed(noise_seed)
    loss, _ = learner.actor_loss(batch)
    return loss


SETTINGS = {"released": {}, "project_v1": {k: v for k, v in PROJECT_V1_SETTINGS.items() if k != "alpha"}}


@pytest.mark.parametrize("kind", list(SETTINGS))
@pytest.mark.parametrize("method", ["rl", "dagger", "bc_rl_static", "advisor"])
def test_actor_gradients_come_from_the_right_terms(method: str, kind: str) -> None:
    torch.manual_seed(0)
    learner = MADDPGLearner(N, OBS, LearnerSettings(method=method, alpha=3.0, **SETTINGS[kind]))
    perturb(learner.actor, 3, scale=0.3)  # a non-uniform policy, so that every term is non-zero
    if learner.aux_actor is not None:
        perturb(learner.aux_actor, 5, scale=0.3)
    batch = make_batch(1)
    params = dict(learner.actor.named_parameters())
    got = dict(zip(params, grads(learner_loss(learner, batch, 9), params.values())))
    terms = hand_terms(learner, batch, 9)
    expected = expected_actor_loss(learner, terms)
    want = dict(zip(params, grads(expected, params.values())))
    for name in params:
        torch.testing.assert_close(got[name], want[name], rtol=1e-4, atol=1e-7, msg=name)

    if learner.actor.has_aux_head:
        # the auxiliary head learns from its own imitation term only ...
        aux_only = grads(terms["aux"].sum(-1).mean(), [params["aux.weight"], params["aux.bias"]])
        torch.testing.assert_close(got["aux.weight"], aux_only[0])
        torch.testing.assert_close(got["aux.bias"], aux_only[1])
        # ... and the main head gets nothing from that term
        without_aux = grads(expected - terms["aux"].sum(-1).mean(), [params["head.weight"]])
        torch.testing.assert_close(got["head.weight"], without_aux[0])
    if learner.aux_actor is not None:
        # the separate auxiliary network gets no gradient from the actor's loss
        learner_loss(learner, batch, 9).backward()
        assert all(p.grad is None for p in learner.aux_actor.parameters())
    if method == "dagger":
        # and DAgger's critic is never trained
        before = [p.clone() for p in learner.critic.parameters()]
        learner.update(batch)
        assert all(torch.equal(a, b) for a, b in zip(before, learner.critic.parameters()))
        assert not learner.critic_optim.state


def test_logit_penalty_is_what_separates_rl_from_its_surrogate() -> None:
    """The penalty term is present (RL methods) and has the size the settings give it."""
    torch.manual_seed(0)
    with_penalty = MADDPGLearner(N, OBS, LearnerSettings(method="rl", logit_penalty=0.5))
    without = MADDPGLearner(N, OBS, LearnerSettings(method="rl", logit_penalty=0.0))
    perturb(with_penalty.actor, 4, 0.3)
    without.actor.load_state_dict(with_penalty.actor.state_dict())
    without.critic.load_state_dict(with_penalty.critic.state_dict())
    batch = make_batch(2)
    difference = learner_loss(with_penalty, batch, 1) - learner_loss(without, batch, 1)
    logits = with_penalty.actor(batch["obs"])
    torch.testing.assert_close(difference, 0.5 * logits.pow(2).mean())


# ------------------------------------------------------------------ learning-rate schedules
def test_lr_schedule_step_by_step() -> None:
    """Constant for the first half of the updates, then linear to 0 (RL and DAgger)."""
    for method in ("rl", "dagger"):
        learner = MADDPGLearner(N, OBS, LearnerSettings(method=method, lr=1e-2), total_updates=10,
                                lr_decay=True)
        seen = []
        for step in range(10):
            learner.update(make_batch(step))
            seen.append(learner.lr)
        np.testing.assert_allclose(seen, 1e-2 * np.array([1, 1, 1, 1, 1, 0.8, 0.6, 0.4, 0.2, 0.0]),
                                   atol=1e-12)
        if method == "rl":
            assert learner.critic_optim.param_groups[0]["lr"] == pytest.approx(0.0, abs=1e-12)


def test_fixed_lr_stays_fixed() -> None:
    learner = MADDPGLearner(N, OBS, LearnerSettings(method="advisor", lr=5e-3), total_updates=4)
    for step in range(4):
        learner.update(make_batch(step))
        assert learner.lr == 5e-3 and learner.critic_optim.param_groups[0]["lr"] == 5e-3


# ------------------------------------------------------------------ resuming
def tensors_equal(a, b, path: str = "") -> None:
    """Recursively: every tensor, number and list in ``a`` equals the one in ``b``."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), path
    elif isinstance(a, dict):
        assert set(a) == set(b), path
        for key in a:
            tensors_equal(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            tensors_equal(x, y, f"{path}/{i}")
    else:
        assert a == b, path


@pytest.mark.parametrize("method", ["rl", "advisor"])
def test_resume_restores_every_network_and_optimiser_tensor(tmp_path, method: str) -> None:
    config = TrainConfig(method=method, visibility=1.6, steps=2000, num_envs=20, batch_size=32,
                         warmup=100, eval_episodes=2, torch_threads=1).resolved()
    from coopnav_advisor.envs import BatchedCoopNav

    def fresh():
        env = BatchedCoopNav(num_envs=20, visibility=1.6, seed=0)
        learner = MADDPGLearner(N, OBS, LearnerSettings(method=method, lr=config.lr),
                                total_updates=config.total_updates, lr_decay=True)
        return env, learner, ReplayBuffer(100, N, OBS, OBS, seed=1), np.random.default_rng(2)

    env, learner, buffer, rng = fresh()
    for step in range(5):  # optimiser moments, step counts and scheduler state all non-trivial
        learner.update(make_batch(step))
    env.reset()
    counters = {"step": 1000, "episodes": 40, "updates": 5, "wall_time": 1.5, "next_eval": 1500}
    _evaluate_and_save(config, tmp_path, learner, env, buffer, rng, counters, {},
                       RunDirectory(tmp_path).log("metrics.csv", METRIC_FIELDS))
    saved_state = learner.state_dict()
    saved_rngs = (env.np_random.bit_generator.state, rng.bit_generator.state, buffer.rng.bit_generator.state)

    env2, learner2, buffer2, rng2 = fresh()
    restored_counters = _restore(tmp_path, learner2, env2, buffer2, rng2)
    tensors_equal(saved_state, learner2.state_dict())
    assert restored_counters == counters
    assert (env2.np_random.bit_generator.state, rng2.bit_generator.state,
            buffer2.rng.bit_generator.state) == saved_rngs
    # and the restored learner continues exactly as the original would
    torch.manual_seed(11)
    learner.update(make_batch(99))
    torch.manual_seed(11)
    learner2.update(make_batch(99))
    tensors_equal(learner.state_dict(), learner2.state_dict())
