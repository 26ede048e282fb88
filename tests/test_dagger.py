"""DAgger: the beta schedule and the executed mix of teacher and student actions."""

import numpy as np
import pytest
import torch

from coopnav_advisor.actors import Actor, gumbel_softmax_sample
from coopnav_advisor.envs import BatchedCoopNav
from coopnav_advisor.maddpg.buffer import ReplayBuffer
from coopnav_advisor.maddpg.learner import LearnerSettings, MADDPGLearner
from coopnav_advisor.maddpg.train import TrainConfig, _collect_step, dagger_beta


def test_beta_decays_geometrically_per_episode():
    config = TrainConfig(method="dagger").resolved()
    assert dagger_beta(config, 0) == 1.0
    assert dagger_beta(config, 60_000) == pytest.approx(0.99995 ** 60_000)
    assert dagger_beta(config, 60_000) == pytest.approx(np.exp(-3.0), rel=1e-3)
    assert dagger_beta(TrainConfig(method="advisor").resolved(), 0) == 0.0  # only DAgger mixes


def confident_teacher(action: int) -> Actor:
    teacher = Actor(14)
    with torch.no_grad():
        teacher.head.weight.zero_()
        teacher.head.bias.fill_(-50.0)
        teacher.head.bias[action] = 50.0
    return teacher.eval()


@pytest.mark.parametrize("episodes", [0, 13_863, 200_000])
def test_executed_action_is_the_blend_by_default(episodes):
    """Released code: the executed action is beta * a_teacher + (1 - beta) * a_student, both
    Gumbel-softmax samples (each agent's own, every step)."""
    config = TrainConfig(method="dagger", num_envs=100, visibility=1.6).resolved()
    assert config.dagger_mix == "blend"
    env = BatchedCoopNav(num_envs=100, visibility=1.6, seed=0)
    torch.manual_seed(0)
    learner = MADDPGLearner(3, 14, LearnerSettings(method="dagger"))
    teacher = confident_teacher(2)
    buffer = ReplayBuffer(1000, 3, 14, 14)
    obs, teacher_obs = env.reset()
    torch.manual_seed(1)
    _collect_step(config, env, learner, teacher, buffer, obs, teacher_obs,
                  {"step": 0, "episodes": episodes}, np.random.default_rng(0))
    # the same draws by hand: the student's sample first, then the teacher's
    torch.manual_seed(1)
    with torch.no_grad():
        student = gumbel_softmax_sample(learner.actor(torch.from_numpy(obs)))
        teacher_sample = gumbel_softmax_sample(teacher(torch.from_numpy(teacher_obs)))
    beta = 0.99995 ** episodes
    expected = beta * teacher_sample + (1 - beta) * student
    np.testing.assert_allclose(buffer.fields["actions"][:100], expected.numpy(), atol=1e-6)
    if 0.1 < beta < 0.9:  # a real blend: no agent executes the teacher (1.0) or itself alone
        plus_x = buffer.fields["actions"][:100, :, 2]
        assert np.all(plus_x > beta) and np.all(plus_x < 1 - 1e-3)


@pytest.mark.parametrize("episodes, expected_share", [(0, 1.0), (13_863, 0.5), (200_000, 0.0)])
def test_switch_mix_executes_the_teacher_with_probability_beta(episodes, expected_share):
    torch.manual_seed(0)
    config = TrainConfig(method="dagger", num_envs=100, visibility=1.6, dagger_mix="switch").resolved()
    env = BatchedCoopNav(num_envs=100, visibility=1.6, seed=0)
    learner = MADDPGLearner(3, 14, LearnerSettings(method="dagger"))
    buffer = ReplayBuffer(1000, 3, 14, 14)
    obs, teacher_obs = env.reset()
    counters = {"step": 0, "episodes": episodes}
    _collect_step(config, env, learner, confident_teacher(2), buffer, obs, teacher_obs, counters,
                  np.random.default_rng(0))
    actions = buffer.fields["actions"][:100]
    from_teacher = actions[..., 2] > 0.999  # the student's near-uniform policy never gives this
    assert from_teacher.mean() == pytest.approx(expected_share, abs=0.06)
    # The teacher's probabilities are stored for every transition, whoever acted.
    assert np.allclose(buffer.fields["teacher_probs"][:100, :, 2], 1.0)
