"""Bad input raises a clear error that names the argument and what is allowed."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from coopnav_advisor.envs import BatchedCoopNav, coopnav_v0

BAD_ARGUMENTS = [
    (dict(visibility=0), r"visibility must be a positive number or math\.inf, got 0"),
    (dict(visibility=-1.6), r"visibility must be a positive number or math\.inf, got -1\.6"),
    (dict(visibility=-math.inf), r"visibility must be a positive number"),
    (dict(visibility=math.nan), r"visibility must be a positive number or math\.inf, got nan"),
    (dict(visibility="far"), r"visibility must be a positive number or math\.inf, got 'far'"),
    (dict(visibility=None), r"visibility must be a positive number"),
    (dict(N=1), r"N must be an integer >= 2 .*got 1"),
    (dict(N=0), r"N must be an integer >= 2"),
    (dict(N=2.5), r"N must be an integer >= 2 .*got 2\.5"),
    (dict(N=True), r"N must be an integer >= 2"),
    (dict(physics="box2d"), r"physics must be one of \('mpe', 'mpe2'\), got 'box2d'"),
    (dict(reward="dense"), r"reward must be one of \('paper', 'mpe2'\), got 'dense'"),
    (dict(local_ratio=-0.1), r"local_ratio must be in \[0, 1\], got -0\.1"),
    (dict(local_ratio=1.5), r"local_ratio must be in \[0, 1\], got 1\.5"),
    (dict(local_ratio=math.nan), r"local_ratio must be in \[0, 1\], got nan"),
    (dict(local_ratio="half"), r"local_ratio must be in \[0, 1\], got 'half'"),
    (dict(local_ratio=None), r"local_ratio must be in \[0, 1\], got None"),
    (dict(max_cycles=0), r"max_cycles must be a positive integer, got 0"),
]


@pytest.mark.parametrize("kwargs,message", BAD_ARGUMENTS, ids=[str(k) for k, _ in BAD_ARGUMENTS])
@pytest.mark.parametrize("make", ["parallel_env", "env", "BatchedCoopNav"])
def test_bad_arguments(make: str, kwargs: dict, message: str) -> None:
    factory = {"parallel_env": coopnav_v0.parallel_env, "env": coopnav_v0.env,
               "BatchedCoopNav": BatchedCoopNav}[make]
    with pytest.raises(ValueError, match=message):
        factory(**kwargs)


@pytest.mark.parametrize("num_envs", [0, -3, 2.0, True])
def test_bad_num_envs(num_envs) -> None:
    with pytest.raises(ValueError, match=r"num_envs must be a positive integer"):
        BatchedCoopNav(num_envs=num_envs)


def test_bad_render_mode() -> None:
    with pytest.raises(ValueError, match=r"render_mode must be None or one of \('human', 'rgb_array'\)"):
        coopnav_v0.parallel_env(render_mode="ansi")


@pytest.fixture
def env():
    e = coopnav_v0.parallel_env(visibility=1.6)
    e.reset(seed=0)
    return e


def good_actions(env) -> dict:
    return {a: np.full(5, 0.5, np.float32) for a in env.agents}


@pytest.mark.parametrize("shape", [(4,), (6,), (1, 5), (), (5, 1)])
def test_action_of_wrong_shape(env, shape) -> None:
    actions = good_actions(env)
    actions["agent_1"] = np.zeros(shape, np.float32)
    with pytest.raises(ValueError, match=r"actions\['agent_1'\] must have shape \(5,\) with values in \[0, 1\]"):
        env.step(actions)


def test_action_with_nan(env) -> None:
    actions = good_actions(env)
    actions["agent_2"] = np.array([0.1, np.nan, 0.0, 0.0, 0.0], np.float32)
    with pytest.raises(ValueError, match=r"actions\['agent_2'\] contains NaN; values must be in \[0, 1\]"):
        env.step(actions)


def test_action_not_numeric(env) -> None:
    actions = good_actions(env)
    actions["agent_0"] = ["up", "down", 0, 0, 0]
    with pytest.raises(ValueError, match=r"actions\['agent_0'\] must be 5 numbers in \[0, 1\]"):
        env.step(actions)


def test_missing_agent(env) -> None:
    actions = good_actions(env)
    del actions["agent_1"]
    with pytest.raises(ValueError, match=r"actions is missing an action for \['agent_1'\]"):
        env.step(actions)


def test_unknown_agent(env) -> None:
    actions = good_actions(env)
    actions["agent_7"] = np.zeros(5)
    with pytest.raises(ValueError, match=r"actions has keys that are not agents: \['agent_7'\]"):
        env.step(actions)


def test_step_after_the_episode_ended(env) -> None:
    while env.agents:
        env.step(good_actions(env))
    with pytest.raises(RuntimeError, match=r"call reset\(\)"):
        env.step({a: np.zeros(5) for a in env.possible_agents})


def test_batched_bad_actions() -> None:
    benv = BatchedCoopNav(num_envs=4, seed=0)
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        benv.step(np.zeros((4, 3, 5)))
    benv.reset()
    with pytest.raises(ValueError, match=r"actions must have shape \(4, 3, 5\) \(num_envs, N, 5\), got \(3, 5\)"):
        benv.step(np.zeros((3, 5)))
    bad = np.zeros((4, 3, 5))
    bad[2, 1, 3] = np.nan
    with pytest.raises(ValueError, match=r"actions contain NaN"):
        benv.step(bad)


def test_out_of_range_actions_are_clipped_silently(capsys) -> None:
    wild = coopnav_v0.parallel_env(physics="mpe2", reward="mpe2")
    tame = coopnav_v0.parallel_env(physics="mpe2", reward="mpe2")
    wild.reset(seed=3)
    tame.reset(seed=3)
    rng = np.random.default_rng(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        while wild.agents:
            raw = {a: rng.uniform(-3, 4, 5).astype(np.float32) for a in wild.agents}
            o1, r1, *_ = wild.step(raw)
            o2, r2, *_ = tame.step({a: np.clip(v, 0, 1) for a, v in raw.items()})
            for agent in o1:
                np.testing.assert_array_equal(o1[agent], o2[agent])
                assert r1[agent] == r2[agent]
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""


def test_batched_non_numeric_actions() -> None:
    benv = BatchedCoopNav(num_envs=2, seed=0)
    benv.reset()
    with pytest.raises(ValueError, match=r"actions must be numbers in \[0, 1\] of shape \(2, 3, 5\)"):
        benv.step(np.full((2, 3, 5), "up"))
