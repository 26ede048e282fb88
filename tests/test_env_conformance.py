"""CoopNav is exactly right: mpe2 conformance, the original MPE order, and batched == single.

- ``physics="mpe2", reward="mpe2"``, full visibility: step for step equal to mpe2's
  ``simple_spread_v4`` (and ``simple_spread_v3`` where an older mpe2 provides it): our 14 numbers
  against the first 14 of its 18.
- the same at visibility 0.8 and 1.6 against mpe2's radius-limited observations
  (``radius=r, knn_mode="masked"``). mpe2's radius is inclusive (``<=``), ours strict (``<``, the
  paper's rule), so the test checks that no entity lies within 1e-6 of the radius.
- ``physics="mpe"``: equal to an independent per-agent implementation of the original MPE
  (velocity first, then position; shared "paper" reward counting self-collisions), written here.
- ``BatchedCoopNav`` with B environments: environment by environment what single ones give.

mpe2 is a test dependency: if it is missing this module fails to import, which fails the suite.
"""

from __future__ import annotations

import importlib
import importlib.util
import math

import numpy as np
import pytest

from coopnav_advisor.envs import BatchedCoopNav, coopnav_v0

# mpe2 1.2 ships simple_spread_v4 only, older mpe2 simple_spread_v3 only; test whichever exists.
# find_spec raises ModuleNotFoundError when mpe2 itself is missing: the suite fails, never skips.
SPREAD_VERSIONS = [v for v in ("simple_spread_v4", "simple_spread_v3")
                   if importlib.util.find_spec(f"mpe2.{v}") is not None]
assert SPREAD_VERSIONS, "mpe2 provides neither simple_spread_v4 nor simple_spread_v3"

TOL = 1e-5
BOUNDARY_MARGIN = 1e-6  # entities closer than this to the radius would make the two rules differ


def spread_module(version: str):
    return importlib.import_module(f"mpe2.{version}")


def radius_spread_module():
    """mpe2's simple_spread_v4, which has radius-limited observations (mpe2 >= 1.2)."""
    try:
        from mpe2 import simple_spread_v4
    except ImportError as err:
        raise AssertionError(
            "radius-limited observations need mpe2 >= 1.2 (simple_spread_v4); the test extra pins it"
        ) from err
    return simple_spread_v4


def chasing_actions(obs: np.ndarray, rng: np.random.Generator, noise: float = 0.2) -> np.ndarray:
    """Steer every agent towards the agents' centroid (so they collide), plus uniform noise.

    ``obs`` is the (N, 4N+2) full observation; only positions (columns 2:4) are used.
    """
    pos = obs[:, 2:4].astype(np.float64)
    direction = pos.mean(axis=0) - pos
    actions = np.zeros((len(obs), 5))
    actions[:, 1] = np.maximum(-direction[:, 0], 0)
    actions[:, 2] = np.maximum(direction[:, 0], 0)
    actions[:, 3] = np.maximum(-direction[:, 1], 0)
    actions[:, 4] = np.maximum(direction[:, 1], 0)
    actions = actions / np.maximum(actions.max(axis=1, keepdims=True), 1e-9)
    actions = (1 - noise) * actions + noise * rng.uniform(0, 1, actions.shape)
    return actions.astype(np.float32)


def episode_actions(kind: str, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """float32 actions, as policies and ``action_space.sample()`` give them.

    float32 matters: mpe2 subtracts the action entries in float32, and the contact force
    (softplus with margin 1e-3) is stiff enough to amplify a one-ulp difference there to 1e-4
    over an episode full of collisions; the core takes the difference in the actions' dtype.
    """
    if kind == "random":
        return rng.uniform(0, 1, (len(obs), 5)).astype(np.float32)
    return chasing_actions(obs, rng)


def entity_distances(teacher_obs: np.ndarray) -> np.ndarray:
    """(N, 2N-1) distances from each agent to every landmark and other agent (full observation)."""
    relative = teacher_obs[:, 4:].astype(np.float64).reshape(len(teacher_obs), -1, 2)
    return np.sqrt((relative**2).sum(axis=-1))


def compare_episodes(ours, ref, seeds, visibility: float = math.inf) -> dict[str, int]:
    """Run both envs on the same seeds and actions; assert equal observations, rewards and ends.

    Returns counts over all steps (steps, collision steps, visible and hidden entities) so that
    callers can check that the episodes exercised what they test.
    """
    obs_len = ours.observation_space("agent_0").shape[0]
    counts = {"steps": 0, "collision_steps": 0, "visible": 0, "hidden": 0}

    def check_observations(o_ours, o_ref, info_ours):
        for agent in ours.possible_agents:
            np.testing.assert_allclose(o_ours[agent], o_ref[agent][:obs_len], atol=TOL)
            np.testing.assert_allclose(o_ref[agent][obs_len:], 0.0)  # mpe2's comm slots
        if math.isfinite(visibility):
            dist = entity_distances(np.stack([info_ours[a]["teacher_obs"] for a in ours.possible_agents]))
            assert np.abs(dist - visibility).min() > BOUNDARY_MARGIN, "an entity sits on the radius"
            counts["visible"] += int((dist < visibility).sum())
            counts["hidden"] += int((dist >= visibility).sum())

    for seed in seeds:
        rng = np.random.default_rng(1000 + seed)
        kind = "random" if seed % 2 == 0 else "chasing"
        # Every fourth episode continues the generator without a seed, as mpe2 does.
        reset_seed = seed if seed % 4 != 3 else None
        o_ours, info_ours = ours.reset(seed=reset_seed)
        o_ref, _ = ref.reset(seed=reset_seed)
        check_observations(o_ours, o_ref, info_ours)
        while ours.agents:
            stacked = np.stack([info_ours[a]["teacher_obs"] for a in ours.agents])
            act = episode_actions(kind, stacked, rng)
            actions = {a: act[i] for i, a in enumerate(ours.agents)}
            o_ours, r_ours, term_ours, trunc_ours, info_ours = ours.step(actions)
            o_ref, r_ref, term_ref, trunc_ref, _ = ref.step({a: v.copy() for a, v in actions.items()})
            counts["steps"] += 1
            assert set(o_ours) == set(o_ref)
            check_observations(o_ours, o_ref, info_ours)
            for agent in o_ours:
                assert r_ours[agent] == pytest.approx(r_ref[agent], abs=TOL)
                assert term_ours[agent] == term_ref[agent]
                assert trunc_ours[agent] == trunc_ref[agent]
            counts["collision_steps"] += any(info_ours[a]["collisions"] > 0 for a in info_ours)
        assert ours.agents == [] and ref.agents == []
    assert counts["steps"] == 25 * len(seeds)
    assert counts["collision_steps"] > 0, "the episodes must include collisions"
    return counts


# ---------------------------------------------------------------------------------- mpe2
@pytest.mark.parametrize("version", SPREAD_VERSIONS)
@pytest.mark.parametrize("N", [3, 4])
@pytest.mark.parametrize("local_ratio", [0.5, 0.0, 1.0])
def test_matches_mpe2_simple_spread(version: str, N: int, local_ratio: float) -> None:
    """Same seed, same actions: same observations and rewards as mpe2, whole episodes."""
    ours = coopnav_v0.parallel_env(N=N, physics="mpe2", reward="mpe2", local_ratio=local_ratio)
    ref = spread_module(version).parallel_env(N=N, local_ratio=local_ratio, continuous_actions=True)
    assert ours.observation_space("agent_0").shape[0] == 4 * N + 2
    seeds = range(20) if (N, local_ratio) == (3, 0.5) else range(4)
    compare_episodes(ours, ref, seeds)


@pytest.mark.parametrize("visibility", [0.8, 1.6])
@pytest.mark.parametrize("N", [3, 4])
def test_matches_mpe2_radius_limited_observations(visibility: float, N: int) -> None:
    """At a finite visibility: mpe2's ``radius`` with ``knn_mode="masked"``, away from the radius."""
    ours = coopnav_v0.parallel_env(N=N, visibility=visibility, physics="mpe2", reward="mpe2")
    ref = radius_spread_module().parallel_env(N=N, continuous_actions=True, radius=visibility,
                                              knn_mode="masked")
    counts = compare_episodes(ours, ref, range(12), visibility)
    # both visible and hidden entities occur, so the masks are really compared
    assert counts["visible"] > 100 and counts["hidden"] > 100, counts


def test_radius_rules_differ_only_at_the_boundary() -> None:
    """An entity at exactly the radius: mpe2 shows it (``<=``), this env hides it (``<``)."""
    radius = 0.5
    ours = coopnav_v0.parallel_env(visibility=radius, physics="mpe2", reward="mpe2")
    ref = radius_spread_module().parallel_env(continuous_actions=True, radius=radius, knn_mode="masked")
    ours.reset(seed=0)
    ref.reset(seed=0)
    # agent 0 at the origin, landmark 0 exactly 0.5 away along x (exact in binary), the rest far
    layout = {"agents": [(0.0, 0.0), (5.0, 5.0), (-5.0, 5.0)],
              "landmarks": [(0.5, 0.0), (5.0, -5.0), (-5.0, -5.0)]}
    world = ref.unwrapped.world
    for i, pos in enumerate(layout["agents"]):
        ours.core.agent_pos[0, i] = pos
        world.agents[i].state.p_pos = np.array(pos)
    for i, pos in enumerate(layout["landmarks"]):
        ours.core.landmark_pos[0, i] = pos
        world.landmarks[i].state.p_pos = np.array(pos)
    o_ours, _ = ours.core.observe()
    o_ref = ref.unwrapped.scenario.observation(world.agents[0], world)
    np.testing.assert_array_equal(o_ref[4:6], [0.5, 0.0])  # mpe2: visible at exactly the radius
    np.testing.assert_array_equal(o_ours[0, 0, 4:6], [0.0, 0.0])  # ours: unseen


@pytest.mark.parametrize("version", SPREAD_VERSIONS)
def test_state_matches_mpe2_layout(version: str) -> None:
    """state() is every agent's full observation concatenated, as mpe2's (without comm)."""
    ours = coopnav_v0.parallel_env(physics="mpe2", reward="mpe2")
    ref = spread_module(version).parallel_env(continuous_actions=True)
    ours.reset(seed=7)
    ref.reset(seed=7)
    s_ours, s_ref = ours.state(), ref.state()
    assert s_ours.shape == ours.state_space.shape == (42,)
    assert s_ours.dtype == np.float32
    np.testing.assert_allclose(s_ours.reshape(3, 14), s_ref.reshape(3, 18)[:, :14], atol=TOL)


# ---------------------------------------------------------------------------------- original MPE
class ReferenceMPE:
    """Plain per-agent numpy re-implementation of the original MPE simple_spread (the paper's).

    Written independently of the core: Python loops over agents and pairs, velocity update then
    position update, shared reward = sum over agents of (-distances - collisions incl. self).
    """

    def __init__(self, agent_pos, landmark_pos, visibility=math.inf):
        self.p = [np.array(x, dtype=np.float64) for x in agent_pos]
        self.v = [np.zeros(2) for _ in agent_pos]
        self.landmarks = [np.array(x, dtype=np.float64) for x in landmark_pos]
        self.visibility = visibility

    def step(self, actions):
        n = len(self.p)
        forces = [5.0 * np.array([a[2] - a[1], a[4] - a[3]], dtype=np.float64) for a in actions]
        for i in range(n):
            for j in range(i + 1, n):
                delta = self.p[i] - self.p[j]
                dist = np.sqrt(np.sum(np.square(delta)))
                k = 1e-3
                penetration = np.logaddexp(0, -(dist - 0.3) / k) * k
                f = 100.0 * delta / dist * penetration
                forces[i] = forces[i] + f
                forces[j] = forces[j] - f
        for i in range(n):
            self.v[i] = self.v[i] * 0.75 + forces[i] / 1.0 * 0.1
            self.p[i] = self.p[i] + self.v[i] * 0.1

    def reward(self):
        total = 0.0
        for agent in self.p:
            rew = 0.0
            for lm in self.landmarks:
                rew -= min(np.sqrt(np.sum(np.square(a - lm))) for a in self.p)
            for other in self.p:
                if np.sqrt(np.sum(np.square(other - agent))) < 0.3:
                    rew -= 1
            total += rew
        return total

    def observation(self, i, visibility=None):
        visibility = self.visibility if visibility is None else visibility
        me = self.p[i]

        def seen(rel):
            return rel if np.sqrt(np.sum(np.square(rel))) < visibility else np.zeros(2)

        parts = [self.v[i], me]
        parts += [seen(lm - me) for lm in self.landmarks]
        parts += [seen(self.p[k] - me) for k in range(len(self.p)) if k != i]
        return np.concatenate(parts)


@pytest.mark.parametrize("visibility", [math.inf, 1.6, 0.8])
def test_mpe_physics_matches_original_order(visibility: float) -> None:
    ours = coopnav_v0.parallel_env(visibility=visibility, physics="mpe", reward="paper")
    collision_steps = 0
    for seed in range(6):
        rng = np.random.default_rng(seed)
        obs, infos = ours.reset(seed=seed)
        agents = ours.possible_agents
        core = ours.core
        ref = ReferenceMPE(core.agent_pos[0], core.landmark_pos[0], visibility)
        kind = "random" if seed % 2 == 0 else "chasing"
        while ours.agents:
            full = np.stack([infos[a]["teacher_obs"] for a in agents])
            act = episode_actions(kind, full, rng)
            obs, rew, _, _, infos = ours.step({a: act[i] for i, a in enumerate(agents)})
            ref.step(act)  # float32, subtracted in float32 as the original code would
            expected_reward = ref.reward()
            for i, agent in enumerate(agents):
                np.testing.assert_allclose(obs[agent], ref.observation(i), atol=TOL)
                np.testing.assert_allclose(
                    infos[agent]["teacher_obs"], ref.observation(i, math.inf), atol=TOL
                )
                assert rew[agent] == pytest.approx(expected_reward, abs=1e-4)
            collision_steps += infos[agents[0]]["collisions"] > 0
    assert collision_steps > 0, "the episodes must include collisions"


def test_physics_orders_differ() -> None:
    """The two orders are genuinely different dynamics for the same actions."""
    a = BatchedCoopNav(physics="mpe", seed=3)
    b = BatchedCoopNav(physics="mpe2", seed=3)
    a.reset()
    b.reset()
    np.testing.assert_array_equal(a.agent_pos, b.agent_pos)
    act = np.full((1, 3, 5), 0.0)
    act[..., 2] = 1.0
    a.step(act)
    b.step(act)
    assert not np.allclose(a.agent_pos, b.agent_pos)
    np.testing.assert_allclose(a.agent_pos - b.agent_pos, 5.0 * 0.1 * 0.1 * np.array([[[1, 0]] * 3]))


def test_info_statistics_match_definitions() -> None:
    benv = BatchedCoopNav(num_envs=4, N=3, seed=5)
    benv.reset()
    rng = np.random.default_rng(0)
    for _ in range(10):
        _, _, _, _, info = benv.step(rng.uniform(0, 1, (4, 3, 5)))
        for b in range(4):
            p, lm = benv.agent_pos[b], benv.landmark_pos[b]
            nearest = [min(np.linalg.norm(a - l) for a in p) for l in lm]
            assert info["landmark_distance"][b] == pytest.approx(sum(nearest))
            assert info["covered"][b] == sum(d < 0.1 for d in nearest)
            for i in range(3):
                hits = sum(np.linalg.norm(p[i] - p[k]) < 0.3 for k in range(3) if k != i)
                assert info["collisions"][b, i] == hits


# ---------------------------------------------------------------------------------- batched
def test_batch_initial_states_are_successive_single_resets() -> None:
    """One generator, env by env: env b of a batch starts where a single env's (b+1)-th reset does."""
    B = 5
    batch = BatchedCoopNav(num_envs=B, visibility=1.6, seed=11)
    batch.reset(seed=11)
    single = BatchedCoopNav(num_envs=1, visibility=1.6)
    for b in range(B):
        single.reset(seed=11 if b == 0 else None)
        np.testing.assert_array_equal(single.agent_pos[0], batch.agent_pos[b])
        np.testing.assert_array_equal(single.landmark_pos[0], batch.landmark_pos[b])


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(physics="mpe", reward="paper", visibility=1.6, visibility_flags=True),
        dict(physics="mpe2", reward="mpe2", visibility=math.inf, local_ratio=0.3),
        dict(N=5, physics="mpe", reward="mpe2", visibility=0.8),
    ],
)
def test_batched_equals_single_envs(kwargs: dict) -> None:
    """Stepping is per-environment independent and identical to a single environment.

    A batch of B is compared with B one-env cores whose state is copied from the batch, each
    stepped with that environment's own actions for a whole episode.
    """
    B = 6
    batch = BatchedCoopNav(num_envs=B, seed=0, **kwargs)
    n = batch.N
    rng = np.random.default_rng(0)
    obs, teacher = batch.reset()
    singles = []
    for b in range(B):
        s = BatchedCoopNav(num_envs=1, **kwargs)
        s.reset(seed=b)
        s.agent_pos[0] = batch.agent_pos[b]
        s.landmark_pos[0] = batch.landmark_pos[b]
        s.agent_vel[0] = batch.agent_vel[b]
        singles.append(s)
        o, t = s.observe()
        np.testing.assert_array_equal(o[0], obs[b])
        np.testing.assert_array_equal(t[0], teacher[b])
    done = np.zeros(B, dtype=bool)
    while not done.any():
        # every environment gets different actions; env 2 drives its agents into each other
        actions = rng.uniform(0, 1, (B, n, 5))
        actions[2] = chasing_actions(teacher[2], rng)
        obs, teacher, rewards, done, info = batch.step(actions)
        assert done.all() == done.any()
        for b, s in enumerate(singles):
            o, t, r, d, i = s.step(actions[b : b + 1])
            np.testing.assert_allclose(o[0], obs[b], atol=1e-6)
            np.testing.assert_allclose(t[0], teacher[b], atol=1e-6)
            np.testing.assert_allclose(r[0], rewards[b], atol=1e-9)
            assert d[0] == done[b]
            for key in info:
                np.testing.assert_allclose(i[key][0], info[key][b])
    assert batch.t == 25
    np.testing.assert_allclose(batch.state(), np.concatenate([s.state() for s in singles]), atol=1e-6)
