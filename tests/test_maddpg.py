"""Critics, replay buffer and the MADDPG learner, checked on small hand-made batches."""

import copy

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from coopnav_advisor.actors import Actor, gumbel_softmax_sample
from coopnav_advisor.critics import MLPCritic, PICCritic
from coopnav_advisor.maddpg import LearnerSettings, MADDPGLearner, ReplayBuffer


def random_batch(batch=32, n=3, obs_dim=14, seed=0, reward_scale=1.0):
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(batch, n, obs_dim, generator=g),
        "next_obs": torch.randn(batch, n, obs_dim, generator=g),
        "teacher_obs": torch.randn(batch, n, 14, generator=g),
        "teacher_probs": torch.softmax(torch.randn(batch, n, 5, generator=g), -1),
        "actions": torch.softmax(torch.randn(batch, n, 5, generator=g), -1),
        "reward": reward_scale * torch.randn(batch, generator=g),
    }


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 6), pool=st.sampled_from(["max", "mean"]))
def test_pic_critic_is_permutation_invariant(seed, n, pool):
    torch.manual_seed(seed)
    critic = PICCritic(n, 14, 5, hidden=32, pool=pool)
    obs, act = torch.randn(8, n, 14), torch.rand(8, n, 5)
    perm = torch.randperm(n)
    torch.testing.assert_close(critic(obs, act), critic(obs[:, perm], act[:, perm]), rtol=1e-5, atol=1e-5)


def test_mlp_critic_is_not_permutation_invariant():
    torch.manual_seed(0)
    critic = MLPCritic(3, 14, 5)
    obs, act = torch.randn(8, 3, 14), torch.rand(8, 3, 5)
    perm = torch.tensor([2, 0, 1])
    assert not torch.allclose(critic(obs, act), critic(obs[:, perm], act[:, perm]), atol=1e-4)


def test_pic_critic_depends_on_each_agent():
    # Invariance must not come from ignoring agents: changing one agent's action changes Q.
    torch.manual_seed(0)
    critic = PICCritic(3, 14, 5)
    obs, act = torch.randn(4, 3, 14), torch.rand(4, 3, 5)
    changed = act.clone()
    changed[:, 1] = torch.rand(4, 5)
    assert not torch.allclose(critic(obs, act), critic(obs, changed))


def test_critic_shapes():
    for critic in (PICCritic(3, 14, 5), MLPCritic(3, 14, 5)):
        assert critic(torch.randn(7, 3, 14), torch.rand(7, 3, 5)).shape == (7, 1)


def test_replay_buffer_wraps_around_and_samples_only_filled_slots():
    buf = ReplayBuffer(capacity=10, num_agents=3, obs_dim=4, teacher_obs_dim=14, seed=0)

    def chunk(start, k):
        ids = np.arange(start, start + k, dtype=np.float32)
        return dict(obs=np.broadcast_to(ids[:, None, None], (k, 3, 4)).copy(),
                    next_obs=np.zeros((k, 3, 4)), teacher_obs=np.zeros((k, 3, 14)),
                    teacher_probs=np.zeros((k, 3, 5)), actions=np.zeros((k, 3, 5)), reward=ids)

    buf.add(**chunk(0, 4))
    assert len(buf) == 4
    assert set(buf.sample(500)["reward"].tolist()) == {0.0, 1.0, 2.0, 3.0}
    buf.add(**chunk(4, 8))  # 12 transitions into 10 slots: 10 and 11 overwrite slots 0 and 1
    assert len(buf) == 10 and buf.position == 2
    assert buf.fields["reward"].tolist() == [10, 11, 2, 3, 4, 5, 6, 7, 8, 9]
    sample = buf.sample(2000)
    assert set(sample["reward"].tolist()) == set(range(2, 12))
    # Fields of one transition stay together.
    assert np.all(sample["obs"][:, 0, 0] == sample["reward"])


def test_replay_buffer_rejects_missing_fields():
    buf = ReplayBuffer(capacity=4, num_agents=3, obs_dim=4, teacher_obs_dim=14)
    with pytest.raises(ValueError, match="missing fields"):
        buf.add(obs=np.zeros((1, 3, 4)), reward=np.zeros(1))


def test_update_moves_critic_toward_td_target_and_targets_by_tau():
    torch.manual_seed(0)
    learner = MADDPGLearner(3, 14, LearnerSettings(method="rl", lr=1e-3, tau=0.01))
    batch = random_batch()
    old_target = copy.deepcopy(learner.critic_target.state_dict())
    old_actor_target = copy.deepcopy(learner.actor_target.state_dict())

    torch.manual_seed(1)
    loss_before, target = learner.critic_loss(batch)
    torch.manual_seed(1)
    learner.update(batch)
    q_after = learner.critic(batch["obs"], batch["actions"]).squeeze(-1)
    loss_after = torch.nn.functional.mse_loss(q_after, target)
    assert loss_after < loss_before

    for name, new_online in learner.critic.state_dict().items():
        expected = 0.99 * old_target[name] + 0.01 * new_online
        torch.testing.assert_close(learner.critic_target.state_dict()[name], expected)
    for name, new_online in learner.actor.state_dict().items():
        expected = 0.99 * old_actor_target[name] + 0.01 * new_online
        torch.testing.assert_close(learner.actor_target.state_dict()[name], expected)


def test_gradient_clipping_applies_on_every_update():
    torch.manual_seed(0)
    learner = MADDPGLearner(3, 14, LearnerSettings(method="rl", grad_clip=0.5))
    for seed in range(3):
        stats = learner.update(random_batch(seed=seed, reward_scale=100.0))
        assert stats["critic_grad_norm"] > 0.5  # large rewards: the raw gradient is large ...
        for net in (learner.critic, learner.actor):  # ... yet what the optimiser used is clipped
            norm = torch.norm(torch.stack([p.grad.norm() for p in net.parameters() if p.grad is not None]))
            assert norm <= 0.5 + 1e-4


def test_policy_gradient_surrogate_has_the_gradient_of_minus_q():
    torch.manual_seed(0)
    learner = MADDPGLearner(3, 14, LearnerSettings(method="rl"))
    obs = torch.randn(16, 3, 14)
    noise_seed = 7

    torch.manual_seed(noise_seed)
    actions = gumbel_softmax_sample(learner.actor(obs))
    direct = -learner.critic(obs, actions).mean()
    direct_grads = torch.autograd.grad(direct, list(learner.actor.parameters()))

    torch.manual_seed(noise_seed)
    actions = gumbel_softmax_sample(learner.actor(obs))
    surrogate, _ = learner._policy_gradient_surrogate(obs, actions)
    surrogate_grads = torch.autograd.grad(surrogate.sum(-1).mean(), list(learner.actor.parameters()))
    for a, b in zip(direct_grads, surrogate_grads):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_actor_shapes_and_aux_head():
    actor = Actor(14, aux_head=True)
    logits, aux = actor.forward_with_aux(torch.randn(5, 3, 14))
    assert logits.shape == aux.shape == (5, 3, 5)
    assert not any(k.startswith("aux.") for k in actor.main_state_dict())
    with pytest.raises(RuntimeError, match="auxiliary head"):
        Actor(14).forward_with_aux(torch.randn(1, 14))


def test_gumbel_softmax_sample_is_a_distribution_and_follows_the_logits():
    logits = torch.tensor([[3.0, 0.0, 0.0, 0.0, 0.0]]).expand(20000, 5)
    sample = gumbel_softmax_sample(logits, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(sample.sum(-1), torch.ones(20000))
    # argmax of logits + Gumbel noise is a sample of softmax(logits).
    frequency = (sample.argmax(-1) == 0).float().mean().item()
    expected = np.exp(3) / (np.exp(3) + 4)
    assert abs(frequency - expected) < 0.02


def released_graph_net(x, layers, value, n):
    """The released critic's forward, transcribed loop by loop (agents as a Python list)."""
    for neighbours, own in layers:
        rows = []
        for i in range(n):
            others = sum(neighbours(x[:, j]) for j in range(n) if j != i) / n  # A = (1 - I) / n
            rows.append((torch.relu(others) + torch.relu(own(x[:, i]))) / n)
        x = torch.stack(rows, dim=1)
    return value(x.max(dim=1).values)


def test_released_pic_critic_matches_the_released_forward_and_is_invariant():
    from coopnav_advisor.critics import ReleasedPICCritic, make_critic

    torch.manual_seed(0)
    critic = make_critic("pic_released", 3, 14, 5)
    assert isinstance(critic, ReleasedPICCritic)
    obs, act = torch.randn(16, 3, 14), torch.rand(16, 3, 5)
    layers = [(critic.gc1.neighbours, critic.gc1.own), (critic.gc2.neighbours, critic.gc2.own)]
    expected = released_graph_net(torch.cat([obs, act], -1), layers, critic.value, 3)
    torch.testing.assert_close(critic(obs, act), expected, rtol=1e-5, atol=1e-6)
    perm = torch.tensor([2, 0, 1])
    torch.testing.assert_close(critic(obs, act), critic(obs[:, perm], act[:, perm]), rtol=1e-5, atol=1e-6)
    # a different function from this project's PIC critic with the same layer sizes
    assert sum(p.numel() for p in critic.parameters()) > sum(p.numel() for p in PICCritic(3, 14, 5).parameters())
    with pytest.raises(ValueError, match="critic must be one of"):
        make_critic("gcn", 3, 14, 5)
