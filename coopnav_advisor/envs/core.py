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
    episode starts exactly where mpe2's simple_spread (v3, v4) starts for the same seed.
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
        # Observed entities of agent i, as indices into [landmarks..., agents...]: every landmark,
        # then every other agent in index order (the observation's order).
        self._observed = np.array(
            [list(range(n)) + [n + k for k in range(n) if k != i] for i in range(n)], dtype=np.intp
        )
        self._observer = np.repeat(np.arange(n, 2 * n)[:, None], 2 * n - 1, axis=1)  # agent i itself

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
        else:  # mpe2 (simple_spread v3, v4): position with the old velocity, then velocity
            self.agent_pos = self.agent_pos + self.agent_vel * DT
            self.agent_vel = self.agent_vel * (1.0 - DAMPING) + force / MASS * DT
        self.t += 1

        relative, dist = self._geometry()
        rewards, info = self._rewards_and_stats(dist)
        done_now = self.t >= self.config.max_cycles
        self._needs_reset = done_now
        done = np.full(self.num_envs, done_now)
        obs, teacher_obs = self._observe(relative, dist)
        return obs, teacher_obs, rewards, done, info

    # ------------------------------------------------------------------ physics
    def _validated_actions(self, actions: np.ndarray) -> np.ndarray:
        expected = (self.num_envs, self.N, ACTION_DIM)
        actions = np.asarray(actions)
        if actions.dtype != np.float32:  # float32 stays float32: see _action_force
            try:
                actions = actions.astype(np.float64, copy=False)
            except (TypeError, ValueError):
                raise ValueError(
                    f"actions must be numbers in [0, 1] of shape {expected}, got dtype {actions.dtype}"
                ) from None
        if actions.shape != expected:
            raise ValueError(f"actions must have shape {expected} (num_envs, N, 5), got {actions.shape}")
        if np.isnan(actions.min()):  # min propagates NaN: one cheap reduction over the batch
            raise ValueError("actions contain NaN; each action is a 5-vector in [0, 1]")
        clipped = np.maximum(actions, 0.0)  # clip to [0, 1], cheaper than np.clip
        return np.minimum(clipped, 1.0, out=clipped)

    @staticmethod
    def _action_force(actions: np.ndarray) -> np.ndarray:
        # [no-op, -x, +x, -y, +y] -> force (+x - -x, +y - -y), as mpe2's continuous actions.
        # The difference is taken in the actions' own dtype, as mpe2 does: for float32 actions
        # (what policies and action_space.sample() give) the dynamics then match mpe2 to the
        # last bit, where a float64 difference would differ by an ulp that stiff contacts amplify.
        force = (actions[..., 2::2] - actions[..., 1:4:2]).astype(np.float64, copy=False)
        force *= ACTION_SENSITIVITY
        return force

    def _contact_force(self) -> np.ndarray:
        """Softplus contact force between every pair of agents (landmarks do not collide)."""
        pos = self.agent_pos
        delta = pos.take(self._pair_i, axis=1) - pos.take(self._pair_j, axis=1)  # (B, P, 2)
        dist = _norm(delta)[..., None]  # (B, P, 1)
        penetration = np.logaddexp(0.0, (COLLISION_DISTANCE - dist) / CONTACT_MARGIN) * CONTACT_MARGIN
        # Two agents at exactly the same point push with no direction (mpe2 would give NaN).
        pair_force = CONTACT_FORCE * delta / np.maximum(dist, 1e-12) * penetration
        return np.matmul(self._pair_incidence, pair_force)  # (N, P) @ (B, P, 2) -> (B, N, 2)

    # ------------------------------------------------------------------ rewards and observations
    def _geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """What each agent observes, before masking: offsets ``(B, N, 2N-1, 2)`` from the agent to
        every landmark and then every other agent, and their lengths ``(B, N, 2N-1)``.

        Computed once per state and shared by the rewards, statistics and observations.
        """
        entities = np.concatenate([self.landmark_pos, self.agent_pos], axis=1)  # (B, 2N, 2)
        # In place, on same-shaped operands: large fresh temporaries are what costs here.
        relative = entities.take(self._observed, axis=1)
        relative -= entities.take(self._observer, axis=1)
        return relative, _norm(relative)

    def _rewards_and_stats(self, dist: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        n = self.N
        nearest = _reduce(np.minimum, dist[:, :, :n], axis=1)  # (B, L): each landmark's nearest agent
        total_distance = _reduce(np.add, nearest)  # (B,)
        covered = _reduce(np.add, nearest < COVER_DISTANCE, dtype=np.int64)
        # (B, N): other agents within 0.3 of each agent
        collisions = _reduce(np.add, dist[:, :, n:] < COLLISION_DISTANCE, dtype=np.int64)

        if self.config.reward == "paper":
            # Original MPE, shared: sum over agents of (-distance - collisions counting oneself).
            shared = -n * total_distance - (_reduce(np.add, collisions) + n)
            rewards = np.empty((self.num_envs, n))
            rewards[:] = shared[:, None]
        else:
            ratio = self.config.local_ratio
            rewards = (1.0 - ratio) * -total_distance[:, None] - ratio * collisions
        info = {
            "collisions": collisions,
            "landmark_distance": total_distance,
            "covered": covered,
        }
        return rewards, info

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        """``(obs, teacher_obs)`` of the current state, float32."""
        return self._observe(*self._geometry())

    def _observe(self, relative: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        B, n = self.num_envs, self.N
        m = 2 * n - 1  # observed entities: the landmarks, then the other agents
        teacher_obs = np.empty((B, n, self.teacher_obs_dim), dtype=np.float32)
        teacher_obs[..., 0:2] = self.agent_vel
        teacher_obs[..., 2:4] = self.agent_pos
        teacher_obs[..., 4:] = relative.reshape(B, n, 2 * m)

        visibility = self.config.visibility
        if math.isinf(visibility) and not self.config.visibility_flags:
            return teacher_obs.copy(), teacher_obs
        visible = dist < visibility  # (B, N, 2N-1)
        obs = np.empty((B, n, self.obs_dim), dtype=np.float32)
        obs[..., :4] = teacher_obs[..., :4]
        # mask x and y of each entity; repeating the mask avoids broadcasting over a length-2 axis
        np.multiply(teacher_obs[..., 4:], visible.repeat(2, axis=-1), out=obs[..., 4 : 4 + 2 * m])
        if self.config.visibility_flags:
            obs[..., 4 + 2 * m :] = visible
        return obs, teacher_obs

    def state(self) -> np.ndarray:
        """Global state per environment: every agent's full observation, concatenated (as mpe2)."""
        _, teacher_obs = self.observe()
        return teacher_obs.reshape(self.num_envs, -1)


# numpy's reductions over a short axis (2 for x/y, N agents or landmarks) cost a lot per
# element, whereas one call has a low fixed cost; whole-array operations on the slices have the
# opposite profile. Small arrays (few environments) take the reduction, large ones the slices.
# Both go left to right, so the results are identical.
_SMALL = 2048


def _reduce(ufunc: np.ufunc, x: np.ndarray, axis: int = -1, dtype=None) -> np.ndarray:
    """``ufunc.reduce(x, axis)`` for a short axis, fast for any batch size (bools: pass dtype)."""
    if x.size <= _SMALL:
        return ufunc.reduce(x, axis=axis, dtype=dtype)
    parts = np.moveaxis(x, axis, 0)
    total = parts[0] if dtype is None else parts[0].astype(dtype)
    for part in parts[1:]:
        total = ufunc(total, part, dtype=dtype)
    return total


def _norm(vectors: np.ndarray) -> np.ndarray:
    """Euclidean norm over a last axis of length 2, as mpe2's ``sqrt(sum(square(v)))``."""
    squared = _reduce(np.add, vectors * vectors)
    return np.sqrt(squared, out=squared)
