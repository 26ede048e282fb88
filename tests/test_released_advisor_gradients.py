"""Our MiniGrid ADVISOR minibatch loss against the released code's, number for number.

The released model (AllenAct's ``MiniGridSimpleConvRNN``, LSTM, ``LinearAdvisorActorCritic``) and
loss (allenai/advisor's ``AdvisorWeightedStage`` around AllenAct's ``PPO``) were run on the case of
``released_case.make_case`` by ``scripts/released_advisor_fixture.py``; the fixture holds their loss
and, per parameter, the gradient's norm and its projections on fixed random directions. Here the
same weights go into ``MiniGridActorCritic`` and the same minibatch through the PPO update's own
``minibatch_loss``: every number must agree to float rounding, at three values of alpha.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from coopnav_advisor.grid.crossing import OBS_VOCAB
from coopnav_advisor.ppo.minigrid_model import RELEASED_LSTM, MiniGridActorCritic, load_released_weights
from coopnav_advisor.ppo.rollout import Rollout
from coopnav_advisor.ppo.routines import Stage
from coopnav_advisor.ppo.update import UpdateSettings, minibatch_loss
from released_case import A, ALPHAS, B, CLIP, ENTROPY_COEF, H, T, VALUE_COEF, fingerprint, make_case, projection_vectors

FIXTURE = json.loads((Path(__file__).parent / "fixtures" / "released_advisor_grads.json").read_text())
OFFSETS = {"object": 0, "color": OBS_VOCAB[0], "state": OBS_VOCAB[0] + OBS_VOCAB[1]}
HEAD_ROWS = {"actor": slice(0, A), "aux_actor": slice(A, 2 * A), "critic": slice(2 * A, 2 * A + 1)}


def our_model(weights: dict[str, np.ndarray]) -> MiniGridActorCritic:
    return load_released_weights(MiniGridActorCritic(A, hidden=H), {k: torch.from_numpy(v) for k, v in weights.items()})


def released_layout(model: MiniGridActorCritic, weights: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Our gradients under the released parameter names and shapes."""
    g = {n: p.grad.numpy() for n, p in model.named_parameters()}
    out = {f"{name}_embedding.weight": g["embed.weight"][offset:offset + len(weights[f"{name}_embedding.weight"])]
           for name, offset in OFFSETS.items()}
    out.update({theirs: g[f"lstm.{ours}"] for ours, theirs in RELEASED_LSTM.items()})
    out["actor_critic.state_encoder.init_hidden_state"] = g["start_state"].reshape(1, 1, H)
    out["actor_critic.ac_nonrecurrent_head.linear.weight"] = np.concatenate([g[f"{h}.weight"] for h in HEAD_ROWS])
    out["actor_critic.ac_nonrecurrent_head.linear.bias"] = np.concatenate([g[f"{h}.bias"] for h in HEAD_ROWS])
    return out


def rollout_of(batch: dict[str, np.ndarray]) -> Rollout:
    t = {k: torch.from_numpy(v) for k, v in batch.items()}
    memory = t["memory"]
    return Rollout(obs=t["image"], starts=t["masks"].view(T, B) == 0, actions=t["actions"].view(T, B),
                   teacher=t["expert"].view(T, B), log_probs=t["old_log_probs"].view(T, B), values=t["values"].view(T, B),
                   rewards=torch.zeros(T, B), dones=torch.zeros(T, B), state0=torch.cat([memory[0], memory[1]], -1),
                   next_value=torch.zeros(B))


@pytest.mark.parametrize("alpha", ALPHAS)
def test_advisor_minibatch_loss_and_gradients_equal_the_released_code(alpha):
    weights, batch = make_case()
    model = our_model(weights)
    rollout = rollout_of(batch)
    advantages = torch.from_numpy(batch["norm_adv"]).view(T, B)  # already normalised, as the released batch holds it
    returns = torch.from_numpy(batch["returns"]).view(T, B)
    settings = UpdateSettings(epochs=1, num_minibatches=1, clip=CLIP, ent_coef=ENTROPY_COEF, vf_coef=VALUE_COEF,
                              max_grad_norm=0.5, alpha=alpha, static_weight=None, clip_value_loss=True, norm_adv=True,
                              adv_norm_scope="rollout")
    stage = Stage(loss="advisor", teacher_forcing=0.0, train_aux=True, uses_rl=True)
    loss, _, _ = minibatch_loss(model, rollout, torch.arange(B), advantages, returns, stage, settings)
    loss.backward()
    expected = FIXTURE["results"][str(alpha)]
    assert float(loss.detach()) == pytest.approx(expected["loss"], rel=1e-5)
    ours = fingerprint(released_layout(model, weights), projection_vectors({k: v.shape for k, v in weights.items()}))
    assert set(ours) == set(expected["gradients"])
    for name, values in expected["gradients"].items():
        np.testing.assert_allclose(ours[name], values, rtol=2e-4, atol=1e-6 * max(1.0, abs(values[0])), err_msg=name)


def test_the_case_exercises_every_part():
    """The check is only as good as its case: episode starts inside the minibatch, all three expert
    actions, and imitation weights that differ from 0 and 1 (the loss changes with alpha)."""
    _, batch = make_case()
    assert 0 < (batch["masks"] == 0).mean() < 0.3
    assert set(np.unique(batch["expert"])) == set(range(A))
    assert len({FIXTURE["results"][str(a)]["loss"] for a in ALPHAS}) == len(ALPHAS)


def test_a_released_ppo_head_loads_as_actor_and_critic_and_a_wrong_one_is_refused():
    weights, _ = make_case()
    w = {k: torch.from_numpy(v) for k, v in weights.items()}
    head_w, head_b = "actor_critic.ac_nonrecurrent_head.linear.weight", "actor_critic.ac_nonrecurrent_head.linear.bias"
    without_aux = {name: torch.cat([w[name][:A], w[name][2 * A:]]) for name in (head_w, head_b)}
    ppo = {**w, **without_aux}
    model = load_released_weights(MiniGridActorCritic(A, hidden=H), ppo)
    assert torch.equal(model.actor.weight, w[head_w][:A]) and torch.equal(model.critic.bias, w[head_b][2 * A:])
    assert torch.equal(model.lstm.weight_hh_l0, w["actor_critic.state_encoder.rnn.weight_hh_l0"])
    with pytest.raises(ValueError, match="head of 5 rows"):
        load_released_weights(MiniGridActorCritic(A, hidden=H), {**w, head_w: w[head_w][:5], head_b: w[head_b][:5]})
