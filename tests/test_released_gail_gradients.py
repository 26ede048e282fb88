"""Our MiniGrid GAIL losses against the released code's, number for number.

``scripts/released_gail_fixture.py`` ran allenai/advisor's ``GAILDiscriminatorLoss`` (with
``MiniGridDiscriminatorRNN``) and ``GAILPPO`` (with AllenAct's ``MiniGridSimpleConvRNN``, LSTM,
``LinearActorCritic``) on the case of ``released_gail_case.make_case``; the fixture holds their
losses, parts and, per parameter, the gradient's norm and its projections on fixed random
directions. Here the same weights go into our ``Discriminator`` and ``MiniGridActorCritic`` and the
same batches through ``discriminator_loss`` and the GAIL update's ``_ppo_loss``: every number must
agree to float rounding.

The gradient penalty mixes the two batches with weights drawn by ``torch.rand``; on both sides
``torch.rand`` is replaced, for the loss's duration, by a function returning the case's ``mix``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from coopnav_advisor.ppo import gail as gail_module
from coopnav_advisor.ppo.demos import DemoBatch
from coopnav_advisor.ppo.gail import Discriminator, RunningMeanStd, discriminator_loss, load_released_discriminator
from coopnav_advisor.ppo.minigrid_model import RELEASED_LSTM, MiniGridActorCritic, load_released_weights
from coopnav_advisor.ppo.rollout import Rollout
from coopnav_advisor.ppo.update import UpdateSettings
from released_case import A, CLIP, ENTROPY_COEF, H, VALUE_COEF, fingerprint, projection_vectors
from released_gail_case import B, GAE_LAMBDA, GAMMA, HIDDEN, RETURN_VAR, RNN, T, make_case

FIXTURE = json.loads((Path(__file__).parent / "fixtures" / "released_gail_grads.json").read_text())["results"]
TABLES = ("object", "color", "state")


@pytest.fixture
def fixed_mix(monkeypatch):
    """``torch.rand`` returns the case's mixing weights (the one draw of the gradient penalty)."""
    _, _, batch = make_case()
    mix = torch.from_numpy(batch["mix"])

    def rand(*shape, **kwargs):
        assert tuple(shape) == tuple(mix.shape), f"torch.rand{shape}: not the penalty's draw"
        return mix.clone()

    monkeypatch.setattr(torch, "rand", rand)


def tensors(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(v) for k, v in arrays.items()}


def our_discriminator(weights: dict[str, np.ndarray]) -> Discriminator:
    return load_released_discriminator(Discriminator("wc_corrupt", 0, A, rnn_size=RNN, hidden=HIDDEN), tensors(weights))


def discriminator_grads_by_released_names(disc: Discriminator, weights: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    g = {n: p.grad.numpy() for n, p in disc.named_parameters()}
    out = {f"{name}_embedding.weight": g["obs_embed.weight"][offset:offset + len(weights[f"{name}_embedding.weight"])]
           for name, offset in zip(TABLES, disc.offsets.tolist())}
    out["action_embedding.weight"] = g["action_embed.weight"]
    out.update({f"state_encoder.rnn.{part}_l0": g[f"rnn.{part}"] for part in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")})
    out["start_hidden_state"] = g["start_state"].reshape(1, 1, RNN)
    out.update({n: v for n, v in g.items() if n.startswith("classifier.")})
    return out


def policy_grads_by_released_names(model: MiniGridActorCritic, weights: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The gradients of a ``LinearActorCritic`` model (actor rows, then the critic's)."""
    g = {n: p.grad.numpy() for n, p in model.named_parameters() if p.grad is not None}
    out = {f"{name}_embedding.weight": g["embed.weight"][offset:offset + len(weights[f"{name}_embedding.weight"])]
           for name, offset in zip(TABLES, model.offsets.tolist())}
    out.update({theirs: g[f"lstm.{ours}"] for ours, theirs in RELEASED_LSTM.items()})
    out["actor_critic.state_encoder.init_hidden_state"] = g["start_state"].reshape(1, 1, H)
    out["actor_critic.ac_nonrecurrent_head.linear.weight"] = np.concatenate([g["actor.weight"], g["critic.weight"]])
    out["actor_critic.ac_nonrecurrent_head.linear.bias"] = np.concatenate([g["actor.bias"], g["critic.bias"]])
    return out


def assert_fingerprints_equal(grads: dict[str, np.ndarray], weights: dict[str, np.ndarray], expected: dict) -> None:
    ours = fingerprint(grads, projection_vectors({k: v.shape for k, v in weights.items()}))
    assert set(ours) == set(expected)
    for name, values in expected.items():
        np.testing.assert_allclose(ours[name], values, rtol=2e-4, atol=1e-6 * max(1.0, abs(values[0])), err_msg=name)


def rollout_of(batch: dict[str, np.ndarray]) -> Rollout:
    """The agent's minibatch as our rollout: an episode ends at step t where one starts at t + 1."""
    t = tensors(batch)
    starts = t["masks"].view(T, B) == 0
    dones = torch.cat([starts[1:], torch.zeros(1, B, dtype=torch.bool)]).float()
    return Rollout(obs=t["image"], starts=starts, actions=t["actions"].view(T, B), teacher=t["actions"].view(T, B),
                   log_probs=t["old_log_probs"].view(T, B), values=t["values"].view(T, B), rewards=torch.zeros(T, B),
                   dones=dones, state0=torch.cat([t["memory"][0], t["memory"][1]], -1), next_value=torch.zeros(B))


def expert_of(batch: dict[str, np.ndarray]) -> DemoBatch:
    t = tensors(batch)
    return DemoBatch(obs=t["expert_image"], starts=t["expert_masks"].view(T, B) == 0,
                     actions=t["expert_actions"].view(T, B), state0=torch.zeros(B, 2 * H))


def test_discriminator_loss_and_gradients_equal_the_released_code(fixed_mix):
    disc_weights, _, batch = make_case()
    disc = our_discriminator(disc_weights)
    rollout = rollout_of(batch)
    loss, stats = discriminator_loss(disc, expert_of(batch), rollout.obs, rollout.actions, rollout.starts)
    loss.backward()
    expected = FIXTURE["discriminator"]
    assert stats["discriminator_loss"] == pytest.approx(expected["bce"], rel=1e-5)
    assert stats["gradient_penalty"] == pytest.approx(expected["penalty"], rel=1e-5)
    assert float(loss.detach()) == pytest.approx(expected["loss"], rel=1e-5)
    assert_fingerprints_equal(discriminator_grads_by_released_names(disc, disc_weights), disc_weights,
                              expected["gradients"])


def ppo_settings() -> UpdateSettings:
    return UpdateSettings(epochs=1, num_minibatches=1, clip=CLIP, ent_coef=ENTROPY_COEF, vf_coef=VALUE_COEF,
                          max_grad_norm=0.5, alpha=0.0, static_weight=None, clip_value_loss=True, norm_adv=True,
                          adv_norm_scope="rollout")


def test_gail_ppo_loss_and_gradients_equal_the_released_code():
    disc_weights, policy_weights, batch = make_case()
    disc = our_discriminator(disc_weights)
    model = load_released_weights(MiniGridActorCritic(A, hidden=H), tensors(policy_weights))
    returns_rms = RunningMeanStd()
    returns_rms.var = RETURN_VAR
    loss, stats = gail_module._ppo_loss(model, disc, rollout_of(batch), torch.arange(B), returns_rms, ppo_settings(),
                                        GAMMA, GAE_LAMBDA)
    loss.backward()
    expected = FIXTURE["ppo"]
    released_parts = {"value": stats["value_loss"], "entropy": -stats["entropy"],
                      "action": stats["policy_loss"] + ENTROPY_COEF * stats["entropy"]}  # ours holds -c H in the policy loss
    assert released_parts == pytest.approx(expected["parts"], rel=1e-5)
    assert float(loss.detach()) == pytest.approx(expected["loss"], rel=1e-5)
    after = expected["running_returns_after"]
    assert returns_rms.state() == pytest.approx([after["mean"], after["var"], after["count"]], rel=1e-5)
    assert all(p.grad is None for p in disc.parameters())  # the rewards are detached logits
    assert_fingerprints_equal(policy_grads_by_released_names(model, policy_weights), policy_weights,
                              expected["gradients"])


def test_the_case_exercises_every_part(fixed_mix):
    """Episode starts inside both batches (not only at their first step), all actions in both, a
    penalty far from 0, and our discriminator's encoding by its distinct-contents tables (the path
    training's minibatches take) rather than the dense product."""
    disc_weights, _, batch = make_case()
    for prefix in ("", "expert_"):
        starts = batch[f"{prefix}masks"][1:] == 0
        assert 0 < starts.mean() < 0.3
        assert set(np.unique(batch[f"{prefix}actions"])) == set(range(A))
    assert FIXTURE["discriminator"]["penalty"] > 0.1
    disc = our_discriminator(disc_weights)
    embedded = []
    disc.obs_embed.register_forward_hook(lambda module, args, result: embedded.append(tuple(args[0].shape[1:])))
    rollout = rollout_of(batch)
    discriminator_loss(disc, expert_of(batch), rollout.obs, rollout.actions, rollout.starts)
    assert embedded == [(3,)]


def test_released_discriminator_weights_load_where_they_belong():
    disc_weights, _, _ = make_case()
    disc = our_discriminator(disc_weights)
    color = torch.from_numpy(disc_weights["color_embedding.weight"])
    offset = int(disc.offsets[1])
    assert torch.equal(disc.obs_embed.weight[offset:offset + len(color)], color)
    assert torch.equal(disc.rnn.weight_hh, torch.from_numpy(disc_weights["state_encoder.rnn.weight_hh_l0"]))
    assert torch.equal(disc.classifier[4].bias, torch.from_numpy(disc_weights["classifier.4.bias"]))
    with pytest.raises(ValueError, match="MiniGrid"):
        load_released_discriminator(Discriminator("poisoned_doors", 4, 7), tensors(disc_weights))
