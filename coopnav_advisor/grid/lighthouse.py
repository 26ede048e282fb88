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

The tuple takes ``4^4 * 5 * 5 = 6400`` values (``OBS_SIZE``); the batched core returns its index
(``obs_index``), the Gymnasium view its one-hot vector. A linear map of either encoding below,
then a softmax, can represent any policy of the tuple, i.e. any ``f^i``-restricted policy in the
sense of the paper (its Proposition 1):

- one-hot: one feature per tuple value;
- the released code's factorial design (``design_features``): the full-rank treatment coding
  that ``patsy`` gives the six-way interaction of the tuple's entries as factors, with an
  intercept (its ``FactorialDesignCornerSensor(degree=-1)``): also 6400 binary features, but a
  tuple activates 1 to 13 of them (the intercept and the codes of sub-interactions it shares with
  other tuples), so what is learnt for one tuple carries over to similar ones.

Teachers: rule-based ``f^j``-restricted policies, functions of the tuple at view radius
``j = expert_view_radius`` (its own memory of seen corners). ``teacher`` picks one:

- ``"released"`` (default; ``released_expert_action``): the decision list of the paper's released
  code, in this order: a seen goal is approached along one axis to an edge, then along the other
  (which axis first depends on the corner); a single seen wrong corner, or two seen wrong corners
  on one side, send the agent away along the axis that leaves them; an agent on an edge whose four
  corner views are alike turns (a quarter turn, +x -> +y -> -x -> -y) when it has just pushed
  into that edge or sees wrong corners, else keeps going; a move that has brought a wall into view
  on its side turns the agent the same way; otherwise it keeps its last action (+y at the
  start). It is optimal:
  its exact mean episode length is the released code's optimum
  ``optimal_mean_episode_length(R, j) = (8 j + 20 (R - j)) / 4`` for every ``j <= R``.
- ``"wall_follower"`` (``expert_action``, this library's first teacher): a seen goal is
  approached along x, then y; otherwise the agent targets the next unseen corner after a seen
  wrong one along the perimeter cycle (-,-) -> (-,+) -> (+,+) -> (+,-), or (-,-) if none is seen,
  the same way, which walks to a wall and follows it from corner to corner. Optimal only for
  ``j >= R``; for smaller ``j`` it takes longer than the released teacher (73 against 72 steps
  at j = 1, 57 against 48 at j = 9, for R = 15).

Either way ``expert_mean_episode_length(R, j, teacher=...)`` is its exact mean episode length
over the four goal corners; for ``j >= R`` both go straight to the goal (``2R`` steps).

Arguments
    world_radius        R >= 1 (default 15)
    view_radius         i >= 1, the agent's view (default 1)
    expert_view_radius  j >= 1, the teacher's view (default: equal to i, no imitation gap)
    max_steps           time limit >= 1 (default 1000)
    teacher             "released" (default) or "wall_follower" (see above)

Two views of one implementation: ``BatchedLighthouse`` steps ``num_envs`` episodes at once in
numpy (used for training), ``LighthouseEnv`` is the Gymnasium ``Env`` over a batch of one.
"""

from __future__ import annotations

import hashlib
import itertools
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
    "released_expert_action",
    "teacher_action",
    "TEACHERS",
    "obs_index",
    "design_features",
    "expert_mean_episode_length",
    "optimal_mean_episode_length",
    "released_test_goals",
    "TEST_GOALS",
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


#: Levels of the tuple's six entries (four corners, border, last action).
_TUPLE_LEVELS = (4, 4, 4, 4, 5, 5)


def _design_subterms(num_factors: int) -> list[frozenset]:
    """patsy's coding of the interaction of all factors, given an intercept: the interaction is
    expanded into every non-empty subset of its factors, each coded reduced (treatment contrasts,
    level 0 dropped), shortest first; then, while a subterm is another one plus a single reduced
    factor, the pair merges into the shorter one with that factor coded full (every level).
    A subterm is a set of (factor, full) pairs."""
    subsets = sorted((s for r in range(1, num_factors + 1) for s in itertools.combinations(range(num_factors), r)),
                     key=len)
    terms = [frozenset((f, False) for f in s) for s in subsets]
    merged = True
    while merged:
        merged = False
        for i, short in enumerate(terms):
            long = next((j for j in range(i + 1, len(terms)) if len(terms[j]) == len(short) + 1 and terms[j] > short),
                        None)
            if long is not None:
                (extra,) = terms[long] - short
                terms[long] = short | {(extra[0], True)}
                terms.pop(i)
                merged = True
                break
    return terms


def design_features() -> np.ndarray:
    """(OBS_SIZE, 13) int64: the released factorial design's active features of every observation
    index, in 0..OBS_SIZE-1, padded with OBS_SIZE (see the module docstring). Feature 0 is the
    intercept; checked against ``patsy.dmatrix`` in the tests."""
    index = np.arange(OBS_SIZE)
    tuples = np.stack([index // 4**k % 4 for k in range(4)] + [index // 256 % 5, index // 1280], axis=1)
    columns = [np.zeros(OBS_SIZE, dtype=np.int64)]  # the intercept
    offset = 1
    for term in _design_subterms(len(_TUPLE_LEVELS)):
        active = np.ones(OBS_SIZE, dtype=bool)
        code = np.zeros(OBS_SIZE, dtype=np.int64)
        size = 1
        for factor, full in sorted(term):
            levels = _TUPLE_LEVELS[factor] - (0 if full else 1)
            value = tuples[:, factor] - (0 if full else 1)
            active &= value >= 0
            code = code * levels + np.maximum(value, 0)
            size *= levels
        columns.append(np.where(active, offset + code, OBS_SIZE))
        offset += size
    assert offset == OBS_SIZE  # full rank: as many features as tuple values
    table = np.sort(np.stack(columns, axis=1), axis=1)
    width = int((table < OBS_SIZE).sum(1).max())
    return table[:, :width]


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


def released_expert_action(tuples: np.ndarray) -> np.ndarray:
    """The released code's teacher (see the module docstring) for observation tuples (..., 6)."""
    t = np.asarray(tuples, dtype=np.int64)
    # corners in CORNER_SIGNS order; named by the released code's picture of the grid (x down, y right)
    tl, tr, bl, br, hit, last = (t[..., k] for k in range(6))
    down, right, up, left = 0, 1, 2, 3  # +x, +y, -x, -y
    wrong = {name: c == WRONG_CORNER for name, c in (("tl", tl), ("tr", tr), ("bl", bl), ("br", br))}

    def only(*names: str) -> np.ndarray:  # exactly these corners (of the four) are seen wrong ones
        yes = np.logical_and.reduce([wrong[n] for n in names])
        return yes & ~np.logical_or.reduce([wrong[n] for n in wrong if n not in names])

    def toward(first: int, then: int) -> np.ndarray:  # push toward edge ``first`` until on it, then ``then``
        return np.where(hit != first, first, then)

    same_view = (tl == tr) & (tr == bl) & (bl == br)
    turn = np.array([right, up, left, down, right])[last]  # +x -> +y -> -x -> -y -> +x (none: +y)
    rules = [  # (condition, action), first match wins
        (tr == GOAL, toward(right, up)),
        (br == GOAL, toward(down, right)),
        (bl == GOAL, toward(left, down)),
        (tl == GOAL, toward(up, left)),
        (only("tr"), np.full_like(last, left)),
        (only("br"), np.full_like(last, up)),
        (only("bl"), np.full_like(last, right)),
        (only("tl"), np.full_like(last, down)),
        (only("tr", "br"), np.full_like(last, left)),
        (only("br", "bl"), np.full_like(last, up)),
        (only("bl", "tl"), np.full_like(last, right)),
        (only("tl", "tr"), np.full_like(last, down)),
        ((hit != NO_ACTION) & same_view, np.where((tr == WRONG_CORNER) | (last == hit), turn, last)),
        ((last == right) & (tr == WALL), np.full_like(last, up)),
        ((last == up) & (tl == WALL), np.full_like(last, left)),
        ((last == left) & (bl == WALL), np.full_like(last, down)),
        ((last == down) & (br == WALL), np.full_like(last, right)),
        (last == NO_ACTION, np.full_like(last, right)),
    ]
    return np.select([c for c, _ in rules], [a for _, a in rules], default=last).astype(np.int64)


#: The teachers a ``BatchedLighthouse`` can use (module docstring).
TEACHERS = {"released": released_expert_action, "wall_follower": expert_action}


def teacher_action(tuples: np.ndarray, teacher: str = "released") -> np.ndarray:
    """The action of ``teacher`` (a name in ``TEACHERS``) for observation tuples (..., 6)."""
    if teacher not in TEACHERS:
        raise ValueError(f"teacher must be one of {', '.join(TEACHERS)}, got {teacher!r}")
    return TEACHERS[teacher](tuples)


def optimal_mean_episode_length(world_radius: int = 15, view_radius: int = 1) -> float:
    """The released code's optimal mean episode length of an ``f^i`` agent (its early stop and
    its "near optimal" test use it): ``(8 i + 10 tau) / 4`` with ``tau = 2 (R - i)``, for i <= R.
    The released teacher attains it exactly."""
    i = min(view_radius, world_radius)
    return 0.25 * (8 * i + 10 * 2 * (world_radius - i))


#: Validation goal sets: the released test set's corners (``released_test_goals``), or each corner equally often.
TEST_GOALS = ("released", "balanced")
#: The released test's first episode seed (``2**31 - 1 + TEST_SEED_OFFSET + k`` for episode k).
RELEASED_TEST_SEED = 2**31 - 1


def released_test_goals(episodes: int = 200) -> np.ndarray:
    """The goal corner (index in ``CORNER_SIGNS`` order) of each episode of the released test set.

    The released code tests every run on the same episodes: episode k is seeded with
    ``2**31 - 1 + k``, through gym's ``seeding.np_random`` (the seed's SHA-512, its first 8 bytes
    read as 32-bit words seeding a ``RandomState``), whose first ``randint(0, 4)`` is the goal.
    These corners are not balanced (50, 51, 57 and 42 of the 200), and the released teacher's mean
    length on them is not the formula's: 70.6 steps at i = 1 against 72, so the released "below 1.1
    x optimal" test is 1.12 x the test set's own optimum. The values are checked against the
    released environment in the tests.
    """
    _check_int("episodes", episodes, 1)
    goals = np.empty(episodes, dtype=np.int64)
    for k in range(episodes):
        digest = hashlib.sha512(str(RELEASED_TEST_SEED + k).encode()).digest()[:8]
        words = [int.from_bytes(digest[w:w + 4], "little") for w in (0, 4)]
        while words and words[-1] == 0:  # gym drops the big integer's leading zero words
            words.pop()
        goals[k] = np.random.RandomState(words or [0]).randint(0, len(CORNER_SIGNS))
    return goals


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
        teacher: str = "released",
    ) -> None:
        if teacher not in TEACHERS:
            raise ValueError(f"teacher must be one of {', '.join(TEACHERS)}, got {teacher!r}")
        self.teacher = teacher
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
            return teacher_action(self._student_tuples(), self.teacher)
        return teacher_action(self.observation_tuples(self.expert_view_radius), self.teacher)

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
    world_radius: int = 15, expert_view_radius: int = 1, max_steps: int = 1000, teacher: str = "released"
) -> float:
    """Exact mean episode length of the (deterministic) teacher over the four goal corners."""
    env = BatchedLighthouse(4, world_radius, expert_view_radius, expert_view_radius, max_steps, teacher=teacher)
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
        teacher: str = "released",
    ) -> None:
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode must be None or 'ansi', got {render_mode!r}")
        self.core = BatchedLighthouse(1, world_radius, view_radius, expert_view_radius, max_steps, teacher=teacher)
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
