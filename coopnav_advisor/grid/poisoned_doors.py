"""PoisonedDoors (PD): the paper's opening example of an imitation gap (appendix A.5.1).

An agent faces four doors. Door 0 is locked by a fixed 10-symbol code over {0, 1, 2} and always
pays +1 once the whole code is entered. One of doors 1..3, drawn uniformly per episode, pays +2;
the other two pay -2. The expert knows which door is good and opens it directly (it never takes
door 0); a student that cannot see the good door can at best learn to enter the code (+1), while
imitating the expert blindly gives an expected reward of (2 - 2 - 2) / 3 = -2/3.

Actions (``Discrete(7)``)
    0, 1, 2   code symbols
    3 .. 6    open door 0 .. 3 (action ``3 + k`` opens door ``k``)

Observation (``Discrete(4)``), one integer (appendix A.5.10)
    0  choosing: no door chosen yet
    1  door 0 chosen, no code symbol entered yet
    2  entering the code (at least one correct symbol entered)
    3  done (a door was opened, the code was entered or entered wrongly, or time ran out)
The observation does not say how many symbols have been entered: a policy must remember it
(the paper's model is an LSTM).

Rules and rewards
    - Choosing: a code symbol does nothing (reward 0, still choosing); door 0 moves to
      "door 0 chosen" (reward 0); door k in 1..3 ends the episode with +2 if k is the good door,
      else -2.
    - Entering the code (observations 1 and 2): the correct next symbol advances the code
      (reward 0); after the 10th correct symbol the episode ends with +1. Any other action (a
      wrong symbol or a door) ends the episode with 0.
    - Time limit ``max_steps`` (default 100, the paper's released code; 11 = one door + ten
      symbols is the shortest limit that still lets the code be entered): the episode is truncated
      with reward 0. Symbols pressed before choosing a door are no-ops, so with 100 steps a
      policy can dither for a long time before it commits to a door.

Expert (``expert_action``): opens the good door when choosing; enters the correct next symbol
when entering the code (so that states reached only by the student are still supervised); 0 when
done.

Arguments
    code        the door-0 code, a sequence of symbols in {0, 1, 2} (default ``DEFAULT_CODE``,
                10 symbols, fixed for all episodes)
    max_steps   time limit, >= 1 + len(code) so that the code can be entered (default 100)

Two views of one implementation: ``BatchedPoisonedDoors`` steps ``num_envs`` episodes at once in
numpy (used for training), ``PoisonedDoorsEnv`` is the Gymnasium ``Env`` over a batch of one.
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

NUM_DOORS = 4
NUM_SYMBOLS = 3
NUM_ACTIONS = NUM_SYMBOLS + NUM_DOORS
NUM_OBSERVATIONS = 4
CHOOSING, CHOSE_CODE_DOOR, ENTERING_CODE, DONE = 0, 1, 2, 3
#: The fixed code that opens door 0: the released code's (Python's ``random`` seeded with the code
#: length, 10, then ten ``randint(0, 2)``; checked by the tests). Any fixed code makes the same task.
DEFAULT_CODE: tuple[int, ...] = (2, 0, 1, 1, 2, 0, 0, 1, 1, 1)
DEFAULT_MAX_STEPS = 100

__all__ = [
    "BatchedPoisonedDoors",
    "PoisonedDoorsEnv",
    "expert_action",
    "DEFAULT_CODE",
    "NUM_ACTIONS",
    "NUM_OBSERVATIONS",
]


def _check_code(code: Sequence[int]) -> np.ndarray:
    arr = np.asarray(code)
    if arr.ndim != 1 or arr.size == 0 or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"code must be a non-empty sequence of integers in {{0, 1, 2}}, got {code!r}")
    if ((arr < 0) | (arr >= NUM_SYMBOLS)).any():
        raise ValueError(f"code symbols must be in {{0, 1, 2}}, got {list(arr)}")
    return arr.astype(np.int64)


def expert_action(
    observation: np.ndarray, code_index: np.ndarray, good_door: np.ndarray, code: Sequence[int] = DEFAULT_CODE
) -> np.ndarray:
    """The expert's action for arrays of states (observation, symbols entered, good door in 1..3)."""
    code_arr = _check_code(code)
    obs = np.asarray(observation)
    idx = np.minimum(np.asarray(code_index), code_arr.size - 1)
    entering = (obs == CHOSE_CODE_DOOR) | (obs == ENTERING_CODE)
    return np.where(
        obs == CHOOSING, NUM_SYMBOLS + np.asarray(good_door), np.where(entering, code_arr[idx], 0)
    ).astype(np.int64)


class BatchedPoisonedDoors:
    """``num_envs`` PoisonedDoors episodes stepped together in numpy (no automatic reset).

    ``step`` returns the post-step observations (3 for episodes that just ended); call
    ``reset_done(done)`` to start new episodes where ``done`` is true.
    """

    observation_size = NUM_OBSERVATIONS
    num_actions = NUM_ACTIONS

    def __init__(
        self, num_envs: int, code: Sequence[int] = DEFAULT_CODE, max_steps: int = DEFAULT_MAX_STEPS,
        seed: int | None = None
    ) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.code = _check_code(code)
        if not isinstance(max_steps, (int, np.integer)) or max_steps < 1 + self.code.size:
            raise ValueError(
                f"max_steps must be an integer >= 1 + len(code) = {1 + self.code.size}, got {max_steps!r}"
            )
        self.num_envs = int(num_envs)
        self.max_steps = int(max_steps)
        self.rng = np.random.default_rng(seed)
        n = self.num_envs
        self.phase = np.full(n, DONE, dtype=np.int64)
        self.code_index = np.zeros(n, dtype=np.int64)
        self.good_door = np.ones(n, dtype=np.int64)
        self.t = np.zeros(n, dtype=np.int64)

    def reset(self, seed: int | None = None, goals: np.ndarray | None = None) -> np.ndarray:
        """Start new episodes in every environment; returns observations (num_envs,) int64.

        ``goals`` (num_envs,) in 1..3 fixes the good doors of these episodes (balanced evaluation).
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        obs = self.reset_done(np.ones(self.num_envs, dtype=bool))
        if goals is not None:
            goals = np.asarray(goals, dtype=np.int64)
            if goals.shape != (self.num_envs,) or ((goals < 1) | (goals >= NUM_DOORS)).any():
                raise ValueError(f"goals must have shape ({self.num_envs},) with values in 1..3, got {goals}")
            self.good_door[:] = goals
        return obs

    def reset_done(self, done: np.ndarray) -> np.ndarray:
        """Start new episodes where ``done``; returns all current observations."""
        done = np.asarray(done, dtype=bool)
        k = int(done.sum())
        if k:
            self.phase[done] = CHOOSING
            self.code_index[done] = 0
            self.t[done] = 0
            self.good_door[done] = self.rng.integers(1, NUM_DOORS, size=k)
        return self.phase.copy()

    def expert_actions(self) -> np.ndarray:
        """The expert's action in every environment's current state, (num_envs,) int64."""
        return expert_action(self.phase, self.code_index, self.good_door, self.code)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Apply ``actions`` (num_envs,) in 0..6; returns obs, rewards, terminated, truncated, info."""
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"actions must be integers of shape ({self.num_envs},), got {a.dtype} {a.shape}")
        if ((a < 0) | (a >= NUM_ACTIONS)).any():
            raise ValueError(f"actions must be in 0..{NUM_ACTIONS - 1}, got {a}")
        if (self.phase == DONE).any():
            raise RuntimeError("step() called on a finished episode; call reset_done() first")
        phase = self.phase
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        terminated = np.zeros(self.num_envs, dtype=bool)

        choosing = phase == CHOOSING
        other_door = choosing & (a > NUM_SYMBOLS)
        rewards[other_door] = np.where(a[other_door] - NUM_SYMBOLS == self.good_door[other_door], 2.0, -2.0)
        terminated |= other_door
        to_code = choosing & (a == NUM_SYMBOLS)

        entering = (phase == CHOSE_CODE_DOOR) | (phase == ENTERING_CODE)
        expected = self.code[np.minimum(self.code_index, self.code.size - 1)]
        correct = entering & (a == expected)
        terminated |= entering & ~correct
        self.code_index[correct] += 1
        finished = correct & (self.code_index == self.code.size)
        rewards[finished] = 1.0
        terminated |= finished

        new_phase = phase.copy()
        new_phase[to_code] = CHOSE_CODE_DOOR
        new_phase[correct] = ENTERING_CODE
        self.t += 1
        truncated = ~terminated & (self.t >= self.max_steps)
        new_phase[terminated | truncated] = DONE
        self.phase = new_phase
        return self.phase.copy(), rewards, terminated, truncated, {}


class PoisonedDoorsEnv(gym.Env):
    """Gymnasium view of PoisonedDoors (one episode, a ``BatchedPoisonedDoors`` of one)."""

    metadata = {"render_modes": ["ansi"]}

    def __init__(self, code: Sequence[int] = DEFAULT_CODE, max_steps: int = DEFAULT_MAX_STEPS,
                 render_mode: str | None = None) -> None:
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode must be None or 'ansi', got {render_mode!r}")
        self.core = BatchedPoisonedDoors(1, code=code, max_steps=max_steps)
        self.observation_space = spaces.Discrete(NUM_OBSERVATIONS)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self.render_mode = render_mode

    def _info(self) -> dict[str, Any]:
        return {"expert_action": int(self.core.expert_actions()[0]), "good_door": int(self.core.good_door[0])}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self.core.rng = self.np_random
        obs = self.core.reset()
        return int(obs[0]), self._info()

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        if np.ndim(action) != 0 or not float(action).is_integer() or not 0 <= int(action) < NUM_ACTIONS:
            raise ValueError(f"action must be an integer in 0..{NUM_ACTIONS - 1}, got {action!r}")
        obs, r, term, trunc, _ = self.core.step(np.array([int(action)], dtype=np.int64))
        return int(obs[0]), float(r[0]), bool(term[0]), bool(trunc[0]), self._info()

    def render(self) -> str | None:
        if self.render_mode == "ansi":
            names = ["choosing", "door 0 chosen", "entering code", "done"]
            return f"{names[self.core.phase[0]]} (symbols entered: {self.core.code_index[0]}, t={self.core.t[0]})"
        return None
