"""Limited visibility: strictly inside the radius is seen, at or beyond it is zeros; flags agree."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopnav_advisor.envs import BatchedCoopNav, coopnav_v0

R = 1.0
INSIDE = np.nextafter(R, 0.0)  # the largest distance below the radius
BEYOND = np.nextafter(R, 2.0)


def core_with(landmarks, others, visibility=R, flags=True):
    """A one-env N=3 core with agent 0 at the origin and the given entity positions."""
    core = BatchedCoopNav(num_envs=1, N=3, visibility=visibility, visibility_flags=flags, seed=0)
    core.reset()
    core.agent_pos[0] = [[0.0, 0.0], *others]
    core.landmark_pos[0] = landmarks
    core.agent_vel[0] = 0.0
    return core


def test_boundary_inside_at_beyond() -> None:
    # agent 0 at the origin; landmarks just inside, exactly at and just beyond the radius;
    # the other agents just inside (along -y) and exactly at (along -x) the radius.
    core = core_with(
        landmarks=[[INSIDE, 0.0], [0.0, R], [BEYOND, 0.0]],
        others=[[0.0, -INSIDE], [-R, 0.0]],
    )
    obs, teacher = core.observe()
    o = obs[0, 0]
    np.testing.assert_array_equal(o[4:6], np.float32([INSIDE, 0.0]))  # seen
    np.testing.assert_array_equal(o[6:8], [0.0, 0.0])  # exactly at: unseen
    np.testing.assert_array_equal(o[8:10], [0.0, 0.0])  # beyond: unseen
    np.testing.assert_array_equal(o[10:12], np.float32([0.0, -INSIDE]))  # other agent seen
    np.testing.assert_array_equal(o[12:14], [0.0, 0.0])  # other agent at the radius: unseen
    np.testing.assert_array_equal(o[14:], [1, 0, 0, 1, 0])  # flags: landmarks, then agents
    # the teacher sees everything
    np.testing.assert_allclose(teacher[0, 0][4:14], [INSIDE, 0, 0, R, BEYOND, 0, 0, -INSIDE, -R, 0])


def test_unseen_and_right_here_are_told_apart_by_flags() -> None:
    core = core_with(landmarks=[[0.0, 0.0], [5.0, 5.0], [0.3, 0.0]], others=[[3.0, 0], [0, 3.0]])
    obs, _ = core.observe()
    o = obs[0, 0]
    np.testing.assert_array_equal(o[4:6], [0, 0])  # landmark right here ...
    np.testing.assert_array_equal(o[6:8], [0, 0])  # ... and one unseen look alike
    np.testing.assert_array_equal(o[14:19], [1, 0, 1, 0, 0])  # the flags tell them apart


def test_without_flags_the_obs_is_the_masked_teacher_obs() -> None:
    core = BatchedCoopNav(num_envs=8, N=3, visibility=0.9, seed=3)
    obs, teacher = core.reset()
    assert obs.shape == teacher.shape == (8, 3, 14)
    rel = teacher[..., 4:].reshape(8, 3, 5, 2)
    visible = np.linalg.norm(rel.astype(np.float64), axis=-1) < 0.9
    assert 0 < visible.sum() < visible.size  # some seen, some not
    np.testing.assert_array_equal(obs[..., :4], teacher[..., :4])
    np.testing.assert_array_equal(obs[..., 4:].reshape(8, 3, 5, 2), np.where(visible[..., None], rel, 0))


def test_infinite_visibility_sees_everything() -> None:
    env = coopnav_v0.parallel_env(visibility=math.inf, visibility_flags=True)
    obs, infos = env.reset(seed=0)
    for agent in env.agents:
        np.testing.assert_array_equal(obs[agent][:14], infos[agent]["teacher_obs"])
        np.testing.assert_array_equal(obs[agent][14:], np.ones(5))


@settings(max_examples=40, deadline=None)
@given(
    visibility=st.floats(0.05, 3.0),
    positions=st.lists(st.floats(-2, 2), min_size=12, max_size=12),
)
def test_visibility_mask_property(visibility: float, positions: list[float]) -> None:
    """For any layout, an entity's block is its true offset iff its distance < visibility."""
    xy = np.array(positions).reshape(6, 2)
    core = BatchedCoopNav(num_envs=1, N=3, visibility=visibility, visibility_flags=True, seed=0)
    core.reset()
    core.agent_pos[0], core.landmark_pos[0] = xy[:3], xy[3:]
    obs, _ = core.observe()
    for i in range(3):
        entities = [*xy[3:], *(xy[k] for k in range(3) if k != i)]
        for e, pos in enumerate(entities):
            rel = pos - xy[i]
            seen = bool(np.sqrt(np.sum(rel**2)) < visibility)
            block = obs[0, i, 4 + 2 * e : 6 + 2 * e]
            assert obs[0, i, 14 + e] == float(seen)
            np.testing.assert_array_equal(block, rel.astype(np.float32) if seen else np.zeros(2))


@pytest.mark.parametrize("visibility", [0.8, 1.6])
def test_limited_visibility_through_the_parallel_env(visibility: float) -> None:
    env = coopnav_v0.parallel_env(visibility=visibility, visibility_flags=True)
    obs, infos = env.reset(seed=1)
    rng = np.random.default_rng(0)
    while True:
        for agent in env.possible_agents:
            teacher = infos[agent]["teacher_obs"].reshape(-1)
            rel = teacher[4:].reshape(5, 2).astype(np.float64)
            flags = obs[agent][14:]
            np.testing.assert_array_equal(flags, np.linalg.norm(rel, axis=1) < visibility)
            np.testing.assert_array_equal(obs[agent][4:14].reshape(5, 2), rel * flags[:, None])
        if not env.agents:
            break
        obs, _, _, _, infos = env.step({a: rng.uniform(0, 1, 5) for a in env.agents})
