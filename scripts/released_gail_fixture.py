"""Write tests/fixtures/released_gail_grads.json: the released code's GAIL losses and gradient
fingerprints on the case of tests/released_gail_case.py.

Two losses, each on its own backward pass: allenai/advisor's ``GAILDiscriminatorLoss`` (BCE on the
expert batch and the agent minibatch, plus 10 x the gradient penalty), whose gradient reaches only
the discriminator, and ``GAILPPO`` on the agent minibatch with a given running variance of the
returns, whose gradient reaches only the policy (its rewards are detached logits).

Needs the released code importable, as for ``released_advisor_fixture.py``: AllenAct at commit
894c2ce1 with allenai/advisor (6849755) as ``projects/advisor`` and its directory on the path
(``advisor_losses``, ``gail_models``), gym-minigrid and stable-baselines3 1.1. Run from this
repository's root:

    PYTHONPATH=<allenact>:<allenact>/projects/advisor python scripts/released_gail_fixture.py
"""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from pathlib import Path

import gym
import numpy as np
import torch
from gym.spaces import Dict as SpaceDict

from advisor_losses import GAILDiscriminatorLoss, GAILPPO
from allenact.algorithms.onpolicy_sync.losses.ppo import PPOConfig
from allenact.base_abstractions.misc import Memory
from allenact.embodiedai.models.basic_models import LinearActorCritic
from gail_models import MiniGridDiscriminatorRNN, MiniGridSimpleConvRNNWithDiscriminator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from released_case import A, H, VOCAB, fingerprint, projection_vectors  # noqa: E402
from released_gail_case import (  # noqa: E402
    ACTION_DIM, B, GAE_LAMBDA, GAMMA, HIDDEN, OBJECT_DIM, RETURN_VAR, RNN, T, make_case)

IMAGE_SPACE = SpaceDict({"minigrid_ego_image": gym.spaces.Box(low=0, high=max(VOCAB) - 1, shape=(7, 7, 3), dtype=int)})


@contextmanager
def fixed_rand(mix: torch.Tensor):
    """``torch.rand`` returns the case's mixing weights while the penalty runs.

    ``compute_grad_pen`` draws them with ``torch.rand(T, N, 1)`` through the module ``torch``, so
    replacing the attribute on ``torch`` reaches it (our ``gradient_penalty`` draws the same way)."""
    real = torch.rand

    def rand(*shape, **kwargs):
        assert tuple(shape) == tuple(mix.shape), f"torch.rand{shape}: not the penalty's draw"
        return mix.clone()

    torch.rand = rand
    try:
        yield
    finally:
        torch.rand = real


def released_model(disc_weights, policy_weights) -> MiniGridSimpleConvRNNWithDiscriminator:
    """The experiment's actor-critic (LSTM, ``LinearActorCritic``, recurrent discriminator) at the
    case's sizes; its discriminator swapped for one with the case's GRU size, which the wrapper's
    constructor fixes at 256."""
    model = MiniGridSimpleConvRNNWithDiscriminator(
        action_space=gym.spaces.Discrete(A), observation_space=IMAGE_SPACE, num_objects=VOCAB[0],
        num_colors=VOCAB[1], num_states=VOCAB[2], hidden_size=H, rnn_type="LSTM", head_type=LinearActorCritic,
        recurrent_discriminator=True)
    model.discriminator = MiniGridDiscriminatorRNN(
        IMAGE_SPACE, *VOCAB, A, OBJECT_DIM, ACTION_DIM, HIDDEN, rnn_output_dim=RNN)
    weights = {**policy_weights, **{f"discriminator.{k}": v for k, v in disc_weights.items()}}
    model.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
    return model


def grads_of(model: torch.nn.Module, of_discriminator: bool) -> dict[str, np.ndarray]:
    """The gradients reached, by the case's names: the discriminator's or the policy's."""
    prefix = "discriminator."
    return {k.removeprefix(prefix): p.grad.numpy().copy() for k, p in model.named_parameters()
            if p.grad is not None and k.startswith(prefix) == of_discriminator}


def discriminator_result(model, t) -> dict:
    expert = {"minigrid_ego_image": t["expert_image"].float(), "expert_action": t["expert_actions"],
              "masks": t["expert_masks"]}
    loss_fn = GAILDiscriminatorLoss(data_iterator_builder=lambda: iter([expert]),
                                    discriminator_observation_uuid="minigrid_ego_image")
    batch = {"observations": {"minigrid_ego_image": t["image"].float()}, "actions": t["actions"], "masks": t["masks"]}
    model.zero_grad()
    out, _ = model(observations=batch["observations"], memory=Memory({"rnn": (t["memory"].clone(), 1)}),
                   prev_actions=t["actions"], masks=t["masks"])
    with fixed_rand(t["mix"]):
        loss, parts = loss_fn.loss(step_count=0, batch=batch, actor_critic_output=out)
    loss.backward()
    assert not grads_of(model, of_discriminator=False), "the discriminator loss reached the policy"
    return {"loss": float(loss), "bce": parts["gail_discriminator"], "penalty": parts["gail_gradient_penalty"],
            "gradients": grads_of(model, of_discriminator=True)}


def ppo_result(model, t) -> dict:
    loss_fn = GAILPPO(**PPOConfig, gamma=GAMMA, use_gae=True, gae_lambda=GAE_LAMBDA, nrollouts=B, rollout_len=T)
    rms = loss_fn.running_means_std_of_returns
    rms.var[:] = RETURN_VAR
    batch = {"observations": {"minigrid_ego_image": t["image"].float()}, "actions": t["actions"], "masks": t["masks"],
             "values": t["values"], "old_action_log_probs": t["old_log_probs"],
             "norm_adv_targ": torch.zeros(T - 1, B, 1)}  # only its shape is read (add_trailing_dims)
    model.zero_grad()
    out, _ = model(observations=batch["observations"], memory=Memory({"rnn": (t["memory"].clone(), 1)}),
                   prev_actions=t["actions"], masks=t["masks"])
    # GAILPPO.loss cannot run at this AllenAct commit: its ``losses_per_step[0]`` indexes the dict
    # that its own loss_per_step returns (KeyError: 0). What it goes on to do is taken here from
    # loss_per_step directly: each part's mean, times its weight, summed.
    try:
        loss_fn.loss(step_count=0, batch=batch, actor_critic_output=out)
        loss_runs = True
    except KeyError as error:
        if error.args != (0,):
            raise
        loss_runs = False
    rms.mean[:], rms.var[:], rms.count = 0.0, RETURN_VAR, 1e-4  # undo the failed call's update
    parts = {k: (per_step.mean(), w) for k, (per_step, w) in loss_fn.loss_per_step(0, batch, out).items()}
    loss = sum(part * w if w is not None else part for part, w in parts.values())
    loss.backward()
    assert not grads_of(model, of_discriminator=True), "the PPO loss reached the discriminator"
    return {"loss": float(loss), "parts": {k: float(v) for k, (v, _) in parts.items()},
            "running_returns_after": {"mean": float(rms.mean[0]), "var": float(rms.var[0]), "count": float(rms.count)},
            "released_loss_method_runs": loss_runs, "gradients": grads_of(model, of_discriminator=False)}


def main() -> None:
    disc_weights, policy_weights, b = make_case()
    t = {k: torch.from_numpy(v) for k, v in b.items()}
    results = {"discriminator": discriminator_result(released_model(disc_weights, policy_weights), t),
               "ppo": ppo_result(released_model(disc_weights, policy_weights), t)}
    disc_vectors = projection_vectors({k: v.shape for k, v in disc_weights.items()})
    policy_vectors = projection_vectors({k: v.shape for k, v in policy_weights.items()})
    results["discriminator"]["gradients"] = fingerprint(results["discriminator"]["gradients"], disc_vectors)
    results["ppo"]["gradients"] = fingerprint(results["ppo"]["gradients"], policy_vectors)
    path = ROOT / "tests" / "fixtures" / "released_gail_grads.json"
    path.write_text(json.dumps({"source": "allenact 894c2ce1 + allenai/advisor 6849755 advisor_losses."
                                          "GAILDiscriminatorLoss, GAILPPO; gail_models.MiniGridDiscriminatorRNN",
                                "torch": torch.__version__, "numpy": np.__version__, "results": results}, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
