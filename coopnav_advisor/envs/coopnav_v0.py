"""
# CoopNav (limited-visibility Cooperative Navigation)

| Import             | `from coopnav_advisor.envs import coopnav_v0`               |
|--------------------|-------------------------------------------------------------|
| Actions            | Continuous                                                  |
| Parallel API       | Yes (`coopnav_v0.parallel_env`); AEC via `coopnav_v0.env`   |
| Agents             | `agents = [agent_0, agent_1, agent_2]` (N = 3 by default)   |
| Action shape       | (5,)  Box(0.0, 1.0)                                         |
| Observation shape  | (4N+2,) = (14,), or (6N+1,) = (19,) with visibility flags   |
| State shape        | (N (4N+2),) = (42,)                                         |

N agents must cover N landmarks while avoiding each other: the task of MPE's `simple_spread`,
as used by the ADVISOR paper (Weihs et al., NeurIPS 2021), with one addition: each agent sees
other agents and landmarks only within a *visibility radius*. A teacher that was trained with
full visibility supervises students that see less; that difference is the imitation gap.

### Observation

Agent i observes, in order, `[vel_i (2), pos_i (2), landmark_j - pos_i for every landmark j
(2N), pos_k - pos_i for every other agent k in index order (2(N-1))]`: 14 numbers for N = 3, no
communication channel. An entity is visible when its distance to the agent is strictly less than
`visibility`; an invisible entity's relative position is all zeros, as in the paper's code. With
`visibility_flags=True`, 2N-1 flags (one per landmark, then one per other agent; 1 = visible)
are appended so that "unseen" and "right here" can be told apart.

`infos[agent]["teacher_obs"]` always holds the full-visibility observation (4N+2 numbers), which
is what a full-visibility teacher acts on.

### Actions

A 5-vector in [0, 1], `[no-op, -x, +x, -y, +y]`, as mpe2's continuous simple_spread; the force
on the agent is `5.0 * (a[2] - a[1], a[4] - a[3])`. Values outside [0, 1] are clipped silently
(as mpe2's wrapper clips them). A policy usually emits a softmax over 5 logits.

### Physics

dt 0.1, damping 0.25, mass 1, agent radius 0.15, landmark radius 0.05, softplus contact force
100 with margin 1e-3 between agents; agents and landmarks start uniform in [-1, 1]^2.
`physics="mpe"` (default) is the original MPE order that the paper used: `v = 0.75 v + F dt`,
then `p = p + v dt`. `physics="mpe2"` is mpe2's order (simple_spread_v3 and v4): `p = p + v
dt`, then `v = 0.75 v + F dt`. The two orders give different returns for the same policy.

### Rewards

- `reward="paper"` (default; original MPE, shared): every agent receives
  `sum_j ( -sum_l min_a |p_a - p_l| - #{k : |p_j - p_k| < 0.3} )`, where k includes j itself (the
  original code counts each agent as colliding with itself). The paper's episode return is the
  sum over the 25 steps and over the agents.
- `reward="mpe2"`: exactly mpe2's simple_spread (v3, v4), `r_i = (1 - local_ratio) * (-sum_l
  min_a |p_a - p_l|) - local_ratio * #{k != i : |p_i - p_k| < 0.3}`.

### Episodes, seeding, infos

Episodes last `max_cycles` steps and end by truncation, never termination. `reset(seed=s)` draws
the initial positions exactly as mpe2's simple_spread (v3, v4) does for the same seed, so the two
can be compared step by step. Besides `teacher_obs`, each agent's info holds the step's
`collisions` (other agents touching it), `landmark_distance` (summed distance from each landmark
to its nearest agent) and `covered` (landmarks with an agent within 0.1). `reset()` returns the
same keys with zeros (no step has happened yet), so wrappers that size their info specs from
`reset()` (TorchRL's `PettingZooWrapper`) see every key.

### Against mpe2

With `physics="mpe2", reward="mpe2"` an episode equals mpe2's `simple_spread_v4` (and the older
`simple_spread_v3`) step for step, for the same seed and actions. mpe2 1.2 added radius-limited
observations (`radius=r, knn_mode="masked"`: entities outside the radius read as zeros in their
usual slots); at a finite `visibility` this env equals that too, with one difference at the
boundary: mpe2 counts an entity at exactly distance `r` as visible (`<=`), this env, like the
paper's code, as unseen (`<`). Exact ties have probability zero in continuous states.
What this env adds: the original MPE integration order the paper used (`physics="mpe"`), the
paper's shared reward, visibility flags, the teacher's full observation in every info, and the
batched core.

### Arguments

``` python
coopnav_v0.parallel_env(N=3, visibility=math.inf, max_cycles=25, physics="mpe", reward="paper",
                        local_ratio=0.5, visibility_flags=False, render_mode=None)
coopnav_v0.env(...)   # the same as an AEC env
```

`N`: agents and landmarks (>= 2). `visibility`: radius (> 0, `math.inf` for full observation).
`max_cycles`: episode length. `physics`: "mpe" or "mpe2". `reward`: "paper" or "mpe2".
`local_ratio`: weight of the collision term for `reward="mpe2"`, in [0, 1]. `visibility_flags`:
append visibility flags. `render_mode`: None, "rgb_array" or "human" (needs a display).

Many environments at once: `coopnav_advisor.envs.BatchedCoopNav`, the core this env is a view of.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import conversions, wrappers

from coopnav_advisor.envs.core import ACTION_DIM, BatchedCoopNav

__all__ = ["parallel_env", "env", "raw_env", "CoopNavParallelEnv"]

RENDER_MODES = ("human", "rgb_array")


class CoopNavParallelEnv(ParallelEnv):
    """PettingZoo parallel view over a :class:`BatchedCoopNav` with one environment."""

    metadata = {
        "name": "coopnav_v0",
        "render_modes": list(RENDER_MODES),
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(
        self,
        N: int = 3,
        visibility: float = math.inf,
        max_cycles: int = 25,
        physics: str = "mpe",
        reward: str = "paper",
        local_ratio: float = 0.5,
        visibility_flags: bool = False,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")
        if render_mode == "human":
            from coopnav_advisor.envs.rendering import require_display

            require_display()
        self.core = BatchedCoopNav(
            num_envs=1,
            N=N,
            visibility=visibility,
            physics=physics,
            reward=reward,
            local_ratio=local_ratio,
            max_cycles=max_cycles,
            visibility_flags=visibility_flags,
        )
        self.config = self.core.config
        self.render_mode = render_mode
        self.possible_agents = [f"agent_{i}" for i in range(N)]
        self.agents: list[str] = []
        obs_space = spaces.Box(-np.inf, np.inf, shape=(self.core.obs_dim,), dtype=np.float32)
        act_space = spaces.Box(0.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = spaces.Box(
            -np.inf, np.inf, shape=(N * self.core.teacher_obs_dim,), dtype=np.float32
        )
        self._renderer = None

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        obs, teacher_obs = self.core.reset(seed=seed)
        self.agents = self.possible_agents[:]
        # The same keys as step() (no step yet: zero statistics), so that wrappers which size
        # their info specs from reset (TorchRL's PettingZooWrapper, BenchMARL) see every key.
        infos = {
            agent: {"teacher_obs": teacher_obs[0, i], "collisions": 0, "landmark_distance": 0.0,
                    "covered": 0}
            for i, agent in enumerate(self.agents)
        }
        if self.render_mode == "human":
            self.render()
        return {agent: obs[0, i] for i, agent in enumerate(self.agents)}, infos

    def step(self, actions: dict[str, np.ndarray]):
        if not self.agents:
            raise RuntimeError("the episode is over: call reset() before step()")
        agents = self.agents
        try:  # the common case costs one conversion; the core checks the shape and NaN
            batch = np.array([actions[agent] for agent in agents])  # dtype kept: see the core
            if len(actions) != len(agents):
                raise KeyError("actions has keys that are not agents")
            obs, teacher_obs, rewards, done, info = self.core.step(batch[None])
        except (KeyError, TypeError, ValueError):
            self._raise_action_error(actions)  # names the agent and what is allowed ...
            raise  # ... or, if the actions are fine, the original error
        done_now = bool(done[0])
        landmark_distance = float(info["landmark_distance"][0])
        covered = int(info["covered"][0])
        infos = {
            agent: {
                "teacher_obs": teacher,
                "collisions": collisions,
                "landmark_distance": landmark_distance,
                "covered": covered,
            }
            for agent, teacher, collisions in zip(agents, teacher_obs[0], info["collisions"][0].tolist())
        }
        observations = dict(zip(agents, obs[0]))
        reward_dict = dict(zip(agents, rewards[0].tolist()))
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, done_now)
        if done_now:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, reward_dict, terminations, truncations, infos

    def _raise_action_error(self, actions: dict[str, np.ndarray]) -> None:
        """Raise the error that names what is wrong with ``actions``; return if nothing is."""
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        missing = [agent for agent in self.agents if agent not in actions]
        if missing:
            raise ValueError(f"actions is missing an action for {missing}; expected keys {self.agents}")
        unknown = [agent for agent in actions if agent not in self.agents]
        if unknown:
            raise ValueError(f"actions has keys that are not agents: {unknown}; expected keys {self.agents}")
        for agent in self.agents:
            try:
                action = np.asarray(actions[agent], dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(
                    f"actions[{agent!r}] must be {ACTION_DIM} numbers in [0, 1], got {actions[agent]!r}"
                ) from None
            if action.shape != (ACTION_DIM,):
                raise ValueError(
                    f"actions[{agent!r}] must have shape ({ACTION_DIM},) with values in [0, 1], "
                    f"got shape {action.shape}"
                )
            if np.isnan(action).any():
                raise ValueError(f"actions[{agent!r}] contains NaN; values must be in [0, 1]")

    def state(self) -> np.ndarray:
        return self.core.state()[0]

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn("render() was called without a render_mode; pass render_mode='rgb_array'")
            return None
        from coopnav_advisor.envs.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.config.visibility, human=self.render_mode == "human")
        frame = self._renderer.draw(self.core, env_index=0)
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def parallel_env(**kwargs: Any) -> CoopNavParallelEnv:
    """CoopNav as a PettingZoo ParallelEnv; see the module docstring for the arguments."""
    return CoopNavParallelEnv(**kwargs)


def raw_env(**kwargs: Any):
    """CoopNav as an AEC env without wrappers (PettingZoo's parallel-to-AEC conversion)."""
    return conversions.parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs: Any):
    """CoopNav as a PettingZoo AEC env, with PettingZoo's order-enforcing wrapper."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))
