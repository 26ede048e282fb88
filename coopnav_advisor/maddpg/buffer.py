"""A numpy ring replay buffer of multi-agent transitions, with the teacher's action probabilities."""

from __future__ import annotations

import numpy as np


class ReplayBuffer:
    """Fixed-capacity ring buffer; ``add`` takes a batch of transitions, ``sample`` a random batch.

    Fields per transition (N agents): ``obs`` and ``next_obs`` (N, obs_dim) as the student saw
    them, ``teacher_probs`` (N, 5) the teacher's action probabilities at its full observation
    (computed once when the transition is collected, so no batch re-queries the teacher),
    ``actions`` (N, 5) executed, ``reward`` (shared, scalar). The teacher's observation itself is
    not stored: the learner never reads it (at 1e6 transitions it would be 170 MB); ``add``
    ignores it and any other field it does not store. ``teacher_obs_dim`` is accepted, and
    unused, so that existing calls keep working.
    """

    def __init__(self, capacity: int, num_agents: int, obs_dim: int,
                 teacher_obs_dim: int | None = None, action_dim: int = 5,
                 seed: int | None = None) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        n = num_agents
        self.fields = {
            "obs": np.zeros((capacity, n, obs_dim), np.float32),
            "next_obs": np.zeros((capacity, n, obs_dim), np.float32),
            "teacher_probs": np.zeros((capacity, n, action_dim), np.float32),
            "actions": np.zeros((capacity, n, action_dim), np.float32),
            "reward": np.zeros((capacity,), np.float32),
        }
        self.position = 0  # next slot to write
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, **batch: np.ndarray) -> None:
        """Add ``k`` transitions: every field as an array with leading dimension ``k``."""
        missing = set(self.fields) - set(batch)
        if missing:
            raise ValueError(f"add() is missing fields {sorted(missing)}")
        k = len(batch["reward"])
        if k > self.capacity:
            raise ValueError(f"cannot add {k} transitions to a buffer of capacity {self.capacity}")
        slots = (self.position + np.arange(k)) % self.capacity
        for name, store in self.fields.items():
            store[slots] = batch[name]
        self.position = int((self.position + k) % self.capacity)
        self.size = min(self.size + k, self.capacity)

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """A uniform random batch (with replacement) from the filled slots only."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        idx = self.rng.integers(0, self.size, size=batch_size)
        return {name: store[idx] for name, store in self.fields.items()}
