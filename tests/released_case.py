"""One MiniGrid ADVISOR minibatch, model weights included, built from numpy's seeded generator only.

Shared by ``tests/test_released_advisor_gradients.py`` and ``scripts/released_advisor_fixture.py``,
which computes the released code's loss and gradients on the same case (in an environment with the
released AllenAct installed) and stores their fingerprints in ``tests/fixtures``. Names and shapes
are the released model's (``MiniGridSimpleConvRNN`` with an LSTM and ``LinearAdvisorActorCritic``).
"""

from __future__ import annotations

import numpy as np

T, B, A, H = 20, 4, 3, 16  # steps, samplers, actions, LSTM size (small: the fixture stays small)
VOCAB = (11, 6, 3)  # the released sensor's object, colour and state counts (gym-minigrid's codes)
ALPHAS = (32.0, 4.0, 0.0)
CLIP, VALUE_COEF, ENTROPY_COEF = 0.1, 0.5, 0.01  # AllenAct's PPOConfig
PROJECTIONS = 8


def make_case(seed: int = 0) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(weights by the released parameter names, minibatch arrays), float32 / int64."""
    rng = np.random.default_rng(seed)

    def normal(*shape, scale=1.0):
        return (scale * rng.standard_normal(shape)).astype(np.float32)

    inputs = 7 * 7 * 3 * 8
    weights = {
        "object_embedding.weight": normal(VOCAB[0], 8),
        "color_embedding.weight": normal(VOCAB[1], 8),
        "state_embedding.weight": normal(VOCAB[2], 8),
        "actor_critic.state_encoder.init_hidden_state": normal(1, 1, H, scale=0.1),
        "actor_critic.state_encoder.rnn.weight_ih_l0": normal(4 * H, inputs, scale=inputs ** -0.5),
        "actor_critic.state_encoder.rnn.weight_hh_l0": normal(4 * H, H, scale=H ** -0.5),
        "actor_critic.state_encoder.rnn.bias_ih_l0": normal(4 * H, scale=0.1),
        "actor_critic.state_encoder.rnn.bias_hh_l0": normal(4 * H, scale=0.1),
        "actor_critic.ac_nonrecurrent_head.linear.weight": normal(2 * A + 1, H, scale=H ** -0.5),
        "actor_critic.ac_nonrecurrent_head.linear.bias": normal(2 * A + 1, scale=0.1),
    }
    types = np.array([0, 1, 2, 8, 9])  # unseen, empty, wall, goal, lava
    image = np.stack([types[rng.integers(0, 5, (T, B, 7, 7))], rng.integers(0, VOCAB[1], (T, B, 7, 7)),
                      rng.integers(0, VOCAB[2], (T, B, 7, 7))], -1).astype(np.int64)
    values = normal(T, B, 1, scale=0.1)
    batch = {
        "image": image,
        "masks": (rng.random((T, B, 1)) > 0.1).astype(np.float32),  # 0: an episode starts at this step
        "expert": rng.integers(0, A, (T, B, 1)).astype(np.int64),
        "actions": rng.integers(0, A, (T, B, 1)).astype(np.int64),
        "old_log_probs": (-1.1 + normal(T, B, 1, scale=0.2)),
        "norm_adv": normal(T, B, 1),
        "values": values,
        "returns": values + normal(T, B, 1, scale=0.2),
        "memory": normal(2, B, H, scale=0.3),  # the rollout's first (h, c), AllenAct's layout
    }
    return weights, batch


def projection_vectors(shapes: dict[str, tuple[int, ...]], seed: int = 1) -> dict[str, np.ndarray]:
    """Fixed random directions per parameter: a gradient's fingerprint is its inner product with each."""
    rng = np.random.default_rng(seed)
    return {name: rng.standard_normal((PROJECTIONS, *shape)) for name, shape in sorted(shapes.items())}


def fingerprint(grads: dict[str, np.ndarray], vectors: dict[str, np.ndarray]) -> dict[str, list[float]]:
    """Per parameter: the gradient's norm, then its projections (float64)."""
    out = {}
    for name, g in grads.items():
        g = np.asarray(g, dtype=np.float64)
        out[name] = [float(np.linalg.norm(g))] + [float((g * v).sum()) for v in vectors[name]]
    return out
