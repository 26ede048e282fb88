"""Expert demonstrations of the grid tasks: generation, the file format and its checks, the CLI,
and how a run finds (or makes) its dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest

from coopnav_advisor.grid import demos, make_batched
from coopnav_advisor.grid.demos import DemoFormatError
from coopnav_advisor.ppo import TrainConfig, train
from coopnav_advisor.ppo import demos as ppo_demos

LIGHTHOUSE = {"world_radius": 4, "view_radius": 1, "expert_view_radius": 1, "max_steps": 1000}
WC_CORRUPT = {"max_steps": 200, "corruption": "sticky", "lights_out": "zeros", "repeat_failed_for": 0,
              "seed_split": "train"}


def test_poisoned_doors_demos_are_the_released_codes_one_step_trajectories():
    d = demos.generate("poisoned_doors", 3000, seed=0, max_steps=100)
    assert len(d) == 3000 and d.card["episodes"] == 3000 and d.starts.all()
    assert (d.obs == 0).all()  # the initial observation, "choosing"
    counts = np.bincount(d.actions, minlength=7)
    assert counts[:4].sum() == 0 and all(900 < c < 1100 for c in counts[4:])  # the good door, 1..3 uniformly
    assert d.card["mean_return"] == 2.0  # the expert always opens the good door


@pytest.mark.parametrize("task, kwargs", [("wc_corrupt", WC_CORRUPT), ("lighthouse", LIGHTHOUSE)])
def test_demos_are_the_experts_actions_on_the_students_observations(task, kwargs):
    """Replaying a one-env dataset in a fresh env of the same seed meets, at every step, the same
    observation and the expert's action (the corrupt expert's random draws included)."""
    d = demos.generate(task, 400, seed=3, num_envs=1, **kwargs)
    env = make_batched(task, 1, seed=3, **kwargs)
    obs = env.reset()
    for t in range(len(d)):
        np.testing.assert_array_equal(d.obs[t], obs[0])
        action = env.expert_actions()
        assert d.actions[t] == action[0]
        obs, _, term, trunc, _ = env.step(action)
        done = term | trunc
        assert (t + 1 == len(d)) or d.starts[t + 1] == done[0]
        obs = env.reset_done(done)


def test_a_dataset_holds_whole_trajectories_up_to_the_budget():
    d = demos.generate("lighthouse", 500, seed=0, **LIGHTHOUSE)
    bounds = d.episode_bounds()
    assert len(d) >= 500 and bounds[-2, 1] < 500  # the last trajectory crosses the budget, kept whole
    r = d.restricted(200)
    assert len(r) >= 200 and r.episode_bounds()[-1, 0] < 200 and r.card["steps"] == len(r)
    assert len(d.restricted(10**6)) == len(d)
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        demos.generate("lighthouse", 0, **LIGHTHOUSE)


def test_round_trip_and_determinism(tmp_path):
    a = demos.save(demos.generate("wc_corrupt", 300, seed=1, **WC_CORRUPT), tmp_path / "a.npz")
    b = demos.save(demos.generate("wc_corrupt", 300, seed=1, **WC_CORRUPT), tmp_path / "b.npz")
    c = demos.save(demos.generate("wc_corrupt", 300, seed=2, **WC_CORRUPT), tmp_path / "c.npz")
    assert a.read_bytes() == b.read_bytes()  # same seed, same file
    assert a.with_suffix(".json").read_text() == b.with_suffix(".json").read_text()
    assert a.read_bytes() != c.read_bytes()
    loaded = demos.load(a, task="wc_corrupt", env_kwargs=WC_CORRUPT, min_steps=300)
    original = demos.generate("wc_corrupt", 300, seed=1, **WC_CORRUPT)
    for name in ("obs", "actions", "starts"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(original, name))
    assert loaded.obs.dtype == np.uint8 and loaded.obs.shape[1:] == (7, 7, 3)
    card = json.loads(a.with_suffix(".json").read_text())
    assert (card["format"], card["format_version"], card["task"], card["seed"]) == (demos.FORMAT, 1, "wc_corrupt", 1)
    assert card["steps"] == len(loaded) and card["episodes"] == int(loaded.starts.sum())


def _rewrite(path, good: demos.Demos, **arrays):
    """Save ``good`` with some arrays replaced, its card re-signed: only the array checks can fail."""
    card = {k: v for k, v in good.card.items() if k != "sha256"}
    demos.save(demos.Demos(**{"obs": good.obs, "actions": good.actions, "starts": good.starts, **arrays}, card=card),
               path)


def test_format_errors_say_what_is_wrong(tmp_path):
    path = demos.save(demos.generate("poisoned_doors", 50, max_steps=100), tmp_path / "d.npz")
    card_path = path.with_suffix(".json")
    good_card, good_bytes = card_path.read_text(), path.read_bytes()

    with pytest.raises(FileNotFoundError, match="does not exist"):
        demos.load(tmp_path / "missing.npz")
    with pytest.raises(DemoFormatError, match="task 'poisoned_doors', not 'lighthouse'"):
        demos.load(path, task="lighthouse")
    with pytest.raises(DemoFormatError, match="task arguments"):
        demos.load(path, env_kwargs={"max_steps": 50})
    with pytest.raises(DemoFormatError, match="hold 50 steps, fewer than the 60 needed"):
        demos.load(path, min_steps=60)
    with pytest.raises(ValueError, match="end in .npz"):
        demos.save(demos.load(path), tmp_path / "d.pkl")

    path.write_bytes(good_bytes[:-10])
    with pytest.raises(DemoFormatError, match="does not match the sha256"):
        demos.load(path)
    path.write_bytes(good_bytes)
    card_path.write_text(good_card.replace('"format_version": 1', '"format_version": 7'))
    with pytest.raises(DemoFormatError, match="format_version 7"):
        demos.load(path)
    card_path.write_text("{not json")
    with pytest.raises(DemoFormatError, match="not valid JSON"):
        demos.load(path)
    card_path.unlink()
    with pytest.raises(DemoFormatError, match="has no card"):
        demos.load(path)

    card_path.write_text(good_card)
    good = demos.load(path)
    _rewrite(path, good, actions=np.full(50, 9, dtype=np.int64))
    with pytest.raises(DemoFormatError, match="actions must be in 0..6"):
        demos.load(path)
    _rewrite(path, good, starts=np.zeros(50, dtype=bool))
    with pytest.raises(DemoFormatError, match="first step must start a trajectory"):
        demos.load(path)
    _rewrite(path, good, obs=good.obs[:40])
    with pytest.raises(DemoFormatError, match="obs must be"):
        demos.load(path)
    _rewrite(path, good)
    assert len(demos.load(path)) == 50


def test_cli_writes_the_file_a_run_looks_for(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    ppo_demos.main(["--task", "poisoned_doors", "--steps", "400"])
    card = json.loads(capsys.readouterr().out)
    cfg = TrainConfig(task="poisoned_doors", method="bc_demo", total_steps=400, out_dir=str(tmp_path)).resolved()
    name = demos.default_name("poisoned_doors", 400, ppo_demos.DEMO_SEED, ppo_demos.demo_env_kwargs(cfg))
    assert card["path"] == f"demos/{name}" and card["steps"] == 400
    monkeypatch.setattr(demos, "generate", lambda *a, **k: pytest.fail("the run regenerated the CLI's dataset"))
    loaded, path = ppo_demos.run_demos(cfg)
    assert path == tmp_path / "demos" / name and len(loaded) == 400
    with pytest.raises(SystemExit):
        ppo_demos.main(["--task", "poisoned_doors", "--steps", "0"])
    assert "--steps must be a positive integer" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        ppo_demos.main(["--task", "lighthouse", "--steps", "5", "--view-radius", "0"])
    assert "view_radius must be a positive integer" in capsys.readouterr().err


def test_a_run_generates_its_demos_once_and_checks_a_given_file(tmp_path, monkeypatch):
    base = dict(task="poisoned_doors", method="bc_demo", total_steps=400, num_envs=4, rollout_steps=25,
                eval_every=0, eval_episodes=4, out_dir=str(tmp_path), progress=False)
    summary = train(TrainConfig(**base, name="first"))
    made = sorted((tmp_path / "demos").glob("*.npz"))
    assert len(made) == 1 and summary["demos"] == str(made[0]) and summary["demo_steps"] == 400
    stamp = made[0].stat().st_mtime_ns
    train(TrainConfig(**base, name="second", seed=1))  # the same task and budget: the same file, reused
    assert made[0].stat().st_mtime_ns == stamp
    # a larger dataset serves a smaller budget (restricted, as the released code), a smaller one does not
    big = demos.save(demos.generate("poisoned_doors", 1000, max_steps=100), tmp_path / "big.npz")
    assert train(TrainConfig(**base, name="third", demos=str(big)))["demo_steps"] == 400
    with pytest.raises(DemoFormatError, match="fewer than the 2000 needed"):
        train(TrainConfig(**{**base, "total_steps": 2000}, name="fourth", demos=str(big)))
    wrong = demos.save(demos.generate("poisoned_doors", 400, max_steps=50), tmp_path / "wrong.npz")
    with pytest.raises(DemoFormatError, match="task arguments"):
        train(TrainConfig(**base, name="fifth", demos=str(wrong)))
    assert not (tmp_path / "fourth").exists() and not (tmp_path / "fifth").exists()  # no half-started runs
