"""The defaults are the paper's released code (IouJenLiu/advisor_mpe, maddpg/); one test per
default that changes results, each failing under this project's earlier choice.

(The per-term actor losses under both choices are in test_maddpg_updates.py, the DAgger blend in
test_dagger.py.)
"""

from __future__ import annotations

import copy
import csv
import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from coopnav_advisor.actors import action_softmax
from coopnav_advisor.maddpg import LearnerSettings, MADDPGLearner, ReplayBuffer, TrainConfig, train
from coopnav_advisor.maddpg.learner import PROJECT_V1_SETTINGS, soft_update
from coopnav_advisor.maddpg.train import PROJECT_V1_CONFIG

from batches import N, OBS, make_batch

def test_defaults_are_the_released_ones_and_old_configs_keep_theirs() -> None:
    config = TrainConfig()
    assert (config.alpha, config.lr_schedule, config.dagger_mix, config.critic_batch) == (
        0.4, "linear", "blend", "separate")
    settings = config.learner_settings()
    assert (settings.imitation_reduction, settings.rl_weighting, settings.aux_policy,
            settings.update_noise, settings.td_actor, settings.critic_target_updates,
            settings.update_order, settings.clip_imitation_grad) == (
        "mean", "batch_mean", "network", False, "online", 2, "actor_first", False)
    # a config.json written before these fields existed resumes with the choices it was trained with
    old = {k: v for k, v in TrainConfig(alpha=0.01).to_json().items() if k not in PROJECT_V1_CONFIG}
    old["alpha"] = 0.01
    restored = TrainConfig.from_run_json(old)
    assert {k: getattr(restored, k) for k in PROJECT_V1_CONFIG} == PROJECT_V1_CONFIG
    # a partial dict read as a config (not a run's) takes today's defaults
    assert TrainConfig.from_json({"visibility": 1.6}).imitation_reduction == "mean"


def test_advisor_weight_uses_alpha_0_4() -> None:
    torch.manual_seed(0)
    learner = MADDPGLearner(N, OBS, LearnerSettings(method="advisor"))
    batch = make_batch()
    _, stats = learner.actor_loss(batch)
    with torch.no_grad():
        aux = F.softmax(learner.aux_actor(batch["obs"]), -1)
        d = ((aux - batch["teacher_probs"]) ** 2).sum(-1)
    assert stats["advisor_weight"] == pytest.approx(torch.exp(-0.4 * d).mean().item(), rel=1e-6)
    assert stats["advisor_weight"] < 0.95  # with alpha 0.01 it would be above 0.98


def test_lr_falls_linearly_from_the_first_episode() -> None:
    """Released: after episode i the lr is lr0 * (1 - i / E); batches start at their first episode."""
    for method, lr0 in (("rl", 1e-2), ("dagger", 1e-2)):
        learner = MADDPGLearner(N, OBS, LearnerSettings(method=method, lr=lr0), lr_decay=True,
                                lr_schedule="linear", total_episodes=1000)
        seen = []
        for episodes_done in (0, 1, 2, 100, 500, 999, 1000, 1001):
            learner.begin_episodes(episodes_done)
            seen.append(learner.lr)
        expected = lr0 * np.array([1, 1, 999 / 1000, 901 / 1000, 501 / 1000, 2 / 1000, 1 / 1000, 0])
        np.testing.assert_allclose(seen, expected, rtol=1e-12, atol=1e-15)
        if method == "rl":
            assert learner.critic_optim.param_groups[0]["lr"] == learner.lr
        learner.update(make_batch())  # updates do not move it: the schedule is per episode
        assert learner.lr == seen[-1]


def test_training_loop_applies_the_linear_schedule(tmp_path) -> None:
    config = TrainConfig(method="rl", steps=2000, num_envs=20, batch_size=64, warmup=200,
                         eval_every=1000, eval_episodes=2, torch_threads=1)
    run = train(config, tmp_path / "run", progress=False)
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    episodes = [int(r["episodes"]) for r in rows]
    assert episodes == [0, 40, 80]
    # each evaluation reports the lr of the batch of episodes that just ended (20 at a time)
    expected = [1e-2] + [1e-2 * (1 - (e - 20 - 1) / 80) for e in episodes[1:]]
    np.testing.assert_allclose([float(r["lr"]) for r in rows], expected, rtol=1e-9)


def test_auxiliary_policy_is_its_own_network_trained_on_its_own_loss() -> None:
    torch.manual_seed(0)
    learner = MADDPGLearner(N, OBS, LearnerSettings(method="advisor"))
    assert not learner.actor.has_aux_head and learner.aux_actor is not None
    assert not set(map(id, learner.aux_actor.parameters())) & set(map(id, learner.actor.parameters()))
    mirror = copy.deepcopy(learner.aux_actor)
    optim = torch.optim.Adam(mirror.parameters(), lr=learner.settings.lr)
    batch = make_batch(3)
    for _ in range(3):  # the released update_actor_imitation: plain Adam, no clipping
        learner.update(batch)
        # the learner's softmax (F.softmax to rounding, see test_fast_ops.py): Adam's steps would
        # carry a one-ulp difference past this tolerance
        loss = ((action_softmax(mirror(batch["obs"])) - batch["teacher_probs"]) ** 2).sum(-1).mean()
        optim.zero_grad()
        loss.backward()
        optim.step()
    for a, b in zip(learner.aux_actor.parameters(), mirror.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)


def test_update_order_and_two_target_critic_updates() -> None:
    """Released: actor step, soft updates of both targets, critic step on its own batch, another
    soft update of the target critic."""
    torch.manual_seed(0)
    learner = MADDPGLearner(N, OBS, LearnerSettings(method="rl", tau=0.1))
    with torch.no_grad():  # a target critic that lags the critic, as during training
        for p in learner.critic_target.parameters():
            p.add_(0.1 * torch.randn(p.shape))
    actor_batch, critic_batch = make_batch(1), make_batch(2)
    before = {"critic": copy.deepcopy(learner.critic), "target": copy.deepcopy(learner.critic_target)}
    learner_copy = copy.deepcopy(learner)

    torch.manual_seed(4)
    learner.update(actor_batch, critic_batch)

    # by hand on the copy: the actor first, then the critic on the other batch
    torch.manual_seed(4)
    learner_copy._update_actor(actor_batch)
    expected_target = copy.deepcopy(before["target"])
    soft_update(expected_target, before["critic"], 0.1)  # first soft update: the critic before its step
    learner_copy.critic_target.load_state_dict(expected_target.state_dict())
    learner_copy._update_critic(critic_batch)  # its TD target uses the already-updated actor
    soft_update(expected_target, learner_copy.critic, 0.1)
    for a, b in zip(learner.critic.parameters(), learner_copy.critic.parameters()):
        torch.testing.assert_close(a, b)
    for a, b in zip(learner.critic_target.parameters(), expected_target.parameters()):
        torch.testing.assert_close(a, b)
    # one soft update only (this project's earlier choice) gives another target critic
    single = copy.deepcopy(before["target"])
    soft_update(single, learner_copy.critic, 0.1)
    assert not all(torch.allclose(a, b) for a, b in zip(single.parameters(), expected_target.parameters()))


def test_training_loop_samples_a_separate_critic_batch(tmp_path, monkeypatch) -> None:
    calls = []
    original = ReplayBuffer.sample

    def counting(self, batch_size):
        calls.append(batch_size)
        return original(self, batch_size)

    monkeypatch.setattr(ReplayBuffer, "sample", counting)
    config = TrainConfig(method="rl", steps=1000, num_envs=20, batch_size=32, warmup=200,
                         eval_every=1000, eval_episodes=2, torch_threads=1)
    run = train(config, tmp_path / "run", progress=False)
    updates = int(list(csv.DictReader(open(run / "metrics.csv")))[-1]["updates"])
    assert updates > 0 and len(calls) == 2 * updates


def test_dagger_gradient_is_not_clipped() -> None:
    torch.manual_seed(0)
    learner = MADDPGLearner(N, OBS, LearnerSettings(method="dagger", grad_clip=1e-4))
    mirrors = {}
    for clip in (False, True):
        net = copy.deepcopy(learner.actor)
        mirrors[clip] = (net, torch.optim.Adam(net.parameters(), lr=learner.settings.lr))
    for step in range(4):
        batch = make_batch(step)
        batch["teacher_probs"] = batch["teacher_probs"] ** (step + 1)  # changing gradient sizes
        batch["teacher_probs"] /= batch["teacher_probs"].sum(-1, keepdim=True)
        learner.update(batch)
        for clip, (net, optim) in mirrors.items():
            # the learner's softmax (F.softmax to rounding, see test_fast_ops.py): Adam's steps would
            # carry a one-ulp difference past this tolerance
            loss = ((action_softmax(net(batch["obs"])) - batch["teacher_probs"]) ** 2).sum(-1).mean()
            optim.zero_grad()
            loss.backward()
            if clip:
                torch.nn.utils.clip_grad_norm_(net.parameters(), 1e-4)
            optim.step()
    for a, b in zip(learner.actor.parameters(), mirrors[False][0].parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
    # clipping would have given other weights: the test can tell the two apart
    assert not all(torch.allclose(a, b, atol=1e-6) for a, b in
                   zip(mirrors[True][0].parameters(), mirrors[False][0].parameters()))


def test_project_v1_settings_reproduce_the_earlier_update() -> None:
    """The earlier choices stay available: critic first, on the same batch, one target update."""
    settings = LearnerSettings(method="rl", **{k: v for k, v in PROJECT_V1_SETTINGS.items() if k != "alpha"})
    torch.manual_seed(0)
    learner = MADDPGLearner(N, OBS, settings)
    reference = copy.deepcopy(learner)
    batch = make_batch(7)
    torch.manual_seed(1)
    learner.update(batch)
    torch.manual_seed(1)
    reference._update_critic(batch)
    reference._update_actor(batch)
    soft_update(reference.actor_target, reference.actor, settings.tau)
    soft_update(reference.critic_target, reference.critic, settings.tau)
    for net in ("actor", "critic", "actor_target", "critic_target"):
        for a, b in zip(getattr(learner, net).parameters(), getattr(reference, net).parameters()):
            torch.testing.assert_close(a, b)
    assert json.dumps(PROJECT_V1_SETTINGS)  # plain values: they go into config.json


def test_aux_forward_reused_by_its_update_gives_identical_results() -> None:
    """The actor loss's forward of the auxiliary network serves its update too (one forward
    less per ADVISOR update): bit for bit what a second forward gives."""
    torch.manual_seed(0)
    learner = MADDPGLearner(N, OBS, LearnerSettings(method="advisor"))
    reference = copy.deepcopy(learner)
    update_aux = reference._update_aux

    def with_second_forward(batch):
        reference._aux_distance = None  # drop the cached forward: aux_loss recomputes it
        return update_aux(batch)

    reference._update_aux = with_second_forward
    for step in range(4):
        batch, critic_batch = make_batch(step), make_batch(100 + step)
        torch.manual_seed(step)
        learner.update(batch, critic_batch)
        torch.manual_seed(step)
        reference.update(batch, critic_batch)
    for name, tensor in learner.state_dict()["aux_actor"].items():
        assert torch.equal(tensor, reference.state_dict()["aux_actor"][name]), name
    for name, tensor in learner.actor.state_dict().items():
        assert torch.equal(tensor, reference.actor.state_dict()[name]), name
