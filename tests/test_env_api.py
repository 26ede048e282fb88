"""CoopNav through PettingZoo's own API harnesses, the registry, SuperSuit, and its infos."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from coopnav_advisor.envs import BatchedCoopNav, coopnav_v0

CONFIGS = [
    dict(),
    dict(visibility=1.6),
    dict(visibility=1.6, visibility_flags=True),
    dict(N=5, visibility=0.8, visibility_flags=True, physics="mpe2", reward="mpe2"),
    dict(N=5, visibility=math.inf, visibility_flags=True),
]
IDS = ["full", "vis1.6", "vis1.6-flags", "N5-vis0.8-flags-mpe2", "N5-full-flags"]


@pytest.fixture(autouse=True)
def _quiet_api_test_warnings():
    # api_test warns that an unbounded observation space is "probably too low/high": it is.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*observation space value is.*infinity.*")
        yield


@pytest.mark.parametrize("kwargs", CONFIGS, ids=IDS)
def test_parallel_api(kwargs: dict) -> None:
    parallel_api_test(coopnav_v0.parallel_env(**kwargs), num_cycles=60)


@pytest.mark.parametrize("kwargs", CONFIGS, ids=IDS)
def test_parallel_seed(kwargs: dict) -> None:
    parallel_seed_test(lambda: coopnav_v0.parallel_env(**kwargs))


@pytest.mark.parametrize("kwargs", CONFIGS, ids=IDS)
def test_aec_api(kwargs: dict) -> None:
    api_test(coopnav_v0.env(**kwargs), num_cycles=60)


@pytest.mark.parametrize("N,flags", [(3, False), (3, True), (5, False), (5, True)])
def test_spaces_and_infos(N: int, flags: bool) -> None:
    env = coopnav_v0.parallel_env(N=N, visibility=1.2, visibility_flags=flags)
    obs_dim = 4 * N + 2 + (2 * N - 1 if flags else 0)
    assert env.possible_agents == [f"agent_{i}" for i in range(N)]
    obs, infos = env.reset(seed=0)
    for agent in env.possible_agents:
        assert env.observation_space(agent).shape == (obs_dim,)
        assert env.action_space(agent).shape == (5,)
        assert obs[agent].shape == (obs_dim,) and obs[agent].dtype == np.float32
        teacher = infos[agent]["teacher_obs"]
        assert teacher.shape == (4 * N + 2,) and teacher.dtype == np.float32
        # the student's own velocity and position are never hidden
        np.testing.assert_array_equal(obs[agent][:4], teacher[:4])
        # reset's infos have step()'s keys and types, with zero statistics
        assert infos[agent] == {"teacher_obs": teacher, "collisions": 0, "landmark_distance": 0.0,
                                "covered": 0}
        assert isinstance(infos[agent]["landmark_distance"], float)
    reset_keys = {agent: set(info) for agent, info in infos.items()}
    assert env.state().shape == env.state_space.shape == (N * (4 * N + 2),)
    rng = np.random.default_rng(0)
    steps = 0
    while env.agents:
        actions = {a: rng.uniform(0, 1, 5).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(actions)
        steps += 1
        assert not any(term.values())
        assert all(trunc.values()) == (steps == 25)
        for agent in obs:
            info = infos[agent]
            assert set(info) == reset_keys[agent] == {"teacher_obs", "collisions", "landmark_distance", "covered"}
            assert isinstance(info["collisions"], int) and 0 <= info["collisions"] < N
            assert isinstance(info["covered"], int) and 0 <= info["covered"] <= N
            assert info["landmark_distance"] > 0
            assert isinstance(rew[agent], float)
        # the state is the concatenated full observations
        np.testing.assert_array_equal(
            env.state(), np.concatenate([infos[a]["teacher_obs"] for a in env.possible_agents])
        )
    assert steps == 25 and env.agents == []


def test_parallel_env_is_a_view_of_the_core() -> None:
    """The PettingZoo env and a one-env core with the same seed give the same episode."""
    kwargs = dict(visibility=1.6, visibility_flags=True, physics="mpe", reward="paper")
    env = coopnav_v0.parallel_env(**kwargs)
    core = BatchedCoopNav(num_envs=1, **kwargs)
    obs, infos = env.reset(seed=42)
    c_obs, c_teacher = core.reset(seed=42)
    rng = np.random.default_rng(1)
    while True:
        for i, agent in enumerate(env.possible_agents):
            np.testing.assert_array_equal(obs[agent], c_obs[0, i])
            np.testing.assert_array_equal(infos[agent]["teacher_obs"], c_teacher[0, i])
        if not env.agents:
            break
        act = rng.uniform(0, 1, (1, 3, 5))
        obs, rew, _, _, infos = env.step({a: act[0, i] for i, a in enumerate(env.agents)})
        c_obs, c_teacher, c_rew, _, _ = core.step(act)
        assert [rew[a] for a in env.possible_agents] == pytest.approx(list(c_rew[0]))


def test_paper_reward_is_shared_and_counts_self_collisions() -> None:
    env = coopnav_v0.parallel_env(reward="paper")
    env.reset(seed=0)
    core = env.core
    core.agent_pos[0] = [[0.0, 0.0], [0.28, 0.0], [1.0, 1.0]]  # agents 0 and 1 touch ...
    core.landmark_pos[0] = [[0.0, 0.0], [1.0, 1.0], [-1.0, 0.0]]
    push = {a: np.zeros(5, np.float32) for a in env.agents}
    push["agent_0"][2] = push["agent_1"][1] = 1.0  # ... and push into each other
    _, rew, _, _, infos = env.step(push)
    p, lm = core.agent_pos[0], core.landmark_pos[0]
    assert np.linalg.norm(p[0] - p[1]) < 0.3
    distance = sum(min(np.linalg.norm(a - l) for a in p) for l in lm)
    expected = 3 * -distance - (3 + 2)  # three self-collisions plus the pair counted twice
    assert len(set(rew.values())) == 1
    assert rew["agent_0"] == pytest.approx(expected)
    assert [infos[a]["collisions"] for a in env.possible_agents] == [1, 1, 0]


def test_registry_make() -> None:
    import pettingzoo  # the test extra pins a PettingZoo with a registry (>= 1.25)

    import coopnav_advisor.envs  # noqa: F401  (registers on import)

    par = pettingzoo.make("parallel", "coopnav_advisor/CoopNav-v0", visibility=1.6, N=4)
    assert par.possible_agents == [f"agent_{i}" for i in range(4)]
    assert par.config.visibility == 1.6
    obs, _ = par.reset(seed=0)
    assert obs["agent_0"].shape == (18,)
    aec = pettingzoo.make("aec", "coopnav_advisor/CoopNav-v0", visibility=1.6)
    aec.reset(seed=0)
    assert aec.agent_selection == "agent_0"


def test_supersuit_vec_env_road() -> None:
    """PettingZoo -> SuperSuit markov vector env -> concatenated gymnasium vector env."""
    import supersuit as ss
    env = coopnav_v0.parallel_env(visibility=1.6)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    vec = ss.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="gymnasium")
    obs, infos = vec.reset(seed=0)
    assert obs.shape == (6, 14)  # 2 copies x 3 agents
    assert vec.action_space.shape == (5,)
    rng = np.random.default_rng(0)
    for t in range(1, 31):
        obs, rew, term, trunc, infos = vec.step(rng.uniform(0, 1, (6, 5)).astype(np.float32))
        assert obs.shape == (6, 14) and rew.shape == (6,)
        assert not term.any()
        assert trunc.all() == (t == 25) and trunc.any() == (t == 25)  # auto-reset after 25
        assert len(infos) == 6 and "teacher_obs" in infos[0]
    vec.close()


def test_torchrl_pettingzoo_wrapper() -> None:
    """TorchRL's PettingZooWrapper (what BenchMARL builds on) takes the env: specs check, rollout runs.

    The wrapper sizes its info spec from reset(): this is what needs reset's infos to hold the
    same keys as step's.
    """
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
        env = PettingZooWrapper(env=coopnav_v0.parallel_env(visibility=1.6), use_mask=False)
    check_env_specs(env)
    rollout = env.rollout(30, break_when_any_done=False)  # past one episode: auto-reset works
    assert rollout.batch_size == (30,)
    group = env.group_map
    assert list(group) == ["agent"] and group["agent"] == ["agent_0", "agent_1", "agent_2"]
    observation = rollout.get(("agent", "observation"))
    assert observation.shape == (30, 3, 14)
    info = rollout.get(("next", "agent", "info"))
    assert set(info.keys()) == {"teacher_obs", "collisions", "landmark_distance", "covered"}
    assert info.get("teacher_obs").shape == (30, 3, 14)
    reward = rollout.get(("next", "agent", "reward"))
    assert reward.shape == (30, 3, 1) and (reward < 0).all()  # the paper's reward: always < 0
    truncated = rollout.get(("next", "truncated")).reshape(-1)
    assert truncated.nonzero().reshape(-1).tolist() == [24]
