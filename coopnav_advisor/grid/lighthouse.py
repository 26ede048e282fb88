"""2D-Lighthouse (2D-LH): find the lit corner with a limited view (appendix A.5.2, A.5.10, A.10).

The world is the square grid ``{-R, ..., R}^2`` (``R = world_radius``, 15 in the paper, so 31 x 31
cells). One of the four corners, drawn uniformly per episode, holds the goal; the other three are
"wrong corners". The agent starts in the centre ``(0, 0)``. It is ``f^i``-restricted: it sees the
cells within Chebyshev distance ``i = view_radius`` of itself and remembers every corner it has
ever seen (a corner is seen once the agent has come within distance ``i`` of it).

Actions (``Discrete(4)``): 0 = +x, 1 = +y, 2 = -x, 3 = -y. A move off the grid leaves the agent
in place.

Rewards: 0.99 on reaching the goal corner (the episode terminates), -1 on the step that reaches
the time limit ``max_steps`` (1000; the episode is truncated), -0.01 on every other step.

Observation. The agent's view is summarised, as in the paper's code, by a tuple of six numbers:

- for each corner ``k`` (order ``CORNER_SIGNS``: (-,-), (-,+), (+,-), (+,+)) one of
  ``EMPTY = 0, GOAL = 1, WRONG_CORNER = 2, WALL = 3``: the corner's content if it has been seen,
  otherwise what lies ``i`` cells from the agent toward that corner (diagonally, clipped to the
  grid): ``WALL`` if that cell is on the grid's edge (a wall is in view on that side), else
  ``EMPTY``;
- ``border`` in 0..4: whether the agent stands on the grid's edge. Edges are numbered like the
  actions (0: x = R, 1: y = R, 2: x = -R, 3: y = -R). It is the last action if the agent stands on
  the edge that action pushes toward (or if there was no last action, 4), else the first edge the
  agent stands on, else 4;
- ``last_action`` in 0..4 (4 = none yet).

The tuple is one-hot encoded over all ``4^4 * 5 * 5 = 6400`` combinations (``OBS_SIZE``), so a
linear map followed by a softmax can represent any policy of the tuple, i.e. any
``f^i``-restricted policy in the sense of the paper (its Proposition 1). The batched core returns
the index of the hot feature (``obs_index``); the Gymnasium view returns the one-hot vector.

Expert (``expert_action``): a rule-based ``f^j``-restricted teacher, a function of the tuple at
view radius ``j = expert_view_radius`` (its own memory of seen corners):

1. goal seen: head for it, moving along x until standing on the goal's x-edge, then along y;
2. otherwise move away from the seen wrong corners: target the next unseen corner after a seen
   wrong one along the perimeter cycle (-,-) -> (-,+) -> (+,+) -> (+,-) -> (-,-), or corner
   (-,-) if none is seen; reach it the same way, x first, which in effect walks to a wall and then
   follows it from corner to corner.

For ``j >= R`` every corner is seen from the start and the teacher goes straight to the goal
(``2R`` steps, optimal). For smaller ``j`` it is a wall-following explorer: a good ``f^j`` policy,
not a proven optimum. Its exact mean episode length is ``expert_mean_episode_length(R, j)``.

Arguments
    world_radius        R >= 1 (default 15)
    view_radius         i >= 1, the agent's view (default 1)
    expert_view_radius  j >= 1, the teacher's view (default: equal to i, no imitation gap)
    max_steps           time limit >= 1 (default 1000)

Two views of one implementation: ``BatchedLighthouse`` steps ``num_envs`` episodes at once in
numpy (used for training), ``LighthouseEnv`` is the Gymnasium ``Env`` over a batch of one.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

EMPTY, GOAL, WRONG_CORNER, WALL = 0, 1, 2, 3
NUM_ACTIONS = 4
NO_ACTION = 4
#: Corner k sits at ``R * CORNER_SIGNS[k]``.
CORNER_SIGNS = np.array([(-1, -1), (-1, 1), (1, -1), (1, 1)], dtype=np.int64)
#: Action a moves the agent by ``ACTION_DELTAS[a]``; edge a is the edge that action pushes toward.
ACTION_DELTAS = np.array([(1, 0), (0, 1), (-1, 0), (0, -1)], dtype=np.int64)
#: Perimeter cycle (-,-) -> (-,+) -> (+,+) -> (+,-): NEXT_CORNER[k] follows k, PREV_CORNER[k] precedes k.
NEXT_CORNER = np.array([1, 3, 0, 2], dtype=np.int64)
PREV_CORNER = np.array([2, 0, 3, 1], dtype=np.int64)
_CYCLE = (0, 1, 3, 2)
_CORNER_IDS = np.arange(4)[None]
_FAR = np.iinfo(np.int64).max
OBS_SIZE = 4**4 * 5 * 5

__all__ = [
    "BatchedLighthouse",
    "LighthouseEnv",
    "expert_action",
    "obs_index",
    "expert_mean_episode_length",
    "OBS_SIZE",
    "NUM_ACTIONS",
]


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def obs_index(tuples: np.ndarray) -> np.ndarray:
    """Index of the hot feature for observation tuples (..., 6) -> (...,) in [0, OBS_SIZE)."""
    t = np.asarray(tuples, dtype=np.int64)
    return t[..., 0] + 4 * t[..., 1] + 16 * t[..., 2] + 64 * t[..., 3] + 256 * t[..., 4] + 1280 * t[..., 5]


def expert_action(tuples: np.ndarray) -> np.ndarray:
    """The rule-based teacher's action for observation tuples (..., 6) at its own view radius."""
    t = np.asarray(tuples, dtype=np.int64)
    corners, border = t[..., :4], t[..., 4]
    goal_seen = (corners == GOAL).any(-1)
    goal_corner = (corners == GOAL).argmax(-1)
    wrong = corners == WRONG_CORNER
    explore = np.zeros(t.shape[:-1], dtype=np.int64)
    found = np.zeros(t.shape[:-1], dtype=bool)
    for k in _CYCLE:  # first corner along the cycle that is unseen-wrong and follows a wrong one
        hit = ~found & ~wrong[..., k] & wrong[..., PREV_CORNER[k]]
        explore[hit] = k
        found |= hit
    target = np.where(goal_seen, goal_corner, explore)
    signs = CORNER_SIGNS[target]
    ax = np.where(signs[..., 0] > 0, 0, 2)
    ay = np.where(signs[..., 1] > 0, 1, 3)
    return np.where(border == ax, ay, ax).astype(np.int64)


class BatchedLighthouse:
    """``num_envs`` 2D-Lighthouse episodes stepped together in numpy (no automatic reset).

    ``reset``/``step``/``reset_done`` return observation indices (num_envs,) int64; ``step`` gives
    the post-step observation of episodes that just ended; call ``reset_done(done)`` to restart them.
    """

    observation_size = OBS_SIZE
    num_actions = NUM_ACTIONS

    def __init__(
        self,
        num_envs: int,
        world_radius: int = 15,
        view_radius: int = 1,
        expert_view_radius: int | None = None,
        max_steps: int = 1000,
        seed: int | None = None,
    ) -> None:
        self.num_envs = _check_int("num_envs", num_envs, 1)
        self.world_radius = _check_int("world_radius", world_radius, 1)
        self.view_radius = _check_int("view_radius", view_radius, 1)
        self.expert_view_radius = _check_int(
            "expert_view_radius", view_radius if expert_view_radius is None else expert_view_radius, 1
        )
        self.max_steps = _check_int("max_steps", max_steps, 1)
        self.rng = np.random.default_rng(seed)
        n = self.num_envs
        self.corners = self.world_radius * CORNER_SIGNS  # (4, 2)
        self.pos = np.zeros((n, 2), dtype=np.int64)
        self.goal = np.zeros(n, dtype=np.int64)
        self.closest = np.zeros((n, 4), dtype=np.int64)  # min Chebyshev distance ever to each corner
        self.t = np.zeros(n, dtype=np.int64)
        self.last_action = np.full(n, NO_ACTION, dtype=np.int64)
        self.done = np.ones(n, dtype=bool)
        self._tuples: np.ndarray | None = None
        self._rows = np.arange(n)

    # -- state ----------------------------------------------------------------------------------
    def _update_seen(self) -> None:
        dist = np.abs(self.pos[:, None, :] - self.corners[None]).max(-1)
        np.minimum(self.closest, dist, out=self.closest)

    def reset(self, seed: int | None = None, goals: np.ndarray | None = None) -> np.ndarray:
        """Start new episodes everywhere; returns observation indices (num_envs,).

        ``goals`` (num_envs,) in 0..3 fixes the goal corners of these episodes (balanced evaluation).
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        obs = self.reset_done(np.ones(self.num_envs, dtype=bool))
        if goals is not None:
            goals = np.asarray(goals, dtype=np.int64)
            if goals.shape != (self.num_envs,) or ((goals < 0) | (goals > 3)).any():
                raise ValueError(f"goals must have shape ({self.num_envs},) with values in 0..3, got {goals}")
            self.goal[:] = goals
            self._tuples = None
            obs = obs_index(self._student_tuples())
        return obs

    def reset_done(self, done: np.ndarray) -> np.ndarray:
        """Start new episodes where ``done``; returns all current observation indices."""
        done = np.asarray(done, dtype=bool)
        k = int(done.sum())
        if k:
            self.pos[done] = 0
            self.goal[done] = self.rng.integers(0, 4, size=k)
            self.closest[done] = _FAR
            self.t[done] = 0
            self.last_action[done] = NO_ACTION
            self.done[done] = False
            self._update_seen()
            self._tuples = None
        return obs_index(self._student_tuples())

    def _student_tuples(self) -> np.ndarray:
        """The student's observation tuples, cached until the state changes."""
        if self._tuples is None:
            self._tuples = self.observation_tuples(self.view_radius)
        return self._tuples

    def observation_tuples(self, view_radius: int) -> np.ndarray:
        """The (num_envs, 6) observation tuples of an agent with the given view radius."""
        R = self.world_radius
        seen = self.closest <= view_radius  # (n, 4)
        content = np.where(_CORNER_IDS == self.goal[:, None], GOAL, WRONG_CORNER)
        # the cell view_radius steps toward each corner, clipped to the grid; on the edge -> WALL
        cells = self.pos[:, None, :] + view_radius * CORNER_SIGNS[None]  # (n, 4, 2)
        edge = (np.abs(cells) >= R).any(-1)
        out = np.empty((self.num_envs, 6), dtype=np.int64)
        out[:, :4] = np.where(seen, content, np.where(edge, WALL, EMPTY))
        on_edge = np.concatenate([self.pos == R, self.pos == -R], axis=1)  # edges 0..3
        la = self.last_action
        pushed = (la == NO_ACTION) | on_edge[self._rows, np.minimum(la, 3)]
        out[:, 4] = np.where(pushed, la, np.where(on_edge.any(1), on_edge.argmax(1), 4))
        out[:, 5] = la
        return out

    def expert_actions(self) -> np.ndarray:
        """The ``f^j`` teacher's action in every environment, (num_envs,) int64."""
        if self.expert_view_radius == self.view_radius:
            return expert_action(self._student_tuples())
        return expert_action(self.observation_tuples(self.expert_view_radius))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Apply ``actions`` (num_envs,) in 0..3; returns obs, rewards, terminated, truncated, info."""
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"actions must be integers of shape ({self.num_envs},), got {a.dtype} {a.shape}")
        if ((a < 0) | (a >= NUM_ACTIONS)).any():
            raise ValueError(f"actions must be in 0..{NUM_ACTIONS - 1}, got {a}")
        if self.done.any():
            raise RuntimeError("step() called on a finished episode; call reset_done() first")
        R = self.world_radius
        self.pos = np.maximum(np.minimum(self.pos + ACTION_DELTAS[a], R), -R)
        self.last_action = a.astype(np.int64)
        self._tuples = None
        self.t += 1
        self._update_seen()
        terminated = (self.pos == self.corners[self.goal]).all(1)
        truncated = ~terminated & (self.t >= self.max_steps)
        rewards = np.where(terminated, 0.99, np.where(truncated, -1.0, -0.01)).astype(np.float32)
        self.done = terminated | truncated
        return obs_index(self._student_tuples()), rewards, terminated, truncated, {}


def expert_mean_episode_length(
    world_radius: int = 15, expert_view_radius: int = 1, max_steps: int = 1000
) -> float:
    """Exact mean episode length of the (deterministic) teacher over the four goal corners."""
    env = BatchedLighthouse(4, world_radius, expert_view_radius, expert_view_radius, max_steps)
    env.reset(goals=np.arange(4))
    lengths = np.zeros(4, dtype=np.int64)
    alive = np.ones(4, dtype=bool)
    while alive.any():
        env.done[:] = False
        env.step(env.expert_actions())
        lengths[alive] = env.t[alive]
        alive &= ~env.done
    return float(lengths.mean())


class LighthouseEnv(gym.Env):
    """Gymnasium view of 2D-Lighthouse (a ``BatchedLighthouse`` of one); one-hot observations."""

    metadata = {"render_modes": ["ansi"]}

    def __init__(
        self,
        world_radius: int = 15,
        view_radius: int = 1,
        expert_view_radius: int | None = None,
        max_steps: int = 1000,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode must be None or 'ansi', got {render_mode!r}")
        self.core = BatchedLighthouse(1, world_radius, view_radius, expert_view_radius, max_steps)
        self.observation_space = spaces.Box(0.0, 1.0, shape=(OBS_SIZE,), dtype=np.float32)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self.render_mode = render_mode

    def _obs(self, index: np.ndarray) -> np.ndarray:
        onehot = np.zeros(OBS_SIZE, dtype=np.float32)
        onehot[index[0]] = 1.0
        return onehot

    def _info(self) -> dict[str, Any]:
        return {
            "expert_action": int(self.core.expert_actions()[0]),
            "obs_tuple": self.core.observation_tuples(self.core.view_radius)[0].copy(),
            "position": self.core.pos[0].copy(),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.core.rng = self.np_random
        return self._obs(self.core.reset()), self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        if np.ndim(action) != 0 or not float(action).is_integer() or not 0 <= int(action) < NUM_ACTIONS:
            raise ValueError(f"action must be an integer in 0..{NUM_ACTIONS - 1}, got {action!r}")
        obs, r, term, trunc, _ = self.core.step(np.array([int(action)], dtype=np.int64))
        return self._obs(obs), float(r[0]), bool(term[0]), bool(trunc[0]), self._info()

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        R = self.core.world_radius
        rows = []
        for y in range(R, -R - 1, -1):
            row = ""
            for x in range(-R, R + 1):
                if (x, y) == tuple(self.core.pos[0]):
                    row += "A"
                elif abs(x) == R and abs(y) == R:
                    k = int(np.flatnonzero((CORNER_SIGNS == (np.sign(x), np.sign(y))).all(1))[0])
                    row += "G" if k == self.core.goal[0] else "x"
                else:
                    row += "."
            rows.append(row)
        return "\n".join(rows)
