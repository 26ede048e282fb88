"""MiniGrid LavaCrossing (LC) and WallCrossing (WC) with Switch and Corrupt-expert variants.

Appendix A.5.3 to A.5.6 of the ADVISOR paper, on Farama's ``minigrid`` ``CrossingEnv`` (built
directly, so that any size works, registered or not). The agent starts in the top-left corner
facing east and must reach the goal in the bottom-right corner across ``num_crossings`` rivers of
lava (LC: stepping on lava ends the episode) or walls (WC: bumping into a wall only wastes time),
each river with one opening on a path to the goal.

Tasks (``CROSSING_TASKS``; sizes as in the paper)
    ===================  ========  ====  ==========  ===========
    task                 obstacle  grid  switch      corrupt N_C
    ===================  ========  ====  ==========  ===========
    lc                   lava      S25N10  -         -
    wc                   wall      S25N10  -         -
    lc_once_switch       lava      S15N7   once      -
    wc_once_switch       wall      S25N10  once      -
    lc_faulty_switch     lava      S9N4    faulty    -
    wc_faulty_switch     wall      S15N7   faulty    -
    lc_corrupt           lava      S15N7   -         10
    wc_corrupt           wall      S25N10  -         15
    ===================  ========  ====  ==========  ===========

Observation: MiniGrid's egocentric 7x7x3 ``image`` (cell type, colour, state), int64. In the
switch variants the lights are out until the agent uses the switch: a dark observation carries
no information. By default (``lights_out="zeros"``, the paper's released code) every number of a
dark observation is 0; ``lights_out="distinct"`` (appendix A.8's reading) fills every cell with
``LIGHTS_OUT`` = (type 11, colour 6, state 3), codes that MiniGrid does not use (its types are
0..10, colours 0..5, states 0..2), so that "dark" is not MiniGrid's zero code "unseen cell".
``OBS_VOCAB`` gives each channel's vocabulary size (``LIGHTS_OUT`` included, so both work).

Actions: 0 left, 1 right, 2 forward (MiniGrid's codes); the switch variants add 3, switch.
    - Once switch: after the switch the observation is MiniGrid's for the rest of the episode
      (including the observation returned by the switch step).
    - Faulty switch: the switch reveals the observation returned by that one step only; the next
      step is dark again unless the switch is used again.
    The switch step is a no-op for the agent (MiniGrid's ``done`` action) and counts as a step.

Rewards and episode ends: MiniGrid's. ``1 - 0.9 * steps / max_steps`` on reaching the goal, else 0;
the episode terminates at the goal or on lava and is truncated after ``max_steps`` (default
``4 * size**2``) steps.

Expert (``expert_actions``): a shortest path over (x, y, direction) states, lava and walls
excluded. It ignores the lights and never uses the switch. Where several shortest paths exist,
``expert`` picks between them:
    - ``expert="released"`` (default): the released code's choice, networkx's bidirectional search
      over its state graph (``released_expert.ReleasedExpert``; about 0.2 ms per new state, cached
      per layout).
    - ``expert="forward_first"`` (ours before): forward, then left, then right, read in O(1) from
      a distance-to-goal table that one backward breadth-first search computes once per layout
      (``distance_table``, ``expert_action_from_table``).
    Both take a shortest path; they disagree in about 7% of the states a random walk visits on
    WallCrossing S25N10, and the released expert says "forward" less often (22% against 27%).
    - ``expert=None``: no expert, for evaluation envs. ``expert_actions`` raises, and sticky
      corruption keeps no distance tables (on WC Corrupt 4/5 of the cost of starting an episode).
Corrupt variants (N_C = ``corrupt_within``), the expert acts uniformly at random over the
navigation actions:
    - ``corruption="sticky"`` (default, the paper's released code): from the first step at which
      the agent has come within N_C of the goal, for the rest of the episode. "Within" is
      upstream's count: the shortest path's length in its state graph, which ends in one extra
      node joining the goal cells, so a state d actions from the goal is d + 1 away and the
      corruption starts once the agent's closest d + 1 so far is at most N_C.
    - ``corruption="current"`` (the appendix's wording): only while the agent's current distance
      d is at most N_C.

Failed-layout repetition (``repeat_failed_for``, the released code's
``repeat_failed_task_for_min_steps``): after an episode with zero reward, the env replays the
same layout while fewer than ``repeat_failed_for`` steps have been spent on it; a success, or
that many steps, moves on to a new layout. The paper's code uses 1000 on LC, LC Corrupt, both
Once Switch tasks and LC Faulty Switch (the ``CROSSING_TASKS`` defaults) and never in evaluation.

Arguments of ``BatchedCrossing``
    num_envs        episodes stepped together
    obstacle        "lava" or "wall"
    size            grid size S (odd, >= 5), walls included
    num_crossings   N, number of rivers
    switch          None, "once" or "faulty"
    corrupt_within  None or N_C >= 0
    corruption      "sticky" or "current" (see above)
    repeat_failed_for   steps a failed layout is replayed for (0: never)
    lights_out      "zeros" or "distinct" (see above)
    expert          "released", "forward_first" (how the expert breaks ties) or None (see above)
    seed_split      "train" or "validation": the half of MiniGrid's seed range that layouts are
                    drawn from, so that validation layouts are never training layouts
                    (``layout_seed`` holds each env's current MiniGrid seed)
    max_steps       None (4 * size**2) or a positive integer
    seed            seeds the per-episode layout seeds and the corrupt expert's randomness

``BatchedCrossing`` is the training view, with the same interface as the other batched grid
cores. MiniGrid's ``CrossingEnv`` makes each layout (one per env, kept while the layout is
replayed); everything after that runs in numpy for all envs at once: ``MiniGridEnv.step``'s moves,
rewards and episode ends, and the egocentric views of its ``gen_obs``, read from each episode's
encoded layout, walls occluding as in its ``process_vis``. The tests hold both to MiniGrid's own
step for step. ``agent_pos``, ``agent_dir`` and ``step_count`` hold each env's agent;
``minigrid_env(i)`` gives env i's MiniGrid env with its agent placed there (rendering uses it).
``CrossingTaskEnv`` is the Gymnasium ``Env`` over a batch of one, with the expert's action in
``info``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "CROSSING_TASKS",
    "BatchedCrossing",
    "CrossingTaskEnv",
    "distance_table",
    "EXPERTS",
    "expert_action_from_table",
    "LIGHTS_OUT",
    "OBS_VOCAB",
    "LEFT",
    "RIGHT",
    "FORWARD",
    "SWITCH",
]

LEFT, RIGHT, FORWARD, SWITCH = 0, 1, 2, 3
#: How the expert chooses between shortest paths (see the module docstring).
EXPERTS = ("released", "forward_first")
NUM_NAV_ACTIONS = 3
# MiniGrid's codes (minigrid.core.constants; checked by the tests), kept here so that importing
# this module (and the task table) does not need minigrid, which is an optional dependency.
_NUM_TYPES, _NUM_COLORS, _NUM_STATES = 11, 6, 3
_EMPTY, _WALL, _LAVA, _GOAL = 1, 2, 9, 8
#: Cell types the agent may step onto (MiniGrid's ``can_overlap``; a crossing layout holds only
#: empty cells, walls, lava and the goal)
_CAN_OVERLAP = np.isin(np.arange(_NUM_TYPES), (_EMPTY, _GOAL, _LAVA))
#: The "lights out" code of every cell of a dark observation: one past MiniGrid's largest codes.
LIGHTS_OUT = (_NUM_TYPES, _NUM_COLORS, _NUM_STATES)
#: Vocabulary size of the type, colour and state channels (MiniGrid's codes plus lights out).
OBS_VOCAB = tuple(code + 1 for code in LIGHTS_OUT)
VIEW = 7
#: MiniGrid's direction vectors: 0 east (+x), 1 south (+y), 2 west, 3 north.
_DIR = ((1, 0), (0, 1), (-1, 0), (0, -1))
UNREACHABLE = np.iinfo(np.int32).max
_PREV, _NEXT = np.array([3, 0, 1, 2]), np.array([1, 2, 3, 0])  # d - 1 and d + 1 (mod 4)
_DIR_VEC = np.array(_DIR)

_REPEAT = 1000  # the released code's repeat_failed_task_for_min_steps on the tasks that use it
CROSSING_TASKS: dict[str, dict[str, Any]] = {
    "lc": dict(obstacle="lava", size=25, num_crossings=10, switch=None, corrupt_within=None,
               repeat_failed_for=_REPEAT),
    "wc": dict(obstacle="wall", size=25, num_crossings=10, switch=None, corrupt_within=None,
               repeat_failed_for=0),
    "lc_once_switch": dict(obstacle="lava", size=15, num_crossings=7, switch="once", corrupt_within=None,
                           repeat_failed_for=_REPEAT),
    "wc_once_switch": dict(obstacle="wall", size=25, num_crossings=10, switch="once", corrupt_within=None,
                           repeat_failed_for=_REPEAT),
    "lc_faulty_switch": dict(obstacle="lava", size=9, num_crossings=4, switch="faulty", corrupt_within=None,
                             repeat_failed_for=_REPEAT),
    "wc_faulty_switch": dict(obstacle="wall", size=15, num_crossings=7, switch="faulty", corrupt_within=None,
                             repeat_failed_for=0),
    "lc_corrupt": dict(obstacle="lava", size=15, num_crossings=7, switch=None, corrupt_within=10,
                       repeat_failed_for=_REPEAT),
    "wc_corrupt": dict(obstacle="wall", size=25, num_crossings=10, switch=None, corrupt_within=15,
                       repeat_failed_for=0),
}
#: Layout seeds are drawn from one half of [0, 2**31): training from the lower, validation from the upper.
_SEED_HALF = 2**30


def distance_table(types: np.ndarray) -> np.ndarray:
    """Steps to the goal from every (x, y, direction) state of a grid of cell ``types`` (W, H).

    One backward breadth-first search over the state graph (left / right turn in place; forward
    moves to the next cell unless it is a wall, and lava is never entered), vectorised over whole
    BFS levels. Goal cells have distance 0; states that cannot reach the goal, and wall or lava
    cells, hold ``UNREACHABLE``. Returns int32 (W, H, 4).
    """
    types = np.asarray(types)
    free = (types != _WALL) & (types != _LAVA)
    dist = np.full(types.shape + (4,), UNREACHABLE, dtype=np.int32)
    frontier = np.repeat((types == _GOAL)[:, :, None], 4, axis=2)
    dist[frontier] = 0
    visited = frontier.copy()
    allowed = free[:, :, None] & (types != _GOAL)[:, :, None]  # the agent never stands on the goal
    level = 0
    pred = np.empty_like(frontier)
    while frontier.any():
        level += 1
        # turning: (x, y, d +- 1) -> (x, y, d)
        np.logical_or(frontier[:, :, _PREV], frontier[:, :, _NEXT], out=pred)
        # forward: (x - dx, y - dy, d) -> (x, y, d); frontier cells are always free
        pred[:-1, :, 0] |= frontier[1:, :, 0]
        pred[:, :-1, 1] |= frontier[:, 1:, 1]
        pred[1:, :, 2] |= frontier[:-1, :, 2]
        pred[:, 1:, 3] |= frontier[:, :-1, 3]
        frontier = pred & allowed & ~visited
        dist[frontier] = level
        visited |= frontier
    return dist


def expert_action_from_table(dist: np.ndarray, types: np.ndarray, x: int, y: int, d: int) -> int:
    """The shortest-path action at state (x, y, d): the action whose next state is closest to the goal.

    Ties prefer forward, then left, then right. Forward into a wall leaves the state unchanged,
    forward onto lava is never chosen.
    """
    dx, dy = _DIR[d]
    fx, fy = x + dx, y + dy
    fwd_type = types[fx, fy]
    if fwd_type == _LAVA:
        fwd = UNREACHABLE
    elif fwd_type == _WALL:
        fwd = dist[x, y, d]
    else:
        fwd = dist[fx, fy, d]
    left = dist[x, y, (d - 1) % 4]
    right = dist[x, y, (d + 1) % 4]
    if fwd <= left and fwd <= right:
        return FORWARD
    return LEFT if left <= right else RIGHT


def _no_obs() -> dict:
    return {"image": None}


# ---- the egocentric view in numpy ----------------------------------------------------------------
# MiniGrid's gen_obs (slice, rotate, occlusion, encode) is Python over cell objects and costs most
# of a step. A crossing layout never changes during an episode, so the views are read from each
# episode's encoded grid with array indexing; tests/test_minigrid_envs.py checks them against
# MiniGrid's own observations step for step on every task size. grid/crossing_views.cpp computes
# the same views compiled (what the envs use where it builds); this numpy code is its reference.
_PAD = VIEW - 1  # cells outside the grid read as walls, as in MiniGrid's Grid.slice
_WALL_CODE = (_WALL, 5, 0)  # (type, grey, state)
_EMPTY_CODE = (1, 0, 0)
#: Top-left corner of the view relative to the agent, per direction (MiniGrid's get_view_exts).
_VIEW_CORNER = np.array([(0, -(VIEW // 2)), (-(VIEW // 2), 0), (-(VIEW - 1), -(VIEW // 2)), (-(VIEW // 2), -(VIEW - 1))])
_PADDED_VIEW_CORNER = _VIEW_CORNER + _PAD
_EMPTY_CODE_ARRAY = np.array(_EMPTY_CODE, dtype=np.int64)
#: Per direction d, the window cell shown at each view cell after MiniGrid's d + 1 left rotations.
_ROTATION = np.stack([np.rot90(np.arange(VIEW * VIEW).reshape(VIEW, VIEW), -(d + 1)).ravel() for d in range(4)])


def _occlusion_row_tables() -> tuple[np.ndarray, np.ndarray]:
    """MiniGrid's Grid.process_vis, one view row at a time, as two lookup tables.

    process_vis sweeps the rows from the agent's (the bottom one) upwards; within a row, a visible
    cell that does not block sight makes its sideways neighbours and the cells above visible, first
    left to right, then right to left. A row's outcome depends only on which of its cells were made
    visible from below and which of its cells block sight, 7 bits each, so both the row's final
    mask and the cells it reveals in the row above are tables over those 14 bits.
    """
    keys = np.arange(1 << (2 * VIEW))
    bit = 1 << np.arange(VIEW)
    visible = (keys[:, None] & bit) > 0
    transparent = ((keys[:, None] >> VIEW) & bit) == 0
    above = np.zeros_like(visible)
    for i in range(VIEW - 1):
        go = visible[:, i] & transparent[:, i]
        visible[:, i + 1] |= go
        above[:, i + 1] |= go
        above[:, i] |= go
    for i in range(VIEW - 1, 0, -1):
        go = visible[:, i] & transparent[:, i]
        visible[:, i - 1] |= go
        above[:, i - 1] |= go
        above[:, i] |= go
    return visible @ bit, above @ bit


_ROW_VISIBLE, _ROW_ABOVE = _occlusion_row_tables()


def _visible(opaque: np.ndarray) -> np.ndarray:
    """(k, 7, 7) bool view cells that block sight, axes (env, x, y) -> their visibility (process_vis).

    In the crossing layouts (walls, lava, goal) only walls block sight; lava and the goal do not.
    """
    rows = (opaque * (1 << np.arange(VIEW))[:, None]).sum(1)  # (k, 7): row j's opaque cells as bits
    mask = np.zeros(opaque.shape, dtype=bool)
    from_below = np.full(opaque.shape[0], 1 << (VIEW // 2))  # the agent's own cell
    for j in range(VIEW - 1, -1, -1):
        key = from_below | (rows[:, j] << VIEW)
        mask[:, :, j] = (_ROW_VISIBLE[key][:, None] >> np.arange(VIEW)) & 1
        from_below = _ROW_ABOVE[key]
    return mask


def _encode_grid(grid) -> np.ndarray:
    """A MiniGrid Grid's encoding (W, H, 3) int64, as Grid.encode() (empty cells (1, 0, 0))."""
    codes = np.array([_EMPTY_CODE if cell is None else cell.encode() for cell in grid.grid], dtype=np.int64)
    return codes.reshape(grid.height, grid.width, 3).transpose(1, 0, 2)


class BatchedCrossing:
    """``num_envs`` MiniGrid crossing episodes stepped together (no automatic reset).

    ``step`` returns the post-step observations; call ``reset_done(done)`` to start new episodes
    where ``done`` is true. See the module docstring for the rules.
    """

    observation_shape = (VIEW, VIEW, 3)
    observation_size = OBS_VOCAB[0]

    def __init__(
        self,
        num_envs: int,
        obstacle: str = "lava",
        size: int = 9,
        num_crossings: int = 1,
        switch: str | None = None,
        corrupt_within: int | None = None,
        max_steps: int | None = None,
        seed: int | None = None,
        corruption: str = "sticky",
        repeat_failed_for: int = 0,
        lights_out: str = "zeros",
        seed_split: str = "train",
        expert: str | None = "released",
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if obstacle not in ("lava", "wall"):
            raise ValueError(f"obstacle must be 'lava' or 'wall', got {obstacle!r}")
        if not isinstance(size, (int, np.integer)) or size < 5 or size % 2 == 0:
            raise ValueError(f"size must be an odd integer >= 5, got {size!r}")
        max_rivers = 2 * len(range(2, size - 2, 2))
        if not isinstance(num_crossings, (int, np.integer)) or not 1 <= num_crossings <= max_rivers:
            raise ValueError(f"num_crossings must be an integer in 1..{max_rivers} for size {size}, got {num_crossings!r}")
        if switch not in (None, "once", "faulty"):
            raise ValueError(f"switch must be None, 'once' or 'faulty', got {switch!r}")
        if corrupt_within is not None and (not isinstance(corrupt_within, (int, np.integer)) or corrupt_within < 0):
            raise ValueError(f"corrupt_within must be None or an integer >= 0, got {corrupt_within!r}")
        if corruption not in ("sticky", "current"):
            raise ValueError(f"corruption must be 'sticky' or 'current', got {corruption!r}")
        if isinstance(repeat_failed_for, bool) or not isinstance(repeat_failed_for, (int, np.integer)) \
                or repeat_failed_for < 0:
            raise ValueError(f"repeat_failed_for must be an integer >= 0, got {repeat_failed_for!r}")
        if lights_out not in ("zeros", "distinct"):
            raise ValueError(f"lights_out must be 'zeros' or 'distinct', got {lights_out!r}")
        if seed_split not in ("train", "validation"):
            raise ValueError(f"seed_split must be 'train' or 'validation', got {seed_split!r}")
        if expert is not None and expert not in EXPERTS:
            raise ValueError(f"expert must be None or one of {', '.join(EXPERTS)}, got {expert!r}")
        if max_steps is None:
            max_steps = 4 * size**2
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        self.num_envs = int(num_envs)
        self.obstacle, self.size, self.num_crossings = obstacle, int(size), int(num_crossings)
        self.switch, self.corrupt_within, self.max_steps = switch, corrupt_within, int(max_steps)
        self.corruption, self.repeat_failed_for = corruption, int(repeat_failed_for)
        self.lights_out, self.seed_split, self.expert = lights_out, seed_split, expert
        self.num_actions = NUM_NAV_ACTIONS + (1 if switch else 0)
        try:
            from minigrid.envs.crossing import CrossingEnv
        except ImportError as err:  # an optional dependency
            raise ImportError("the MiniGrid crossing tasks need minigrid: pip install -e '.[grid]' "
                              "(or pip install minigrid networkx)") from err

        self.envs = [CrossingEnv(size=self.size, num_crossings=self.num_crossings, obstacle_type=obstacle,
                                 max_steps=self.max_steps) for _ in range(self.num_envs)]
        self.rng = np.random.default_rng(seed)
        n = self.num_envs
        self.lights = np.ones(n, dtype=bool) if switch is None else np.zeros(n, dtype=bool)
        self._obs = np.zeros((n, VIEW, VIEW, 3), dtype=np.int64)
        dark_code = LIGHTS_OUT if lights_out == "distinct" else (0, 0, 0)
        self._dark = np.broadcast_to(np.array(dark_code, dtype=np.int64), (VIEW, VIEW, 3))
        self._types: list[np.ndarray | None] = [None] * n
        # each episode's encoded layout, padded with walls: the views are read from it (_views)
        self._grids = np.empty((n, self.size + 2 * _PAD, self.size + 2 * _PAD, 3), dtype=np.int64)
        self._grids[:] = _WALL_CODE
        for env in self.envs:
            env.gen_obs = _no_obs  # MiniGrid's own view is never needed
        self._dist: list[np.ndarray | None] = [None] * n
        # sticky corruption reads every env's distance each step: the tables side by side
        sticky = corrupt_within is not None and corruption == "sticky" and expert is not None
        self._dist_stack = np.empty((n, self.size, self.size, 4), dtype=np.int32) if sticky else None
        #: each env's agent: cell (x, y), direction (0 east, 1 south, 2 west, 3 north) and steps
        #: taken this episode. MiniGrid's envs only make the layouts; ``step`` moves the agents.
        self.agent_pos = np.zeros((n, 2), dtype=np.int64)
        self.agent_dir = np.zeros(n, dtype=np.int64)
        self.step_count = np.zeros(n, dtype=np.int64)
        self._start_pos, self._start_dir = np.zeros((n, 2), dtype=np.int64), np.zeros(n, dtype=np.int64)
        self._released: list[Any] = [None] * n  # released_expert.ReleasedExpert per env, made lazily
        self._expert_cache: np.ndarray | None = None
        #: per env, the MiniGrid seed of the current layout
        self.layout_seed = np.full(n, -1, dtype=np.int64)
        # per env: steps spent on the layout, this episode's reward (layout repetition),
        # and the closest the agent has been to the goal in upstream's count (sticky corruption)
        self._layout_steps = np.zeros(n, dtype=np.int64)
        self._episode_reward = np.zeros(n)
        self._closest = np.full(n, np.iinfo(np.int64).max, dtype=np.int64)

    @classmethod
    def from_task(cls, task: str, num_envs: int, seed: int | None = None, **kwargs) -> "BatchedCrossing":
        """The batched env of one of ``CROSSING_TASKS`` (``kwargs`` override, e.g. ``max_steps``)."""
        if task not in CROSSING_TASKS:
            raise ValueError(f"unknown crossing task {task!r}; allowed: {', '.join(CROSSING_TASKS)}")
        return cls(num_envs, seed=seed, **{**CROSSING_TASKS[task], **kwargs})

    # ---- episodes ------------------------------------------------------------------------------
    def _new_layout_seed(self) -> int:
        low = 0 if self.seed_split == "train" else _SEED_HALF
        return int(self.rng.integers(low, low + _SEED_HALF))

    def _start(self, i: int, seed: int) -> None:
        env = self.envs[i]
        same_layout = seed == self.layout_seed[i] and self._types[i] is not None
        if not same_layout:  # the same seed would give the same layout, start and direction again
            env.reset(seed=seed)
            self._start_pos[i], self._start_dir[i] = env.agent_pos, env.agent_dir
            layout = _encode_grid(env.grid)
            self._grids[i, _PAD:-_PAD, _PAD:-_PAD] = layout
            self._types[i] = layout[:, :, 0]
            self._dist[i] = None
            if self._dist_stack is not None:
                self._dist_stack[i] = distance_table(self._types[i])
                self._dist[i] = self._dist_stack[i]
            self._released[i] = None
            self.layout_seed[i] = seed
            self._layout_steps[i] = 0
        self.agent_pos[i], self.agent_dir[i], self.step_count[i] = self._start_pos[i], self._start_dir[i], 0
        self._episode_reward[i] = 0.0
        self._closest[i] = np.iinfo(np.int64).max
        self._update_closest(np.array([i]))
        if self.switch is None:
            self._obs[i] = self._views(np.array([i]))[0]
        else:
            self.lights[i] = False
            self._obs[i] = self._dark

    def _update_closest(self, idx: np.ndarray) -> None:
        """Sticky corruption's memory: the closest the agents of envs ``idx`` have been to the goal."""
        if self._dist_stack is None:
            return
        pos = self.agent_pos[idx]
        distance = self._dist_stack[idx, pos[:, 0], pos[:, 1], self.agent_dir[idx]].astype(np.int64)
        reached = distance != UNREACHABLE  # not lava, nor the goal cell after the final step
        idx, distance = idx[reached], distance[reached]
        self._closest[idx] = np.minimum(self._closest[idx], distance + 1)  # + 1: upstream's joined goal node

    def _corrupt(self, i: int, x: int, y: int, d: int) -> bool:
        """Whether env ``i``'s expert acts at random in state (x, y, d)."""
        if self.corrupt_within is None:
            return False
        if self.corruption == "sticky":
            return self._closest[i] <= self.corrupt_within
        return self.distances(i)[x, y, d] <= self.corrupt_within

    def _views(self, idx: np.ndarray) -> np.ndarray:
        """MiniGrid's egocentric observation image of envs ``idx``, (k, 7, 7, 3) int64."""
        from coopnav_advisor import kernels

        module = kernels.compiled("crossing_views")
        if module is None:
            return self._views_numpy(idx)
        return module.views(self._grids, idx, self.agent_pos[idx], self.agent_dir[idx], _PADDED_VIEW_CORNER,
                            _ROTATION, _WALL, _EMPTY_CODE_ARRAY)

    def _views_numpy(self, idx: np.ndarray) -> np.ndarray:
        """``_views`` in numpy: the reference the compiled views match, and their fallback."""
        k = len(idx)
        pos, direction = self.agent_pos[idx], self.agent_dir[idx]
        corner = pos + _VIEW_CORNER[direction] + _PAD
        xs = corner[:, 0, None] + np.arange(VIEW)
        ys = corner[:, 1, None] + np.arange(VIEW)
        window = self._grids[idx[:, None, None], xs[:, :, None], ys[:, None, :]].reshape(k, VIEW * VIEW, 3)
        view = window[np.arange(k)[:, None], _ROTATION[direction]].reshape(k, VIEW, VIEW, 3)
        view[~_visible(view[..., 0] == _WALL)] = 0  # hidden cells read as MiniGrid's "unseen"
        view[:, VIEW // 2, VIEW - 1] = _EMPTY_CODE  # the agent's own cell
        return view

    def reset(self, seed: int | None = None, goals: np.ndarray | None = None) -> np.ndarray:
        """Start new episodes everywhere; returns observations (num_envs, 7, 7, 3) int64.

        ``seed`` reseeds the layouts (each env gets its own seed drawn from it); ``goals`` must be
        None (layouts are random; there is no goal to balance).
        """
        if goals is not None:
            raise ValueError("goals must be None for the crossing tasks (the goal is always bottom-right)")
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._types = [None] * self.num_envs
        for i in range(self.num_envs):
            self._start(i, self._new_layout_seed())
        self._expert_cache = None
        return self._obs.copy()

    def reset_done(self, done: np.ndarray) -> np.ndarray:
        """Start new episodes where ``done``; returns all observations.

        A new episode gets a new layout, drawn from ``rng``, unless failed-layout repetition
        replays the last one (see the module docstring).
        """
        done = np.asarray(done, dtype=bool)
        for i in np.flatnonzero(done):
            i = int(i)
            self._layout_steps[i] += self.step_count[i]
            repeat = self._episode_reward[i] == 0 and self._layout_steps[i] < self.repeat_failed_for
            self._start(i, int(self.layout_seed[i]) if repeat else self._new_layout_seed())
        if done.any():
            self._expert_cache = None
        return self._obs.copy()

    # ---- expert ----------------------------------------------------------------------------------
    def grid_types(self, i: int) -> np.ndarray:
        """Cell types (W, H) of env ``i``'s current layout (MiniGrid codes, agent not drawn)."""
        return self._types[i]

    def distances(self, i: int) -> np.ndarray:
        """The expert's distance-to-goal table of env ``i`` (computed once per episode, lazily)."""
        if self._dist[i] is None:
            self._dist[i] = distance_table(self.grid_types(i))
        return self._dist[i]

    def expert_distance(self) -> np.ndarray:
        """Each env's shortest-path distance (steps) from the agent's state to the goal, (num_envs,)."""
        out = np.empty(self.num_envs, dtype=np.int64)
        for i, ((x, y), d) in enumerate(zip(self.agent_pos, self.agent_dir)):
            out[i] = self.distances(i)[x, y, d]
        return out

    def expert_actions(self) -> np.ndarray:
        """The expert's action in every env's current state, (num_envs,) int64, never the switch.

        Repeated calls without a step in between return the same actions (the corrupt expert's
        random draws included).
        """
        self._require_expert()
        if self._expert_cache is None:
            out = np.empty(self.num_envs, dtype=np.int64)
            for i, ((x, y), d) in enumerate(zip(self.agent_pos.tolist(), self.agent_dir.tolist())):
                if self._corrupt(i, x, y, d):
                    out[i] = self.rng.integers(NUM_NAV_ACTIONS)
                else:
                    out[i] = self._shortest_path_action(i, x, y, d)
            self._expert_cache = out
        return self._expert_cache.copy()

    def clean_expert_actions(self) -> np.ndarray:
        """The uncorrupted expert's action in every env's current state, (num_envs,) int64."""
        self._require_expert()
        return np.array([self._shortest_path_action(i, x, y, d)
                         for i, ((x, y), d) in enumerate(zip(self.agent_pos.tolist(), self.agent_dir.tolist()))])

    def _require_expert(self) -> None:
        if self.expert is None:
            raise ValueError("this env was made with expert=None (an evaluation env): it has no expert actions")

    def minigrid_env(self, i: int):
        """Env ``i``'s MiniGrid ``CrossingEnv`` (its layout) with the agent set where this env's agent
        is: for rendering, and for checks against MiniGrid's own functions (``gen_obs``, ``step``)."""
        env = self.envs[i]
        env.agent_pos, env.agent_dir = tuple(int(v) for v in self.agent_pos[i]), int(self.agent_dir[i])
        env.step_count = int(self.step_count[i])
        return env

    def _shortest_path_action(self, i: int, x: int, y: int, d: int) -> int:
        if self.expert == "released":
            if self._released[i] is None:
                from coopnav_advisor.grid.released_expert import released_expert  # it reads this module's codes

                self._released[i] = released_expert(self._types[i])
            action = self._released[i].action(x, y, d)
            if action is not None:
                return action
            # no path (upstream would raise): the table's answer, as for the forward-first expert
        return expert_action_from_table(self.distances(i), self._types[i], x, y, d)

    # ---- stepping --------------------------------------------------------------------------------
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Apply ``actions`` (num_envs,) in 0..num_actions-1; returns obs, rewards, terminated, truncated, info."""
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"actions must be integers of shape ({self.num_envs},), got {a.dtype} {a.shape}")
        if ((a < 0) | (a >= self.num_actions)).any():
            raise ValueError(f"actions must be in 0..{self.num_actions - 1}, got {a}")
        n = self.num_envs
        every = np.arange(n)
        # MiniGridEnv.step, for all envs at once: turn, or step forward onto a cell that allows it;
        # the goal and lava end the episode; the switch is MiniGrid's no-op "done" action
        self.step_count += 1
        front = self.agent_pos + _DIR_VEC[self.agent_dir]
        front_type = self._grids[every, front[:, 0] + _PAD, front[:, 1] + _PAD, 0]
        forward = a == FORWARD
        move = forward & _CAN_OVERLAP[front_type]
        self.agent_pos[move] = front[move]
        self.agent_dir[a == LEFT] = _PREV[self.agent_dir[a == LEFT]]
        self.agent_dir[a == RIGHT] = _NEXT[self.agent_dir[a == RIGHT]]
        reached = forward & (front_type == _GOAL)
        terminated = reached | (forward & (front_type == _LAVA))
        truncated = self.step_count >= self.max_steps
        reward = np.where(reached, 1 - 0.9 * (self.step_count / self.max_steps), 0.0)  # MiniGrid's _reward
        self._episode_reward += reward
        self._update_closest(every)
        switch, lights, out = self.switch, self.lights, self._obs
        if switch == "once":
            lights |= a == SWITCH
        elif switch == "faulty":
            lights[:] = a == SWITCH
        lit = np.flatnonzero(lights)
        if len(lit) < n:
            out[:] = self._dark
        if len(lit):
            out[lit] = self._views(lit)
        self._expert_cache = None
        return out.copy(), reward.astype(np.float32), terminated, truncated, {}


class CrossingTaskEnv(gym.Env):
    """Gymnasium view of one crossing task (a ``BatchedCrossing`` of one); ``info['expert_action']``
    (absent with ``expert=None``)."""

    metadata = {"render_modes": ["ansi"]}

    def __init__(self, task: str = "lc_once_switch", render_mode: str | None = None, **kwargs) -> None:
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode must be None or 'ansi', got {render_mode!r}")
        self.core = BatchedCrossing.from_task(task, 1, **kwargs)
        self.observation_space = spaces.Box(0, max(OBS_VOCAB) - 1, (VIEW, VIEW, 3), dtype=np.int64)
        self.action_space = spaces.Discrete(self.core.num_actions)
        self.render_mode = render_mode

    def _info(self) -> dict[str, Any]:
        info = {"lights": bool(self.core.lights[0])}
        if self.core.expert is not None:
            info["expert_action"] = int(self.core.expert_actions()[0])
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        obs = self.core.reset(seed=int(self.np_random.integers(2**31 - 1)))
        return obs[0], self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        if np.ndim(action) != 0 or not float(action).is_integer() or not 0 <= int(action) < self.core.num_actions:
            raise ValueError(f"action must be an integer in 0..{self.core.num_actions - 1}, got {action!r}")
        obs, r, term, trunc, _ = self.core.step(np.array([int(action)], dtype=np.int64))
        return obs[0], float(r[0]), bool(term[0]), bool(trunc[0]), self._info()

    def render(self) -> str | None:
        return self.core.minigrid_env(0).pprint_grid() if self.render_mode == "ansi" else None
