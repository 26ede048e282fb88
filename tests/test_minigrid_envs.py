"""MiniGrid crossing tasks: MiniGrid conformance, switch semantics, the BFS expert, the corrupt expert."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX, STATE_TO_IDX
from minigrid.envs.crossing import CrossingEnv

from coopnav_advisor.grid import TASKS, make_batched
from coopnav_advisor.grid.crossing import (
    CROSSING_TASKS,
    FORWARD,
    LEFT,
    LIGHTS_OUT,
    OBS_VOCAB,
    RIGHT,
    SWITCH,
    UNREACHABLE,
    BatchedCrossing,
    CrossingTaskEnv,
    distance_table,
    expert_action_from_table,
)

GRIDS = [("lava", 9, 4), ("wall", 9, 4), ("lava", 15, 7), ("wall", 15, 7), ("lava", 25, 10), ("wall", 25, 10)]


def test_codes_match_minigrid_and_lights_out_is_distinct():
    assert LIGHTS_OUT == (len(OBJECT_TO_IDX), len(COLOR_TO_IDX), len(STATE_TO_IDX))
    assert LIGHTS_OUT[0] not in OBJECT_TO_IDX.values()
    assert LIGHTS_OUT[1] not in COLOR_TO_IDX.values()
    assert LIGHTS_OUT[2] not in STATE_TO_IDX.values()
    assert OBS_VOCAB == tuple(c + 1 for c in LIGHTS_OUT)
    from coopnav_advisor.grid import crossing

    assert (crossing._WALL, crossing._LAVA, crossing._GOAL) == (
        OBJECT_TO_IDX["wall"], OBJECT_TO_IDX["lava"], OBJECT_TO_IDX["goal"])


def test_task_table_matches_the_paper():
    assert set(CROSSING_TASKS) <= set(TASKS)
    sizes = {t: (c["obstacle"], c["size"], c["num_crossings"], c["switch"], c["corrupt_within"])
             for t, c in CROSSING_TASKS.items()}
    assert sizes == {
        "lc": ("lava", 25, 10, None, None), "wc": ("wall", 25, 10, None, None),
        "lc_once_switch": ("lava", 15, 7, "once", None), "wc_once_switch": ("wall", 25, 10, "once", None),
        "lc_faulty_switch": ("lava", 9, 4, "faulty", None), "wc_faulty_switch": ("wall", 15, 7, "faulty", None),
        "lc_corrupt": ("lava", 15, 7, None, 10), "wc_corrupt": ("wall", 25, 10, None, 15),
    }
    for task, cfg in CROSSING_TASKS.items():
        env = make_batched(task, 1, seed=0)
        assert env.max_steps == 4 * cfg["size"] ** 2
        assert env.num_actions == (4 if cfg["switch"] else 3)


@pytest.mark.parametrize("obstacle", ["lava", "wall"])
@pytest.mark.parametrize("size, crossings", [(9, 2), (9, 4), (15, 7), (25, 10)])
def test_base_variant_is_minigrid_step_for_step(obstacle, size, crossings):
    """Observations, rewards and episode ends equal MiniGrid's own CrossingEnv on the same layout.

    The views are computed in numpy from the layout; this compares them with MiniGrid's gen_obs on
    every step (walls occlude, lava does not; cells outside the grid read as walls).
    """
    max_steps = 60
    env = BatchedCrossing(1, obstacle=obstacle, size=size, num_crossings=crossings, max_steps=max_steps, seed=3)
    obs = env.reset()
    ref = CrossingEnv(size=size, num_crossings=crossings, obstacle_type=obstacle, max_steps=max_steps)
    ref_obs, _ = ref.reset(seed=int(env.layout_seed[0]))
    rng = np.random.default_rng(0)
    episodes = hidden = 0
    for _ in range(600):
        np.testing.assert_array_equal(obs[0], ref_obs["image"])
        hidden += int((obs[0][..., 0] == 0).sum())
        a = int(rng.choice(3, p=[0.2, 0.2, 0.6]))  # mostly forward, to see many positions
        obs, r, term, trunc, _ = env.step(np.array([a]))
        ref_obs, ref_r, ref_term, ref_trunc, _ = ref.step(a)
        assert (r[0], term[0], trunc[0]) == (pytest.approx(ref_r), ref_term, ref_trunc)
        if term[0] or trunc[0]:
            episodes += 1
            obs = env.reset_done(term | trunc)
            ref_obs, _ = ref.reset(seed=int(env.layout_seed[0]))  # the layout our env drew
    assert episodes >= 5
    if obstacle == "wall":
        assert hidden > 0  # occlusion was exercised


@pytest.mark.parametrize("task", ["lc_faulty_switch", "wc_once_switch", "lc_corrupt"])
def test_every_env_of_a_batch_moves_as_minigrid_moves_its_agent(task):
    """The batched step (all envs at once) against one MiniGrid CrossingEnv per env, stepped with
    the same actions: position, direction, step count, reward and episode ends after every step;
    the switch is MiniGrid's no-op "done" action."""
    n = 6
    env = make_batched(task, n, seed=7, max_steps=100)
    env.reset()
    c = CROSSING_TASKS[task]
    refs = [CrossingEnv(size=c["size"], num_crossings=c["num_crossings"], obstacle_type=c["obstacle"], max_steps=100)
            for _ in range(n)]
    for i, ref in enumerate(refs):
        ref.reset(seed=int(env.layout_seed[i]))
        assert set(np.unique(env.grid_types(i))) <= {1, 2, 8, 9}  # empty, wall, goal, lava: nothing else to enter
    sticky = c["corrupt_within"] is not None

    def closest_now(i, closest):  # the corrupt expert's memory, from MiniGrid's agent (+ 1: upstream's count)
        (x, y), d = refs[i].agent_pos, refs[i].agent_dir
        distance = int(distance_table(env.grid_types(i))[x, y, d])
        return closest if distance == UNREACHABLE else min(closest, distance + 1)

    closest = [closest_now(i, np.iinfo(np.int64).max) for i in range(n)] if sticky else None
    rng = np.random.default_rng(1)
    ends = goals = replays = 0
    for _ in range(400):
        random = rng.choice(env.num_actions, n, p=[0.2, 0.2, 0.5, 0.1] if env.num_actions == 4 else [0.25, 0.25, 0.5])
        actions = np.where(rng.random(n) < 0.7, env.clean_expert_actions(), random)  # the expert reaches goals
        _, r, term, trunc, _ = env.step(actions)
        for i, ref in enumerate(refs):
            _, ref_r, ref_term, ref_trunc, _ = ref.step(6 if actions[i] == SWITCH else int(actions[i]))
            assert (tuple(env.agent_pos[i]), env.agent_dir[i], env.step_count[i]) == (
                tuple(ref.agent_pos), ref.agent_dir, ref.step_count)
            assert (r[i], term[i], trunc[i]) == (np.float32(ref_r), ref_term, ref_trunc)
            if sticky:
                closest[i] = closest_now(i, closest[i])
        done = term | trunc
        ends, goals = ends + int(done.sum()), goals + int((r > 0).sum())
        seeds = env.layout_seed.copy()
        env.reset_done(done)
        replays += int((done & (env.layout_seed == seeds)).sum())
        for i in np.flatnonzero(done):
            refs[i].reset(seed=int(env.layout_seed[i]))
            if sticky:
                closest[i] = closest_now(i, np.iinfo(np.int64).max)
        if sticky:
            assert env._closest.tolist() == closest
    assert ends >= 20 and goals >= 5
    assert replays > 0  # failed layouts were replayed (all three tasks replay them)


def test_views_match_minigrid_in_every_direction_and_position():
    """Every free cell and direction of a few wall layouts: the compiled and the numpy view equal MiniGrid's."""
    from coopnav_advisor import kernels

    assert kernels.compiled("crossing_views") is not None  # the suite checks the code the runs use
    env = BatchedCrossing(1, obstacle="wall", size=15, num_crossings=7, seed=5)
    for _ in range(3):
        env.reset()
        free = np.argwhere(env.grid_types(0) != 2)
        for x, y in free[:: max(1, len(free) // 40)]:
            for d in range(4):
                env.agent_pos[0], env.agent_dir[0] = (x, y), d
                mg = env.minigrid_env(0)
                expected = type(mg).gen_obs(mg)["image"]
                np.testing.assert_array_equal(env._views(np.array([0]))[0], expected)
                np.testing.assert_array_equal(env._views_numpy(np.array([0]))[0], expected)


@pytest.mark.parametrize("task", sorted(CROSSING_TASKS))
def test_compiled_views_are_the_numpy_views_along_random_episodes(task):
    env = make_batched(task, 12, seed=3)
    env.reset()
    rng = np.random.default_rng(4)
    for _ in range(150):
        idx = np.flatnonzero(rng.random(env.num_envs) < 0.6)  # any subset of envs, as the env asks
        compiled, reference = env._views(idx), env._views_numpy(idx)
        assert compiled.dtype == reference.dtype == np.int64
        np.testing.assert_array_equal(compiled, reference)
        _, _, term, trunc, _ = env.step(rng.integers(0, 3, size=env.num_envs))
        env.reset_done(term | trunc)


def test_compiled_views_refuse_a_window_outside_the_grid():
    from coopnav_advisor import kernels

    env = make_batched("wc", 1, seed=0)
    env.reset()
    env.agent_pos[0] = (env.size + 5, 0)
    with pytest.raises(IndexError, match="leaves the padded grid"):
        env._views(np.array([0]))
    assert kernels.compiled("crossing_views") is not None


def _lit(env: BatchedCrossing, i: int = 0) -> np.ndarray:
    """MiniGrid's own observation of env ``i`` (its gen_obs, which BatchedCrossing does not call)."""
    mg = env.minigrid_env(i)
    return type(mg).gen_obs(mg)["image"]


@pytest.mark.parametrize("lights_out, code", [("zeros", (0, 0, 0)), ("distinct", LIGHTS_OUT)])
def test_once_switch_dark_until_switch_then_lit_for_the_rest(lights_out, code):
    env = BatchedCrossing(1, obstacle="wall", size=9, num_crossings=1, switch="once", seed=0, lights_out=lights_out)
    obs = env.reset()
    dark = np.broadcast_to(np.array(code), obs[0].shape)
    np.testing.assert_array_equal(obs[0], dark)
    for a in (LEFT, FORWARD, RIGHT):
        obs, *_ = env.step(np.array([a]))
        np.testing.assert_array_equal(obs[0], dark)
    pos, direction, count = tuple(env.agent_pos[0]), env.agent_dir[0], env.step_count[0]
    obs, r, term, trunc, _ = env.step(np.array([SWITCH]))
    # the switch is a no-op that counts as a step, and reveals MiniGrid's observation
    assert tuple(env.agent_pos[0]) == pos and env.agent_dir[0] == direction
    assert env.step_count[0] == count + 1 and r[0] == 0 and not term[0]
    np.testing.assert_array_equal(obs[0], _lit(env))
    assert not (obs[0] == dark).all()
    for a in (LEFT, FORWARD, RIGHT, FORWARD):
        obs, _, term, trunc, _ = env.step(np.array([a]))
        np.testing.assert_array_equal(obs[0], _lit(env))
    # a new episode is dark again
    obs = env.reset_done(np.array([True]))
    np.testing.assert_array_equal(obs[0], dark)


@pytest.mark.parametrize("lights_out, code", [("zeros", (0, 0, 0)), ("distinct", LIGHTS_OUT)])
def test_faulty_switch_reveals_one_step_only(lights_out, code):
    env = BatchedCrossing(1, obstacle="wall", size=9, num_crossings=1, switch="faulty", seed=0, lights_out=lights_out)
    obs = env.reset()
    dark = np.broadcast_to(np.array(code), obs[0].shape)
    np.testing.assert_array_equal(obs[0], dark)
    obs, *_ = env.step(np.array([SWITCH]))
    np.testing.assert_array_equal(obs[0], _lit(env))
    obs, *_ = env.step(np.array([LEFT]))
    np.testing.assert_array_equal(obs[0], dark)
    obs, *_ = env.step(np.array([SWITCH]))
    np.testing.assert_array_equal(obs[0], _lit(env))
    obs, *_ = env.step(np.array([SWITCH]))  # switching again keeps the lights on for that step
    np.testing.assert_array_equal(obs[0], _lit(env))
    obs, *_ = env.step(np.array([FORWARD]))
    np.testing.assert_array_equal(obs[0], dark)


def test_switch_counts_towards_the_time_limit():
    env = BatchedCrossing(2, obstacle="lava", size=9, num_crossings=1, switch="once", max_steps=5, seed=0)
    env.reset()
    for t in range(5):
        _, r, term, trunc, _ = env.step(np.array([SWITCH, SWITCH]))
    assert trunc.all() and not term.any() and (r == 0).all()


def _state_graph(types: np.ndarray) -> nx.DiGraph:
    """The (x, y, direction) transition graph of the rules, with a 'goal' sink (networkx, for checking)."""
    g = nx.DiGraph()
    dirs = ((1, 0), (0, 1), (-1, 0), (0, -1))
    wall, lava, goal = OBJECT_TO_IDX["wall"], OBJECT_TO_IDX["lava"], OBJECT_TO_IDX["goal"]
    w, h = types.shape
    for x in range(w):
        for y in range(h):
            if types[x, y] in (wall, lava, goal):
                continue
            for d in range(4):
                g.add_edge((x, y, d), (x, y, (d - 1) % 4))
                g.add_edge((x, y, d), (x, y, (d + 1) % 4))
                fx, fy = x + dirs[d][0], y + dirs[d][1]
                if types[fx, fy] == goal:
                    g.add_edge((x, y, d), "goal")
                elif types[fx, fy] not in (wall, lava):
                    g.add_edge((x, y, d), (fx, fy, d))
    return g


@pytest.mark.parametrize("obstacle,size,crossings", GRIDS)
def test_distance_table_matches_networkx(obstacle, size, crossings):
    env = BatchedCrossing(3, obstacle=obstacle, size=size, num_crossings=crossings, seed=size)
    env.reset()
    for i in range(env.num_envs):
        types = env.grid_types(i)
        dist = distance_table(types)
        lengths = nx.single_source_shortest_path_length(_state_graph(types).reverse(copy=False), "goal")
        for x in range(size):
            for y in range(size):
                for d in range(4):
                    if types[x, y] == OBJECT_TO_IDX["goal"]:
                        assert dist[x, y, d] == 0
                    else:
                        assert dist[x, y, d] == lengths.get((x, y, d), UNREACHABLE), (x, y, d)
        # the networkx shortest path from the start has the table's length
        assert nx.shortest_path_length(_state_graph(types), (1, 1, 0), "goal") == dist[1, 1, 0]


@pytest.mark.parametrize("task", list(CROSSING_TASKS))
def test_expert_reaches_the_goal_by_a_shortest_path(task):
    """On generated grids of every task's size the (uncorrupted) expert reaches the goal in exactly
    its table's distance, with MiniGrid's reward, never using the switch."""
    kwargs = {**CROSSING_TASKS[task], "corrupt_within": None}
    env = BatchedCrossing(8, seed=1, **kwargs)
    env.reset()
    start = env.expert_distance()
    assert (start < UNREACHABLE).all()
    alive = np.ones(env.num_envs, dtype=bool)
    length = np.zeros(env.num_envs, dtype=np.int64)
    reward = np.zeros(env.num_envs)
    while alive.any():
        a = env.expert_actions()
        assert (a < 3).all()  # navigation actions only, also in the dark
        _, r, term, trunc, _ = env.step(a)
        reward[alive] += r[alive]
        length[alive] += 1
        assert not (alive & trunc).any()
        assert (r[alive & term] > 0).all()  # terminating only at the goal, never in lava
        alive &= ~term
        env.reset_done(term)
    np.testing.assert_array_equal(length, start)
    np.testing.assert_allclose(reward, 1 - 0.9 * start / env.max_steps, rtol=1e-6)


def test_expert_action_prefers_progress_and_avoids_lava():
    types = np.full((5, 5), OBJECT_TO_IDX["wall"])
    types[1:4, 1:4] = OBJECT_TO_IDX["empty"]
    types[3, 3] = OBJECT_TO_IDX["goal"]
    types[2, 1] = OBJECT_TO_IDX["lava"]
    dist = distance_table(types)
    # at (1, 1) facing east the cell ahead is lava: the expert turns right (south) instead
    assert expert_action_from_table(dist, types, 1, 1, 0) == RIGHT
    assert expert_action_from_table(dist, types, 1, 1, 1) == FORWARD
    assert dist[2, 1].max() == UNREACHABLE


def test_current_corrupt_expert_is_random_while_within_nc_steps():
    """``corruption="current"``: random exactly where the current distance is at most N_C."""
    n_c = 4
    env = BatchedCrossing(64, obstacle="lava", size=9, num_crossings=2, corrupt_within=n_c, seed=5,
                          corruption="current")
    env.reset()
    far, near, near_actions = 0, 0, []
    alive = np.ones(env.num_envs, dtype=bool)
    while alive.any():
        corrupt = env.expert_actions()
        np.testing.assert_array_equal(corrupt, env.expert_actions())  # stable until the next step
        dist = env.expert_distance()
        clean = env.clean_expert_actions()
        is_far = alive & (dist > n_c)
        is_near = alive & (dist <= n_c) & (dist > 0)
        np.testing.assert_array_equal(corrupt[is_far], clean[is_far])
        far += is_far.sum()
        near += is_near.sum()
        near_actions.extend((corrupt[is_near] == clean[is_near]).tolist())
        assert ((corrupt >= 0) & (corrupt < 3)).all()
        _, _, term, _, _ = env.step(clean)  # drive with the clean expert to visit every distance
        alive &= ~term
        env.reset_done(term)
    assert far > 100 and near == 64 * n_c
    agree = np.mean(near_actions)
    assert 0.2 < agree < 0.5  # uniform over 3 actions: about 1/3 agree with the clean expert


def test_errors_name_the_argument():
    with pytest.raises(ValueError, match="obstacle"):
        BatchedCrossing(1, obstacle="water")
    with pytest.raises(ValueError, match="switch"):
        BatchedCrossing(1, switch="sometimes")
    with pytest.raises(ValueError, match="size"):
        BatchedCrossing(1, size=10)
    with pytest.raises(ValueError, match="num_crossings"):
        BatchedCrossing(1, size=9, num_crossings=7)
    with pytest.raises(ValueError, match="corrupt_within"):
        BatchedCrossing(1, corrupt_within=-1)
    with pytest.raises(ValueError, match="unknown crossing task"):
        BatchedCrossing.from_task("lc_sometimes", 1)
    env = BatchedCrossing(2, size=9, num_crossings=1)
    env.reset()
    with pytest.raises(ValueError, match="actions"):
        env.step(np.array([0]))
    with pytest.raises(ValueError, match="actions"):
        env.step(np.array([0, 3]))  # no switch in the base variant
    with pytest.raises(ValueError, match="goals"):
        env.reset(goals=np.zeros(2))


def test_gymnasium_view():
    from gymnasium.utils.env_checker import check_env

    env = CrossingTaskEnv("lc_faulty_switch", render_mode="ansi")
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and env.action_space.n == 4
    assert info["expert_action"] in (0, 1, 2) and info["lights"] is False
    obs, r, term, trunc, info = env.step(SWITCH)
    assert info["lights"] is True and isinstance(env.render(), str)
    assert ">>" in env.render()  # MiniGrid draws the agent facing east as ">>", at its start
    env.step(LEFT)  # the render follows the batched core's agent
    assert "^^" in env.render() and ">>" not in env.render()


def _clean_expert(env: BatchedCrossing) -> np.ndarray:
    return env.clean_expert_actions()


def test_sticky_corrupt_expert_stays_random_after_coming_within_nc():
    """``corruption="sticky"`` (the released code): once the agent's closest distance so far, counted
    as upstream's path length (actions + 1), is at most N_C, the expert is random for the rest of the
    episode, even after the agent walks away; before that it is the clean expert."""
    n_c = 4
    env = BatchedCrossing(48, obstacle="wall", size=9, num_crossings=1, corrupt_within=n_c, seed=2)
    env.reset()
    closest = env.expert_distance() + 1
    clean_before, walked_away = [], []
    for t in range(40):
        corrupt, clean = env.expert_actions(), _clean_expert(env)
        triggered = closest <= n_c
        clean_before.append((corrupt == clean)[~triggered])
        farther_now = triggered & (env.expert_distance() + 1 > n_c)
        walked_away.append((corrupt == clean)[farther_now])
        # approach with the clean expert until triggered, then turn in place: facing away puts the
        # agent farther than N_C again, without ever reaching the goal
        _, _, term, trunc, _ = env.step(np.where(triggered, LEFT, clean))
        assert not (term | trunc).any()  # one episode per env: the memory is per episode
        closest = np.minimum(closest, env.expert_distance() + 1)
    assert np.concatenate(clean_before).all() and len(np.concatenate(clean_before)) > 100
    agree = np.concatenate(walked_away)
    assert len(agree) > 200 and 0.2 < agree.mean() < 0.5  # uniform over 3 actions: about 1/3 agree
    # a new episode starts clean again
    env.reset_done(np.ones(env.num_envs, dtype=bool))
    far = env.expert_distance() + 1 > n_c
    np.testing.assert_array_equal(env.expert_actions()[far], _clean_expert(env)[far])


def test_sticky_corruption_threshold_counts_the_goal_node():
    """A state d actions from the goal is d + 1 away upstream: at d = N_C the expert is still clean,
    at d = N_C - 1 it is corrupt (for every draw, some action differs from the clean one)."""
    n_c = 3
    env = BatchedCrossing(200, obstacle="lava", size=9, num_crossings=1, corrupt_within=n_c, seed=4)
    env.reset()
    seen = {n_c: [], n_c - 1: []}
    for _ in range(60):
        corrupt, clean, d = env.expert_actions(), _clean_expert(env), env.expert_distance()
        fresh = env._closest == d + 1  # never closer before: the state decides
        for dist in seen:
            seen[dist].extend((corrupt == clean)[fresh & (d == dist)].tolist())
        _, _, term, trunc, _ = env.step(clean)
        env.reset_done(term | trunc)
    assert len(seen[n_c]) > 50 and all(seen[n_c])
    assert len(seen[n_c - 1]) > 50 and 0.2 < np.mean(seen[n_c - 1]) < 0.5


def test_failed_layouts_repeat_until_the_step_budget_and_successes_move_on():
    env = BatchedCrossing(1, obstacle="lava", size=9, num_crossings=1, max_steps=30, seed=0, repeat_failed_for=100)
    env.reset()
    first = int(env.layout_seed[0])
    layouts, steps_on_first = [], 0
    for _ in range(4):  # fail by timing out: 30 steps of turning left
        for _ in range(30):
            _, r, term, trunc, _ = env.step(np.array([LEFT]))
        assert trunc[0] and r[0] == 0
        steps_on_first += 30
        env.reset_done(trunc)
        layouts.append(int(env.layout_seed[0]))
    # 30, 60, 90 steps < 100: the same layout; after 120 steps a new one
    assert layouts[:3] == [first] * 3 and layouts[3] != first
    # a success moves on at once
    second = layouts[3]
    while True:
        _, r, term, trunc, _ = env.step(_clean_expert(env))
        if term[0] or trunc[0]:
            break
    assert term[0] and r[0] > 0
    env.reset_done(term)
    assert int(env.layout_seed[0]) != second


def test_repeated_layout_is_the_same_grid_and_start():
    env = BatchedCrossing(1, obstacle="wall", size=9, num_crossings=2, max_steps=5, seed=1, repeat_failed_for=50)
    obs0 = env.reset()
    grid0 = env.grid_types(0).copy()
    for _ in range(5):
        _, _, _, trunc, _ = env.step(np.array([FORWARD]))
    obs1 = env.reset_done(trunc)
    np.testing.assert_array_equal(env.grid_types(0), grid0)
    np.testing.assert_array_equal(obs1, obs0)
    assert env.step_count[0] == 0


def test_task_table_repeats_failed_layouts_where_upstream_does():
    repeating = {t for t, c in CROSSING_TASKS.items() if c["repeat_failed_for"] > 0}
    assert repeating == {"lc", "lc_corrupt", "lc_once_switch", "wc_once_switch", "lc_faulty_switch"}
    assert all(c["repeat_failed_for"] in (0, 1000) for c in CROSSING_TASKS.values())


def test_validation_layout_seeds_are_disjoint_from_training():
    train = BatchedCrossing(50, size=9, num_crossings=1, seed=0)
    val = BatchedCrossing(50, size=9, num_crossings=1, seed=0, seed_split="validation")
    train.reset()
    val.reset()
    assert train.layout_seed.max() < 2**30 <= val.layout_seed.min()


def test_an_env_without_expert_steps_as_one_with_it_and_refuses_expert_calls():
    """``expert=None`` (evaluation envs) drops the expert's bookkeeping, nothing the agent sees."""
    kwargs = dict(obstacle="wall", size=9, num_crossings=2, corrupt_within=4, seed=3)
    with_expert, without = BatchedCrossing(16, **kwargs), BatchedCrossing(16, expert=None, **kwargs)
    np.testing.assert_array_equal(with_expert.reset(), without.reset())
    actions = np.random.default_rng(0).integers(0, 3, size=(150, 16))
    for a in actions:
        for x, y in zip(with_expert.step(a), without.step(a)):
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y)
        done = with_expert.step_count >= 40  # episodes of different lengths, restarted from the rng
        np.testing.assert_array_equal(with_expert.reset_done(done), without.reset_done(done))
    np.testing.assert_array_equal(with_expert.layout_seed, without.layout_seed)
    with pytest.raises(ValueError, match="expert=None"):
        without.expert_actions()
    with pytest.raises(ValueError, match="expert=None"):
        without.clean_expert_actions()
    with pytest.raises(ValueError, match="expert"):
        BatchedCrossing(1, expert="oracle")
    obs, info = CrossingTaskEnv("wc_corrupt", expert=None).reset(seed=0)
    assert "expert_action" not in info


def test_the_evaluation_env_has_no_expert_and_the_training_env_has_one():
    from coopnav_advisor.ppo.config import TrainConfig

    cfg = TrainConfig(task="wc_corrupt", method="advisor").resolved()
    assert cfg.env_kwargs(validation=True)["expert"] is None
    assert cfg.env_kwargs()["expert"] == cfg.crossing_expert == "released"
