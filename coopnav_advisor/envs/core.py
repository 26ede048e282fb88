"""The one CoopNav physics implementation: a batch of environments stepped at once in numpy.

Every other view of CoopNav (the PettingZoo parallel and AEC envs, rendering, evaluation,
training) runs on :class:`BatchedCoopNav`. Semantics are documented in
:mod:`coopnav_advisor.envs.coopnav_v0`, whose docstring is the environment's documentation page.

All environments in a batch start and end their episodes together: episodes last exactly
``max_cycles`` steps and end only by truncation, so ``done`` is the same for every environment
and a finished batch is restarted with :meth:`BatchedCoopNav.reset`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from gymnasium.utils import seeding

PHYSICS = ("mpe", "mpe2")
REWARDS = ("paper", "mpe2")

# Constants of the original MPE / mpe2 simple_spread world.
DT = 0.1
DAMPING = 0.25
MASS = 1.0
AGENT_RADIUS = 0.15
LANDMARK_RADIUS = 0.05
CONTACT_FORCE = 100.0
CONTACT_MARGIN = 1e-3
ACTION_SENSITIVITY = 5.0
COLLISION_DISTANCE = 2 * AGENT_RADIUS
COVER_DISTANCE = 0.1  # a landmark counts as covered when an agent is this close (mpe2's benchmark)
ACTION_DIM = 5


def observation_dim(num_agents: int, visibility_flags: bool = False) -> int:
    """Length of one agent's observation: vel, pos, landmarks, other agents (+ visibility flags)."""
    base = 4 + 2 * num_agents + 2 * (num_agents - 1)
    return base + (2 * num_agents - 1 if visibility_flags else 0)


@dataclass(frozen=True)
class CoopNavConfig:
    """The arguments that define a CoopNav task; validated once, shared by every view."""

    N: int = 3
    visibility: float = math.inf
    max_cycles: int = 25
    physics: str = "mpe"
    reward: str = "paper"
    local_ratio: float = 0.5
    visibility_flags: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.N, bool) or not isinstance(self.N, (int, np.integer)) or self.N < 2:
            raise ValueError(f"N must be an integer >= 2 (agents = landmarks), got {self.N!r}")
        try:
            visibility = float(self.visibility)
        except (TypeError, ValueError):
            raise ValueError(
                f"visibility must be a positive number or math.inf, got {self.visibility!r}"
            ) from None
        if math.isnan(visibility) or visibility <= 0:
            raise ValueError(
                f"visibility must be a positive number or math.inf, got {self.visibility!r}"
            )
        object.__setattr__(self, "visibility", visibility)
        if isinstance(self.max_cycles, bool) or not isinstance(self.max_cycles, (int, np.integer)) \
                or self.max_cycles < 1:
            raise ValueError(f"max_cycles must be a positive integer, got {self.max_cycles!r}")
        if self.physics not in PHYSICS:
            raise ValueError(f"physics must be one of {PHYSICS}, got {self.physics!r}")
        if self.reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {self.reward!r}")
        try:
            local_ratio = float(self.local_ratio)
        except (TypeError, ValueError):
            local_ratio = math.nan  # not a number: reported below like any other bad value
        if not (0.0 <= local_ratio <= 1.0):
            raise ValueError(f"local_ratio must be in [0, 1], got {self.local_ratio!r}")
        object.__setattr__(self, "local_ratio", local_ratio)

    @property
    def obs_dim(self) -> int:
        return observation_dim(self.N, self.visibility_flags)

    @property
    def teacher_obs_dim(self) -> int:
        return observation_dim(self.N, False)


class BatchedCoopNav:
    """``num_envs`` CoopNav worlds held as arrays and stepped together.

    State: agent positions and velocities ``(B, N, 2)``, landmark positions ``(B, N, 2)``.

    ``reset()`` returns ``(obs, teacher_obs)``: the student's observation at the configured
    visibility, ``(B, N, obs_dim)``, and the full-visibility observation, ``(B, N, 4N+2)``.
    ``step(actions)`` takes ``(B, N, 5)`` values in [0, 1] (out-of-range values are clipped, as
    mpe2 does) and returns ``(obs, teacher_obs, rewards (B, N), done (B,), info)``, where ``info``
    holds per-step statistics: ``collisions`` (B, N) other agents touching each agent,
    ``landmark_distance`` (B,) the summed distance from each landmark to its nearest agent, and
    ``covered`` (B,) the number of landmarks with an agent within 0.1.

    Seeding: a batch owns one generator (gymnasium's ``seeding.np_random``); ``reset(seed=s)``
    reseeds it and ``reset()`` continues it. Each reset draws, per environment in order, the
    agents' then the landmarks' positions with ``uniform(-1, 1, 2)``, so with one environment the
    episode starts exactly where mpe2's simple_spread_v3 starts for the same seed.
    """

    def __init__(
        self,
        num_envs: int = 1,
        N: int = 3,
        visibility: float = math.inf,
        physics: str = "mpe",
        reward: str = "paper",
        local_ratio: float = 0.5,
        max_cycles: int = 25,
        visibility_flags: bool = False,
        seed: int | None = None,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.config = CoopNavConfig(
            N=N,
            visibility=visibility,
            max_cycles=max_cycles,
            physics=physics,
            reward=reward,
            local_ratio=local_ratio,
            visibility_flags=visibility_flags,
        )
        self.num_envs = int(num_envs)
        self.N = int(N)
        self.obs_dim = self.config.obs_dim
        self.teacher_obs_dim = self.config.teacher_obs_dim
        self.np_random, _ = seeding.np_random(seed)

        B, n = self.num_envs, self.N
        self.agent_pos = np.zeros((B, n, 2))
        self.agent_vel = np.zeros((B, n, 2))
        self.landmark_pos = np.zeros((B, n, 2))
        self.t = 0
        self._needs_reset = True

        # Agent pairs (i < j) and the matrix that adds each pair's force to i and subtracts it from j.
        pairs_i, pairs_j = np.triu_indices(n, k=1)
        self._pair_i, self._pair_j = pairs_i, pairs_j
        incidence = np.zeros((n, len(pairs_i)))
        incidence[pairs_i, np.arange(len(pairs_i))] = 1.0
        incidence[pairs_j, np.arange(len(pairs_i))] = -1.0
        self._pair_incidence = incidence
        # others[i] = indices of the other agents, in index order (the observation's order).
        self._others = np.array([[k for k in range(n) if k != i] for i in range(n)], dtype=np.intp)
        self._not_self = ~np.eye(n, dtype=bool)

    # ------------------------------------------------------------------ episode control
    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Start a new episode in every environment; returns ``(obs, teacher_obs)``."""
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        positions = self.np_random.uniform(-1.0, 1.0, size=(self.num_envs, 2 * self.N, 2))
        self.agent_pos = positions[:, : self.N].copy()
        self.landmark_pos = positions[:, self.N :].copy()
        self.agent_vel = np.zeros((self.num_envs, self.N, 2))
        self.t = 0
        self._needs_reset = False
        return self.observe()

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Apply ``actions`` (B, N, 5) to every environment; see the class docstring."""
        if self._needs_reset:
            raise RuntimeError("call reset() before step(): the episode has ended or never started")
        actions = self._validated_actions(actions)
        force = self._action_force(actions) + self._contact_force()
        if self.config.physics == "mpe":  # original MPE: velocity first, then position
            self.agent_vel = self.agent_vel * (1.0 - DAMPING) + force / MASS * DT
            self.agent_pos = self.agent_pos + self.agent_vel * DT
        else:  # mpe2 / simple_spread_v3: position with the old velocity, then velocity
            self.agent_pos = self.agent_pos + self.agent_vel * DT
            self.agent_vel = self.agent_vel * (1.0 - DAMPING) + force / MASS * DT
        self.t += 1

        rewards, info = self._rewards_and_stats()
        done_now = self.t >= self.config.max_cycles
        self._needs_reset = done_now
        done = np.full(self.num_envs, done_now)
        obs, teacher_obs = self.observe()
        return obs, teacher_obs, rewards, done, info

    # ------------------------------------------------------------------ physics
    def _validated_actions(self, actions: np.ndarray) -> np.ndarray:
        actions = np.asarray(actions, dtype=np.float64)
        expected = (self.num_envs, self.N, ACTION_DIM)
        if actions.shape != expected:
            raise ValueError(f"actions must have shape {expected} (num_envs, N, 5), got {actions.shape}")
        if np.isnan(actions).any():
            raise ValueError("actions contain NaN; each action is a 5-vector in [0, 1]")
        return np.clip(actions, 0.0, 1.0)

    @staticmethod
    def _action_force(actions: np.ndarray) -> np.ndarray:
        # [no-op, -x, +x, -y, +y] -> force (+x - -x, +y - -y), as mpe2's continuous actions.
        return ACTION_SENSITIVITY * (actions[..., [2, 4]] - actions[..., [1, 3]])

    def _contact_force(self) -> np.ndarray:
        """Softplus contact force between every pair of agents (landmarks do not collide)."""
        delta = self.agent_pos[:, self._pair_i] - self.agent_pos[:, self._pair_j]  # (B, P, 2)
        dist = np.sqrt(np.sum(delta * delta, axis=-1, keepdims=True))
        penetration = np.logaddexp(0.0, -(dist - COLLISION_DISTANCE) / CONTACT_MARGIN) * CONTACT_MARGIN
        # Two agents at exactly the same point push with no direction (mpe2 would give NaN).
        pair_force = CONTACT_FORCE * delta / np.maximum(dist, 1e-12) * penetration
        return np.einsum("np,bpk->bnk", self._pair_incidence, pair_force)

    # ------------------------------------------------------------------ rewards and observations
    def _rewards_and_stats(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        to_landmarks = self.landmark_pos[:, None, :, :] - self.agent_pos[:, :, None, :]  # (B, A, L, 2)
        landmark_dist = np.sqrt(np.sum(to_landmarks**2, axis=-1))
        nearest = landmark_dist.min(axis=1)  # (B, L)
        total_distance = nearest.sum(axis=-1)  # (B,)
        covered = (nearest < COVER_DISTANCE).sum(axis=-1)

        between = self.agent_pos[:, :, None, :] - self.agent_pos[:, None, :, :]
        touching = np.sqrt(np.sum(between**2, axis=-1)) < COLLISION_DISTANCE  # (B, N, N), diag True
        collisions = (touching & self._not_self).sum(axis=-1)  # (B, N)

        if self.config.reward == "paper":
            # Original MPE, shared: sum over agents of (-distance - collisions counting oneself).
            shared = -self.N * total_distance - touching.sum(axis=(1, 2))
            rewards = np.repeat(shared[:, None], self.N, axis=1)
        else:
            ratio = float(self.config.local_ratio)
            rewards = (1.0 - ratio) * -total_distance[:, None] - ratio * collisions
        info = {
            "collisions": collisions,
            "landmark_distance": total_distance,
            "covered": covered,
        }
        return rewards.astype(np.float64), info

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        """``(obs, teacher_obs)`` of the current state, float32."""
        B, n = self.num_envs, self.N
        rel_landmarks = self.landmark_pos[:, None, :, :] - self.agent_pos[:, :, None, :]  # (B, N, N, 2)
        rel_agents_all = self.agent_pos[:, None, :, :] - self.agent_pos[:, :, None, :]
        rel_agents = rel_agents_all[:, np.arange(n)[:, None], self._others]  # (B, N, N-1, 2)
        own = np.concatenate([self.agent_vel, self.agent_pos], axis=-1)  # (B, N, 4)
        relative = np.concatenate([rel_landmarks, rel_agents], axis=2)  # (B, N, 2N-1, 2)
        teacher_obs = np.concatenate([own, relative.reshape(B, n, -1)], axis=-1).astype(np.float32)

        visibility = self.config.visibility
        if math.isinf(visibility) and not self.config.visibility_flags:
            return teacher_obs.copy(), teacher_obs
        visible = np.sqrt(np.sum(relative**2, axis=-1)) < visibility  # (B, N, 2N-1)
        seen = (relative * visible[..., None]).reshape(B, n, -1)
        parts = [own, seen]
        if self.config.visibility_flags:
            parts.append(visible.astype(np.float64))
        obs = np.concatenate(parts, axis=-1).astype(np.float32)
        return obs, teacher_obs

    def state(self) -> np.ndarray:
        """Global state per environment: every agent's full observation, concatenated (as mpe2)."""
        _, teacher_obs = self.observe()
        return teacher_obs.reshape(self.num_envs, -1)
