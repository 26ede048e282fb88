"""Rules, observations and experts of the grid tasks (PoisonedDoors, 2D-Lighthouse)."""

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from coopnav_advisor.grid import make_batched
from coopnav_advisor.grid import lighthouse as lh
from coopnav_advisor.grid import poisoned_doors as pd

CODE = pd.DEFAULT_CODE


# ---------------------------------------------------------------- PoisonedDoors ----------------
def _pd(n=1, **kw):
    env = pd.BatchedPoisonedDoors(n, seed=0, **kw)
    env.reset()
    return env


def test_pd_code_door_pays_one_after_the_whole_code():
    env = _pd()
    obs, r, term, trunc, _ = env.step(np.array([3]))
    assert obs[0] == 1 and r[0] == 0 and not term[0]
    for k, symbol in enumerate(CODE):
        obs, r, term, trunc, _ = env.step(np.array([symbol]))
        if k < len(CODE) - 1:
            assert obs[0] == 2 and r[0] == 0 and not term[0] and not trunc[0]
    assert obs[0] == 3 and r[0] == 1.0 and term[0] and not trunc[0]
    assert env.t[0] == 11


@pytest.mark.parametrize("wrong_at", [0, 4, 9])
@pytest.mark.parametrize("kind", ["symbol", "door"])
def test_pd_wrong_action_while_entering_code_ends_with_zero(wrong_at, kind):
    env = _pd()
    env.step(np.array([3]))
    for symbol in CODE[:wrong_at]:
        env.step(np.array([symbol]))
    bad = (CODE[wrong_at] + 1) % 3 if kind == "symbol" else 5
    obs, r, term, trunc, _ = env.step(np.array([bad]))
    assert obs[0] == 3 and r[0] == 0.0 and term[0]


def test_pd_other_doors_pay_plus_or_minus_two():
    env = _pd(300)
    good = env.good_door.copy()
    assert set(good) == {1, 2, 3}
    for door in (1, 2, 3):
        env.reset(seed=1)
        good = env.good_door.copy()
        obs, r, term, _, _ = env.step(np.full(300, 3 + door))
        assert term.all() and (obs == 3).all()
        np.testing.assert_array_equal(r, np.where(good == door, 2.0, -2.0))


def test_pd_symbols_before_a_door_do_nothing_and_time_limit_truncates():
    env = _pd(max_steps=11)
    for t in range(10):
        obs, r, term, trunc, _ = env.step(np.array([t % 3]))
        assert obs[0] == 0 and r[0] == 0 and not term[0] and not trunc[0]
    obs, r, term, trunc, _ = env.step(np.array([0]))
    assert trunc[0] and not term[0] and r[0] == 0 and obs[0] == 3
    with pytest.raises(RuntimeError):
        env.step(np.array([0]))
    assert env.reset_done(np.array([True]))[0] == 0


def test_pd_expert_on_hand_made_states_and_its_return():
    assert pd.expert_action(np.array([0, 0, 0]), np.zeros(3, int), np.array([1, 2, 3])).tolist() == [4, 5, 6]
    assert pd.expert_action(np.array([1, 2, 2]), np.array([0, 3, 9]), np.ones(3, int)).tolist() == [
        CODE[0], CODE[3], CODE[9]]
    assert pd.expert_action(np.array([3]), np.array([0]), np.array([2])).tolist() == [0]
    env = _pd(500)
    actions = env.expert_actions()
    assert (actions >= 4).all()  # it never takes door 0 or a symbol when choosing
    _, r, term, _, _ = env.step(actions)
    assert term.all() and (r == 2.0).all()


def test_pd_expert_finishes_the_code_from_student_states():
    env = _pd(1)
    env.step(np.array([3]))
    total = 0.0
    while env.phase[0] != 3:
        _, r, _, _, _ = env.step(env.expert_actions())
        total += r[0]
    assert total == 1.0


def test_pd_bad_arguments_are_clear_errors():
    with pytest.raises(ValueError, match="code"):
        pd.BatchedPoisonedDoors(2, code=(0, 3))
    with pytest.raises(ValueError, match="max_steps"):
        pd.BatchedPoisonedDoors(2, max_steps=5)
    with pytest.raises(ValueError, match="num_envs"):
        pd.BatchedPoisonedDoors(0)
    env = _pd(2)
    with pytest.raises(ValueError, match="actions"):
        env.step(np.array([7, 0]))
    with pytest.raises(ValueError, match="actions"):
        env.step(np.array([0]))
    with pytest.raises(ValueError, match="unknown task"):
        make_batched("lava", 2)


def test_pd_gymnasium_view():
    env = pd.PoisonedDoorsEnv()
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs == 0 and info["expert_action"] == 3 + info["good_door"]
    obs, r, term, trunc, info = env.step(info["expert_action"])
    assert (obs, r, term, trunc) == (3, 2.0, True, False)
    env.reset(seed=3)
    with pytest.raises(ValueError, match="action"):
        env.step(9)


# ---------------------------------------------------------------- 2D-Lighthouse ----------------
def _lh(n=1, R=3, i=1, j=None, goal=0, **kw):
    env = lh.BatchedLighthouse(n, world_radius=R, view_radius=i, expert_view_radius=j, seed=0, **kw)
    env.reset(goals=np.full(n, goal))
    return env


def _walk(env, actions):
    out = None
    for a in actions:
        out = env.step(np.array([a]))
    return out


def test_lh_encoding_size_and_index_range():
    assert lh.OBS_SIZE == 4**4 * 5**2 == 6400
    tuples = np.array([[3, 3, 3, 3, 4, 4], [0, 0, 0, 0, 0, 0]])
    assert lh.obs_index(tuples).tolist() == [6399, 0]
    env = lh.BatchedLighthouse(64, world_radius=5, view_radius=2, seed=1)
    obs = env.reset()
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(300):
        obs, _, term, trunc, _ = env.step(rng.integers(0, 4, 64))
        assert ((obs >= 0) & (obs < lh.OBS_SIZE)).all()
        seen.update(obs.tolist())
        obs = env.reset_done(term | trunc)
    assert len(seen) > 50


def test_lh_start_view_and_walls():
    env = _lh(R=3, i=1)
    assert env.observation_tuples(1)[0].tolist() == [0, 0, 0, 0, 4, 4]
    # two steps to -x: the view toward both -x corners reaches the x = -R edge
    _walk(env, [2, 2])
    t = env.observation_tuples(1)[0]
    assert t[:4].tolist() == [lh.WALL, lh.WALL, lh.EMPTY, lh.EMPTY]
    assert t[5] == 2 and t[4] == 4  # last action -x, not on an edge yet (x = -2, R = 3)
    _walk(env, [2])  # now on the edge x = -R, pushed there by the last action
    assert env.observation_tuples(1)[0][4] == 2
    _walk(env, [2])  # bumping into the wall leaves the agent in place
    assert env.pos[0].tolist() == [-3, 0]
    _walk(env, [1])  # moving along the edge: border = first edge stood on
    assert env.observation_tuples(1)[0][4:].tolist() == [2, 1]


def test_lh_corner_memory_persists():
    env = _lh(R=3, i=1, goal=3)  # goal at (+, +); corner 0 (-, -) is a wrong corner
    _walk(env, [2, 2, 3, 3])  # (-2, -2): corner 0 within distance 1
    assert env.observation_tuples(1)[0][0] == lh.WRONG_CORNER
    _walk(env, [1, 1, 1, 1, 0, 0])  # (0, 2): far from corner 0 again
    t = env.observation_tuples(1)[0]
    assert t[0] == lh.WRONG_CORNER and t[3] != lh.GOAL
    # a larger view radius remembers more: from the same history corner 3 is seen at radius 3
    assert env.observation_tuples(3)[0][3] == lh.GOAL


def test_lh_rewards_goal_and_time_limit():
    env = _lh(R=2, i=1, goal=3, max_steps=50)
    _, r, term, trunc, _ = _walk(env, [0])
    assert r[0] == pytest.approx(-0.01) and not term[0]
    _, r, term, trunc, _ = _walk(env, [0, 1, 1])
    assert r[0] == pytest.approx(0.99) and term[0] and not trunc[0]
    env = _lh(R=2, i=1, goal=3, max_steps=5)
    for k in range(5):
        _, r, term, trunc, _ = env.step(np.array([2]))
    assert trunc[0] and not term[0] and r[0] == pytest.approx(-1.0)
    # a wrong corner does not end the episode
    env = _lh(R=2, i=1, goal=3)
    _, r, term, _, _ = _walk(env, [2, 2, 3, 3])
    assert env.pos[0].tolist() == [-2, -2] and not term[0] and r[0] == pytest.approx(-0.01)


def test_lh_expert_on_hand_made_tuples():
    E, G, W, X = lh.EMPTY, lh.GOAL, lh.WRONG_CORNER, lh.WALL
    cases = [
        ([E, E, E, G, 4, 4], 0),  # goal at (+, +): +x first
        ([E, E, E, G, 0, 0], 1),  # standing on x = R: +y
        ([G, X, E, E, 3, 3], 2),  # goal at (-, -), on y = -R: -x
        ([E, E, E, E, 4, 4], 2),  # nothing seen: go for corner (-, -), x first
        ([X, X, E, E, 2, 2], 3),  # on x = -R: follow the wall toward (-, -)
        ([W, X, E, E, 2, 3], 1),  # (-, -) wrong: next corner is (-, +), up the wall
        ([W, W, E, E, 2, 1], 0),  # (-, -), (-, +) wrong: head for (+, +)
        ([W, W, E, W, 0, 0], 3),  # three wrong: the goal must be (+, -)
    ]
    tuples = np.array([c[0] for c in cases])
    assert lh.expert_action(tuples).tolist() == [c[1] for c in cases]


def test_lh_expert_episode_lengths():
    # the wall follower, j = 1, R = 15 by hand: goal (-,-) 30 steps; (-,+) 29 + 29 = 58;
    # (+,+) 57 + 31 = 88; (+,-) 86 + 30 = 116 -> mean 73.
    assert lh.expert_mean_episode_length(15, 1, teacher="wall_follower") == 73.0
    for teacher in lh.TEACHERS:
        assert lh.expert_mean_episode_length(15, 15, teacher=teacher) == 30.0  # sees all corners
        lengths = [lh.expert_mean_episode_length(15, j, teacher=teacher) for j in (1, 5, 9, 13, 15)]
        assert lengths == sorted(lengths, reverse=True)
        for R in (2, 5):
            assert lh.expert_mean_episode_length(R, R, teacher=teacher) == 2 * R


def test_lh_released_teacher_is_optimal():
    # The released code's optimum (8 j + 20 (R - j)) / 4: 72 at j = 1, 48 at j = 9 for R = 15. The
    # released teacher attains it at every radius; the wall follower only at j = R.
    assert lh.optimal_mean_episode_length(15, 1) == 72.0 and lh.optimal_mean_episode_length(15, 9) == 48.0
    for R in (3, 8, 15):
        for j in range(1, R + 2):
            assert lh.expert_mean_episode_length(R, j) == lh.optimal_mean_episode_length(R, j), (R, j)
    assert lh.expert_mean_episode_length(15, 9, teacher="wall_follower") == 57.0


# The goal corner of each of the released test's 200 episodes, read from the released
# environment (LightHouseEnvironment.set_seed(2**31 - 1 + k); random_reset(); corner index).
RELEASED_TEST_CORNERS = (
    "33101102103323010112322211220200310123222133003311031101301001012101033203233012213312102222"
    "13310212200102202120213022230020010200131312131201233332121122200301332022322210013131022121"
    "0001032312230230")


def test_lh_released_test_goals_are_the_released_test_set():
    goals = lh.released_test_goals(200)
    assert "".join(map(str, goals)) == RELEASED_TEST_CORNERS
    assert np.bincount(goals).tolist() == [50, 51, 57, 42]
    # on them the released teacher is shorter than the formula's optimum (the released code's own
    # teacher, run on its own test set: 70.6, 59.0 and 47.4 steps at i = 1, 5, 9)
    for i, expected in ((1, 70.6), (5, 59.0), (9, 47.4)):
        env = lh.BatchedLighthouse(200, world_radius=15, view_radius=i, seed=0)
        env.reset(goals=goals)
        alive, length = np.ones(200, dtype=bool), np.zeros(200)
        while alive.any():
            _, _, term, trunc, _ = env.step(env.expert_actions())
            length[alive] += 1
            alive &= ~(term | trunc)
            env.reset_done(term | trunc)
        assert length.mean() == pytest.approx(expected)


def test_lh_validation_goals_follow_the_config():
    from coopnav_advisor.ppo.config import TrainConfig
    from coopnav_advisor.ppo.ppo import validation_goals

    assert validation_goals("lighthouse", 200).tolist() == lh.released_test_goals(200).tolist()
    assert validation_goals("lighthouse", 6, "balanced").tolist() == [0, 1, 2, 3, 0, 1]
    with pytest.raises(ValueError, match="lighthouse_goals must be one of released, balanced"):
        validation_goals("lighthouse", 6, "uniform")
    assert TrainConfig(task="lighthouse").lighthouse_test_goals == "released"
    assert TrainConfig.from_run_json({"task": "lighthouse", "method": "bc"}).lighthouse_test_goals == "balanced"


def test_lh_released_teacher_on_hand_made_tuples():
    E, G, W, X, N = lh.EMPTY, lh.GOAL, lh.WRONG_CORNER, lh.WALL, lh.NO_ACTION
    cases = [  # corners (-,-), (-,+), (+,-), (+,+); border; last action
        ([E, E, E, E, N, N], 1),  # nothing yet: +y
        ([E, E, E, E, N, 1], 1),  # keep going
        ([E, X, E, X, N, 1], 2),  # a wall came into view on the +y side while moving +y: turn to -x
        ([E, G, E, E, N, 1], 1),  # goal at (-, +): push to y = R first ...
        ([E, G, E, E, 1, 1], 2),  # ... then -x
        ([E, E, E, G, N, 1], 0),  # goal at (+, +): +x first
        ([E, W, E, E, 1, 1], 3),  # only (-, +) is wrong: leave it along -y
        ([E, W, E, W, 1, 3], 3),  # (-, +) and (+, +) wrong: -y
        ([W, W, E, E, 3, 3], 0),  # (-, -) and (-, +) wrong: +x
        ([W, W, W, E, 0, 0], 0),  # three wrong, the goal not in view yet: no rule fires, keep the last action
    ]
    tuples = np.array([c[0] for c in cases])
    assert lh.released_expert_action(tuples).tolist() == [c[1] for c in cases]
    assert lh.teacher_action(tuples, "wall_follower").tolist() == lh.expert_action(tuples).tolist()
    with pytest.raises(ValueError, match="teacher must be one of released, wall_follower"):
        lh.teacher_action(tuples, "oracle")
    with pytest.raises(ValueError, match="teacher must be one of"):
        lh.BatchedLighthouse(2, teacher="oracle")


def test_lh_released_teacher_is_the_released_query_expert_on_every_view():
    # the released FindGoalLightHouseTask.query_expert, a function of the view tuple, recorded for
    # all 6400 tuples by scripts/released_lighthouse_expert_fixture.py (-1: the released code has no
    # action there, in views no episode reaches)
    fixture = json.loads((Path(__file__).parent / "fixtures" / "released_lighthouse_expert.json").read_text())
    views = np.array(list(itertools.product(range(4), range(4), range(4), range(4), range(5), range(5))))
    released = np.array(fixture["actions"])
    defined = released >= 0
    assert defined.sum() == 6388
    assert (lh.released_expert_action(views[defined]) == released[defined]).all()


def test_lh_teacher_uses_its_own_view():
    env = _lh(R=15, i=1, j=15, goal=3)
    assert env.expert_actions()[0] == 0  # sees the goal at (+, +) from the centre
    assert lh.expert_action(env.observation_tuples(1))[0] == 2  # an f^1 teacher would go -x
    env.reset(goals=np.array([0]))
    assert env.expert_actions()[0] == 2


def test_lh_bad_arguments_are_clear_errors():
    with pytest.raises(ValueError, match="view_radius"):
        lh.BatchedLighthouse(2, view_radius=0)
    with pytest.raises(ValueError, match="world_radius"):
        lh.BatchedLighthouse(2, world_radius=-1)
    with pytest.raises(ValueError, match="expert_view_radius"):
        lh.BatchedLighthouse(2, expert_view_radius=0)
    env = _lh(2)
    with pytest.raises(ValueError, match="actions"):
        env.step(np.array([4, 0]))
    with pytest.raises(ValueError, match="goals"):
        env.reset(goals=np.array([0, 5]))


def test_lh_gymnasium_view():
    env = lh.LighthouseEnv(world_radius=4, view_radius=2)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (6400,) and obs.sum() == 1.0
    assert obs[lh.obs_index(info["obs_tuple"])] == 1.0
    total, done = 0.0, False
    while not done:
        obs, r, term, trunc, info = env.step(info["expert_action"])
        total += r
        done = term or trunc
    assert term and total > 0
    view = lh.LighthouseEnv(world_radius=2, render_mode="ansi")
    view.reset(seed=0)
    text = view.render()
    assert text.count("A") == 1 and text.count("G") == 1 and len(text.splitlines()) == 5


def test_pd_defaults_are_the_released_codes():
    """Episodes of up to 100 steps and the code upstream draws: random.seed(10), ten randint(0, 2)."""
    import random

    state = random.getstate()
    random.seed(10)
    upstream = tuple(random.randint(0, 2) for _ in range(10))
    random.setstate(state)
    assert pd.DEFAULT_CODE == upstream
    env = pd.BatchedPoisonedDoors(1)
    assert env.max_steps == 100
    env.reset()
    for _ in range(99):  # symbols while choosing are no-ops: the episode goes on
        obs, r, term, trunc, _ = env.step(np.array([0]))
        assert not (term[0] or trunc[0]) and obs[0] == 0
    _, r, term, trunc, _ = env.step(np.array([0]))
    assert trunc[0] and not term[0] and r[0] == 0


def test_lh_design_features_are_the_released_factorial_design():
    # the released FactorialDesignCornerSensor(degree=-1): patsy's coding of the six-way interaction
    import itertools

    import pandas as pd
    import patsy

    names, levels = ["s0", "s1", "s2", "s3", "b0", "a0"], (4, 4, 4, 4, 5, 5)
    tuples = np.array(list(itertools.product(*[range(k) for k in levels])))
    formula = ":".join(f"C({n}, levels={list(range(k))})" for n, k in zip(names, levels))
    released = np.asarray(patsy.dmatrix(formula, pd.DataFrame(tuples, columns=names)), dtype=bool)
    released = released[np.argsort(lh.obs_index(tuples))]  # rows in our observation-index order
    table = lh.design_features()
    assert table.shape == (lh.OBS_SIZE, 13) and table.min() == 0 and table.max() == lh.OBS_SIZE
    ours = np.zeros((lh.OBS_SIZE, lh.OBS_SIZE + 1), dtype=bool)
    ours[np.arange(lh.OBS_SIZE)[:, None], table] = True
    ours = ours[:, :-1]  # drop the padding column
    columns = lambda m: sorted(map(bytes, np.packbits(m.T, axis=1)))  # each feature as the set of tuples it is on in
    assert columns(ours) == columns(released)
    assert (ours[:, 0]).all()  # feature 0 is the intercept
