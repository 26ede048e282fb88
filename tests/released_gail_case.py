"""One MiniGrid GAIL minibatch, discriminator and policy weights included, from numpy's seeded generator only.

Shared by ``tests/test_released_gail_gradients.py`` and ``scripts/released_gail_fixture.py``, which
computes the released code's GAIL losses and gradients on the same case (in the released code's own
environment) and stores their fingerprints in ``tests/fixtures``. Names and shapes are the released
models': ``MiniGridDiscriminatorRNN`` (its GRU and classifier smaller than the experiment's 256 and
128, so that the case stays small; the class takes both sizes) and, for the PPO part, the ADVISOR
case's ``MiniGridSimpleConvRNN`` weights without the auxiliary head rows (``LinearActorCritic``, as
the released GAIL experiment builds it).
"""

from __future__ import annotations

import numpy as np

from released_case import A, H, VOCAB, make_case as make_advisor_case

T, B = 20, 16  # 2 x T x B >= 256 views: the discriminator's encoding takes its table path, as in training
RNN, HIDDEN = 16, 12  # the discriminator's GRU and classifier sizes
OBJECT_DIM, ACTION_DIM = 8, 64  # the released experiment's embedding sizes (our Discriminator's, fixed)
GAMMA, GAE_LAMBDA = 0.99, 1.0  # the released GAIL experiment's
RETURN_VAR = 2.5  # the running variance of the returns before this minibatch (its reward scale)
#: (object, colour, state) cell contents the views are drawn from: few, as in a crossing's views
#: (unseen, empty, wall, goal, lava, ...), yet every row of the three tables in use
CONTENTS = np.array([[0, 0, 0], [1, 0, 0], [2, 5, 0], [8, 1, 0], [9, 0, 0], [2, 0, 1], [1, 1, 2],
                     [8, 2, 1], [9, 3, 2], [0, 4, 1], [1, 5, 2], [2, 2, 0]])


def policy_weights() -> dict[str, np.ndarray]:
    """The ADVISOR case's policy weights with its linear head's actor and critic rows only."""
    weights, _ = make_advisor_case()
    for name in ("actor_critic.ac_nonrecurrent_head.linear.weight", "actor_critic.ac_nonrecurrent_head.linear.bias"):
        weights[name] = np.concatenate([weights[name][:A], weights[name][2 * A:]])
    return weights


def discriminator_weights(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A ``MiniGridDiscriminatorRNN``'s parameters by their released names."""

    def normal(*shape, scale=1.0):
        return (scale * rng.standard_normal(shape)).astype(np.float32)

    inputs = 7 * 7 * 3 * OBJECT_DIM + ACTION_DIM
    return {
        "object_embedding.weight": normal(VOCAB[0], OBJECT_DIM),
        "color_embedding.weight": normal(VOCAB[1], OBJECT_DIM),
        "state_embedding.weight": normal(VOCAB[2], OBJECT_DIM),
        "action_embedding.weight": normal(A, ACTION_DIM),
        "state_encoder.rnn.weight_ih_l0": normal(3 * RNN, inputs, scale=inputs ** -0.5),
        "state_encoder.rnn.weight_hh_l0": normal(3 * RNN, RNN, scale=RNN ** -0.5),
        "state_encoder.rnn.bias_ih_l0": normal(3 * RNN, scale=0.1),
        "state_encoder.rnn.bias_hh_l0": normal(3 * RNN, scale=0.1),
        "start_hidden_state": normal(1, 1, RNN, scale=0.3),
        "classifier.0.weight": normal(HIDDEN, RNN, scale=RNN ** -0.5),
        "classifier.0.bias": normal(HIDDEN, scale=0.1),
        "classifier.2.weight": normal(HIDDEN, HIDDEN, scale=HIDDEN ** -0.5),
        "classifier.2.bias": normal(HIDDEN, scale=0.1),
        "classifier.4.weight": normal(1, HIDDEN, scale=HIDDEN ** -0.5),
        "classifier.4.bias": normal(1, scale=0.1),
    }


def sequences(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Views (T, B, 7, 7, 3), actions (T, B, 1) and masks (T, B, 1; 0 where an episode starts)."""
    return {"image": CONTENTS[rng.integers(0, len(CONTENTS), (T, B, 7, 7))].astype(np.int64),
            "actions": rng.integers(0, A, (T, B, 1)).astype(np.int64),
            "masks": (rng.random((T, B, 1)) > 0.1).astype(np.float32)}


def make_case(seed: int = 0) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(discriminator weights, policy weights, batch) by the released names, float32 / int64.

    ``batch`` holds the agent's minibatch (``image``, ``actions``, ``masks``, the rollout's
    ``values`` and ``old_log_probs``, the policy LSTM's first ``memory``), the expert's batch of
    the same shape (``expert_image``, ``expert_actions``, ``expert_masks``) and the gradient
    penalty's mixing weights ``mix`` (T, B, 1), which both sides use in place of ``torch.rand``.
    """
    rng = np.random.default_rng(seed)
    disc = discriminator_weights(rng)
    agent, expert = sequences(rng), sequences(rng)
    batch = {**agent, **{f"expert_{k}": v for k, v in expert.items()}}
    batch.update({
        "values": (0.3 * rng.standard_normal((T, B, 1))).astype(np.float32),
        "old_log_probs": (-1.1 + 0.2 * rng.standard_normal((T, B, 1))).astype(np.float32),
        "memory": (0.3 * rng.standard_normal((2, B, H))).astype(np.float32),  # the policy's (h, c), AllenAct's layout
        "mix": rng.random((T, B, 1)).astype(np.float32),
    })
    return disc, policy_weights(), batch
