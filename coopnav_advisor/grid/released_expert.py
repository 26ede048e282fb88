"""The released code's crossing expert, with its way of breaking ties between shortest paths.

Many states of a crossing have more than one shortest path to the goal (turn now and walk, or walk
and turn later). Any of them is an expert, but which one it picks changes the labels a student
imitates: under a random walk on WallCrossing S25N10 the forward-first rule (``crossing.
expert_action_from_table``) says "forward" in 27% of steps, the released expert in 22%, and the two
disagree in 7% of states. The released expert (AllenAct's ``MiniGridTask.query_expert``) builds a
networkx ``DiGraph`` over (x, y, direction) states, a node per state in x, y, direction order plus
one node joining the four goal states, and asks ``networkx.shortest_path`` for a path to the joined
node: a bidirectional breadth-first search whose result depends on the order in which the graph's
edges were inserted. ``ReleasedExpert`` rebuilds that graph's adjacency lists in the same order and
runs the same search, so it returns the released expert's action in every state, without networkx
(tests/test_crossing_released_expert.py compares it with networkx on a transcription of the
released graph builder).

Edges, as the released builder makes them: a node of an empty or goal cell, when added, is joined
(both ways, where one action connects them) to the already added nodes of its neighbours at the
offsets (-1, 0, 0), (0, -1, 0), (0, 0, -1), (1, 0, 0), (0, 1, 0), (0, 0, 1) in that order; an edge
is a left or right turn in place, or forward to the next cell in the facing direction. Wall and
lava nodes get no edges. Each goal state also points to the joined goal node.

A search costs about 0.1-1 ms in Python and building a 25x25 layout's graph 7-50 ms (a new layout
every episode), so actions are cached per state for the layout's lifetime, and
``released_expert(types)``, what the crossing tasks use, runs the same graph and search compiled
(``released_expert.cpp``, ``coopnav_advisor.kernels``) where the extension is available: builds
about 10x and searches about 25x faster. ``ReleasedExpert`` stays the reference and the fallback.
"""

from __future__ import annotations

import numpy as np

from coopnav_advisor.grid.crossing import _DIR, _EMPTY_CODE, _GOAL, FORWARD, LEFT, RIGHT

__all__ = ["ReleasedExpert", "CompiledReleasedExpert", "released_expert"]

_EMPTY = _EMPTY_CODE[0]
_OFFSETS = ((-1, 0, 0), (0, -1, 0), (0, 0, -1), (1, 0, 0), (0, 1, 0), (0, 0, 1))


def _edge_action(s: tuple[int, int, int], t: tuple[int, int, int]) -> int | None:
    """The action that takes state ``s`` to state ``t``, or None if no single action does."""
    dx, dy, turn = t[0] - s[0], t[1] - s[1], (t[2] - s[2]) % 4
    if (dx != 0) + (dy != 0) + (turn != 0) != 1 or turn == 2:
        return None
    if turn == 1:
        return RIGHT
    if turn == 3:
        return LEFT
    return FORWARD if _DIR[s[2]] == (dx, dy) else None


class ReleasedExpert:
    """The released expert on one layout of cell ``types`` (W, H), MiniGrid codes; see the module docstring."""

    def __init__(self, types: np.ndarray) -> None:
        types = np.asarray(types)
        W, H = types.shape
        self._height = H
        n = W * H * 4
        self.goal = n  # the joined goal node
        self.succ: list[list[int]] = [[] for _ in range(n + 1)]
        self.pred: list[list[int]] = [[] for _ in range(n + 1)]
        self._action: dict[tuple[int, int], int] = {}
        self._cache: dict[int, int] = {}
        walkable = (types == _EMPTY) | (types == _GOAL)
        for x in range(W):
            for y in range(H):
                for r in range(4):
                    s = (x, y, r)
                    if walkable[x, y]:
                        for ox, oy, orot in _OFFSETS:
                            t = (x + ox, y + oy, (r + orot) % 4)
                            if self._added(t, s) and walkable[t[0], t[1]]:
                                self._add_edge(s, t)
                                self._add_edge(t, s)
                    if types[x, y] == _GOAL:
                        self._link(self._id(s), self.goal, None)

    def _id(self, s: tuple[int, int, int]) -> int:
        return (s[0] * self._height + s[1]) * 4 + s[2]

    def _added(self, t: tuple[int, int, int], s: tuple[int, int, int]) -> bool:
        """Whether node ``t`` is already in the graph when ``s`` is added (nodes go in x, y, r order)."""
        return t[0] >= 0 and 0 <= t[1] < self._height and self._id(t) < self._id(s)

    def _add_edge(self, s: tuple[int, int, int], t: tuple[int, int, int]) -> None:
        action = _edge_action(s, t)
        if action is not None:
            self._link(self._id(s), self._id(t), action)

    def _link(self, u: int, v: int, action: int | None) -> None:
        if (u, v) in self._action:  # networkx keeps an edge's first position
            return
        self.succ[u].append(v)
        self.pred[v].append(u)
        self._action[(u, v)] = action

    def action(self, x: int, y: int, d: int) -> int | None:
        """The released expert's action in state (x, y, d); None where it has none (no path, or at the goal)."""
        source = self._id((x, y, d))
        if source not in self._cache:
            path = self._shortest_path(source)
            self._cache[source] = None if path is None or len(path) <= 2 else self._action[(path[0], path[1])]
        return self._cache[source]

    def _shortest_path(self, source: int) -> list[int] | None:
        """``networkx.bidirectional_shortest_path`` from ``source`` to the joined goal node."""
        pred, succ = {source: None}, {self.goal: None}
        forward, reverse = [source], [self.goal]
        meet = None
        while forward and reverse and meet is None:
            if len(forward) <= len(reverse):
                level, forward = forward, []
                for v in level:
                    for w in self.succ[v]:
                        if w not in pred:
                            forward.append(w)
                            pred[w] = v
                        if w in succ:
                            meet = w
                            break
                    if meet is not None:
                        break
            else:
                level, reverse = reverse, []
                for v in level:
                    for w in self.pred[v]:
                        if w not in succ:
                            succ[w] = v
                            reverse.append(w)
                        if w in pred:
                            meet = w
                            break
                    if meet is not None:
                        break
        if meet is None:
            return None
        path = []
        w = meet
        while w is not None:
            path.append(w)
            w = pred[w]
        path.reverse()
        w = succ[path[-1]]
        while w is not None:
            path.append(w)
            w = succ[w]
        return path


class CompiledReleasedExpert:
    """``ReleasedExpert`` on the compiled graph and search (same actions; ``released_expert.cpp``)."""

    def __init__(self, types: np.ndarray, module) -> None:
        types = np.asarray(types)
        walkable = ((types == _EMPTY) | (types == _GOAL)).astype(np.uint8)
        self._graph = module.ExpertGraph(walkable, (types == _GOAL).astype(np.uint8),
                                         np.asarray(_DIR, dtype=np.int64), FORWARD, LEFT, RIGHT)

    def action(self, x: int, y: int, d: int) -> int | None:
        """The released expert's action in state (x, y, d); None where it has none (no path, or at the goal)."""
        action = self._graph.action(x, y, d)
        return None if action < 0 else action


def released_expert(types: np.ndarray) -> ReleasedExpert | CompiledReleasedExpert:
    """The released expert on layout ``types``: compiled where the extension is available, else
    the Python ``ReleasedExpert``."""
    from coopnav_advisor import kernels

    module = kernels.compiled("released_expert")
    return ReleasedExpert(types) if module is None else CompiledReleasedExpert(types, module)
