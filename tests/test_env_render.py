"""Rendering: an RGB frame with agents, landmarks and visibility circles; GIFs; coopnav-render."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from coopnav_advisor.envs import coopnav_v0
from coopnav_advisor.envs import rendering


def test_render_returns_rgb_array() -> None:
    env = coopnav_v0.parallel_env(visibility=1.6, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    assert frame.std() > 0  # something was drawn
    env.step({a: np.full(5, 0.2) for a in env.agents})
    assert not np.array_equal(env.render(), frame)  # the picture follows the state
    env.close()


def test_visibility_circles_are_drawn() -> None:
    limited = coopnav_v0.parallel_env(visibility=1.6, render_mode="rgb_array")
    full = coopnav_v0.parallel_env(visibility=math.inf, render_mode="rgb_array")
    limited.reset(seed=0)
    full.reset(seed=0)
    assert not np.array_equal(limited.render(), full.render())


def test_render_without_mode_warns_and_returns_none() -> None:
    env = coopnav_v0.parallel_env()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_rendering_leaves_the_matplotlib_backend_alone() -> None:
    import matplotlib

    before = matplotlib.rcParams["backend"]
    env = coopnav_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    assert matplotlib.rcParams["backend"] == before


def test_human_mode_without_display_is_a_clear_error(monkeypatch) -> None:
    import matplotlib.pyplot as plt

    monkeypatch.setattr(plt, "get_backend", lambda: "agg")  # no display, whatever this machine has
    with pytest.raises(RuntimeError, match="render_mode='human' needs a display"):
        coopnav_v0.parallel_env(render_mode="human")


def test_record_episode_writes_a_gif(tmp_path) -> None:
    path, episode_return = rendering.record_episode(None, tmp_path / "ep.gif", visibility=1.2, seed=3)
    assert path.exists()
    with Image.open(path) as gif:
        assert gif.n_frames == 26  # the start and 25 steps
        assert gif.size == (400, 400)
    assert episode_return < 0


def test_save_animation_rejects_bad_paths(tmp_path) -> None:
    frame = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(ValueError, match=r"path must end in \.gif or \.mp4"):
        rendering.save_animation([frame], tmp_path / "ep.avi")
    with pytest.raises(ValueError, match="frames is empty"):
        rendering.save_animation([], tmp_path / "ep.gif")


def test_coopnav_render_cli(tmp_path, capsys) -> None:
    out = tmp_path / "episode.gif"
    argv = ["--visibility", "1.6", "--out", str(out), "--seed", "1", "--max-cycles", "8"]
    assert rendering.main(argv) == 0
    assert out.exists()
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and "episode return" in printed
    # the same seed gives the same episode and return as record_episode
    _, expected = rendering.record_episode(
        None, tmp_path / "again.gif", visibility=1.6, seed=1, max_cycles=8
    )
    assert f"{expected:.2f}" in printed


def test_coopnav_render_cli_full_visibility(tmp_path, capsys) -> None:
    out = tmp_path / "full.gif"
    rendering.main(["--visibility", "inf", "--out", str(out), "--physics", "mpe2", "--max-cycles", "5"])
    with Image.open(out) as gif:
        assert gif.n_frames == 6


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--visibility", "-1"], "must be a positive number or inf"),
        (["--visibility", "nan"], "must be a positive number or inf"),
        (["--visibility", "wide"], "must be a positive number or inf"),
        (["--physics", "box2d"], "invalid choice"),
        (["--out", "episode.avi"], r"--out must end in .gif or .mp4"),
        (["--N", "1"], "N must be an integer >= 2"),
    ],
)
def test_coopnav_render_cli_bad_input(argv, message, capsys, tmp_path) -> None:
    if "--out" not in argv:
        argv = argv + ["--out", str(tmp_path / "x.gif")]
    with pytest.raises(SystemExit) as exit_info:
        rendering.main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_aec_env_renders_and_has_state() -> None:
    aec = coopnav_v0.env(visibility=1.6, render_mode="rgb_array")
    aec.reset(seed=0)
    assert aec.render().shape == (400, 400, 3)
    assert aec.state().shape == (42,)
