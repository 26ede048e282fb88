"""Random replay batches for learner tests (imported by the test modules next to it)."""

from __future__ import annotations

import torch

N, OBS = 3, 14


def make_batch(seed: int = 0, batch: int = 64) -> dict[str, torch.Tensor]:
    """A batch as the replay buffer gives it: peaked teacher probabilities, rewards of size ~10."""
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(batch, N, OBS, generator=g),
        "next_obs": torch.randn(batch, N, OBS, generator=g),
        "teacher_probs": torch.softmax(3 * torch.randn(batch, N, 5, generator=g), -1),
        "actions": torch.softmax(torch.randn(batch, N, 5, generator=g), -1),
        "reward": 10 * torch.randn(batch, generator=g),
    }
