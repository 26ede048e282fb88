"""The released crossing expert: the same action as networkx's shortest path on the released
state graph in every state, a shortest path, and the old forward-first expert kept as an option."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from minigrid.core.constants import OBJECT_TO_IDX

from coopnav_advisor.grid.crossing import CROSSING_TASKS, UNREACHABLE, BatchedCrossing, distance_table
from coopnav_advisor import kernels
from coopnav_advisor.grid.released_expert import CompiledReleasedExpert, ReleasedExpert, released_expert
from coopnav_advisor.ppo.config import TrainConfig

ACTIONS = {"left": 0, "right": 1, "forward": 2}


def compiled_expert(types):
    """The compiled expert; its extension must build here (a missing compiler fails the test)."""
    return CompiledReleasedExpert(types, kernels.build("released_expert"))


EXPERTS = {"python": ReleasedExpert, "compiled": compiled_expert}


def released_graph(types: np.ndarray) -> nx.DiGraph:
    """The released code's state graph, built node by node in its order (x, then y, then direction;
    neighbours tried at fixed offsets, both directions of an edge added together)."""
    walkable = {"empty", "goal"}
    names = {v: k for k, v in OBJECT_TO_IDX.items()}
    vec_to_dir = {(1, 0): 0, (0, 1): 1, (-1, 0): 2, (0, -1): 3}
    g = nx.DiGraph()

    def maybe_edge(s, t):
        dx, dy, turn = t[0] - s[0], t[1] - s[1], (t[2] - s[2]) % 4
        if (dx != 0) + (dy != 0) + (turn != 0) != 1 or turn == 2:
            return
        action = {1: "right", 3: "left"}.get(turn)
        if turn == 0 and vec_to_dir.get((dx, dy)) == s[2]:
            action = "forward"
        if action is not None:
            g.add_edge(s, t, action=action)

    W, H = types.shape
    for x in range(W):
        for y in range(H):
            for r in range(4):
                s = (x, y, r)
                kind = names[int(types[x, y])]
                g.add_node(s, kind=kind)
                if kind in walkable:
                    for o in ((-1, 0, 0), (0, -1, 0), (0, 0, -1), (1, 0, 0), (0, 1, 0), (0, 0, 1)):
                        t = (x + o[0], y + o[1], (r + o[2]) % 4)
                        if t in g and g.nodes[t]["kind"] in walkable:
                            maybe_edge(s, t)
                            maybe_edge(t, s)
                if kind == "goal":
                    g.add_edge(s, "goal")
    return g


@pytest.mark.parametrize("implementation", list(EXPERTS))
@pytest.mark.parametrize("obstacle,size,crossings", [("wall", 25, 10), ("lava", 15, 7), ("lava", 9, 4),
                                                     ("wall", 15, 7)])
def test_released_expert_is_networkx_on_the_released_graph(obstacle, size, crossings, implementation):
    env = BatchedCrossing(2, obstacle=obstacle, size=size, num_crossings=crossings, seed=size)
    env.reset()
    compared = 0
    for i in range(env.num_envs):
        types = env.grid_types(i)
        graph, expert = released_graph(types), EXPERTS[implementation](types)
        for x, y in zip(*np.nonzero(types == OBJECT_TO_IDX["empty"])):
            for d in range(4):
                try:
                    path = nx.shortest_path(graph, (x, y, d), "goal")
                except nx.NetworkXNoPath:  # a pocket walled off from the goal
                    assert expert.action(int(x), int(y), d) is None
                    continue
                assert expert.action(int(x), int(y), d) == ACTIONS[graph.edges[path[0], path[1]]["action"]], (x, y, d)
                compared += 1
    assert compared > 100


def test_released_and_forward_first_experts_differ_only_between_shortest_paths():
    released = BatchedCrossing(16, obstacle="wall", size=25, num_crossings=10, seed=3)
    table = BatchedCrossing(16, obstacle="wall", size=25, num_crossings=10, seed=3, expert="forward_first")
    released.reset(), table.reset()
    rng = np.random.default_rng(0)
    differ = steps = 0
    for _ in range(300):  # a random walk, both envs in the same states
        a, b = released.expert_actions(), table.expert_actions()
        for i in np.flatnonzero(a != b):  # both actions start a shortest path
            (x, y), d = released.agent_pos[i], released.agent_dir[i]
            dist = released.distances(i)
            assert _distance_after(dist, released.grid_types(i), x, y, d, a[i]) == dist[x, y, d] - 1
            assert _distance_after(dist, released.grid_types(i), x, y, d, b[i]) == dist[x, y, d] - 1
        differ += int((a != b).sum())
        steps += len(a)
        walk = rng.integers(0, 3, 16)
        released.step(walk), table.step(walk)
    assert 0 < differ < 0.2 * steps


def _distance_after(dist, types, x, y, d, action):
    if action == 0:
        return dist[x, y, (d - 1) % 4]
    if action == 1:
        return dist[x, y, (d + 1) % 4]
    dx, dy = ((1, 0), (0, 1), (-1, 0), (0, -1))[d]
    if types[x + dx, y + dy] == OBJECT_TO_IDX["goal"]:
        return 0
    return dist[x + dx, y + dy, d] if types[x + dx, y + dy] != OBJECT_TO_IDX["wall"] else dist[x, y, d]


@pytest.mark.parametrize("implementation", list(EXPERTS))
def test_no_path_and_goal_states_have_no_action(implementation):
    types = np.full((5, 5), OBJECT_TO_IDX["wall"])
    types[1, 1:4] = OBJECT_TO_IDX["empty"]
    types[3, 3] = OBJECT_TO_IDX["goal"]  # walled off from the empty cells
    expert = EXPERTS[implementation](types)
    assert expert.action(1, 1, 0) is None and expert.action(3, 3, 0) is None
    assert distance_table(types)[1, 1, 0] == UNREACHABLE


def test_the_compiled_expert_is_the_python_one_in_every_state():
    compared = 0
    for task, seed in (("wc_corrupt", 0), ("lc_once_switch", 1), ("wc", 2), ("lc", 3)):
        env = BatchedCrossing.from_task(task, 3, seed=seed)
        env.reset()
        for i in range(env.num_envs):
            types = env.grid_types(i)
            python, compiled = ReleasedExpert(types), compiled_expert(types)
            W, H = types.shape
            states = [(x, y, d) for x in range(W) for y in range(H) for d in range(4)]
            assert [compiled.action(*s) for s in states] == [python.action(*s) for s in states], task
            compared += len(states)
    assert compared > 10_000
    with pytest.raises(IndexError, match="outside the layout"):
        compiled.action(W, 0, 0)


def test_the_env_asks_the_compiled_expert_unless_told_not_to():
    env = BatchedCrossing.from_task("wc", 2, seed=0)
    env.reset()
    compiled_actions = env.expert_actions()
    assert all(isinstance(e, CompiledReleasedExpert) for e in env._released)
    with kernels.python_loops():
        again = BatchedCrossing.from_task("wc", 2, seed=0)
        again.reset()
        assert (again.expert_actions() == compiled_actions).all()
        assert all(isinstance(e, ReleasedExpert) for e in again._released)
        assert isinstance(released_expert(again.grid_types(0)), ReleasedExpert)


def test_the_option_reaches_the_env_and_old_configs_read_as_forward_first():
    assert TrainConfig(task="wc").resolved().env_kwargs()["expert"] == "released"
    assert TrainConfig.from_run_json({"task": "wc", "method": "ppo"}).crossing_expert == "forward_first"
    with pytest.raises(ValueError, match="crossing_expert must be one of released, forward_first"):
        TrainConfig(task="wc", crossing_expert="bfs").resolved()
    with pytest.raises(ValueError, match="expert must be None or one of released, forward_first"):
        BatchedCrossing.from_task("wc", 1, expert="bfs")
    assert set(CROSSING_TASKS) >= {"wc", "lc_once_switch"}
