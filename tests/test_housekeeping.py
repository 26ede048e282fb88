"""What users see around a run: provenance, TensorBoard (both trainers), the replay buffer's size, rendering a
trained policy beside the teacher, and unfinished runs in plots."""

from __future__ import annotations

import csv
import json
import re
import sys

import numpy as np
import pytest

from coopnav_advisor.cli import render_main, train_main
from coopnav_advisor.maddpg import ReplayBuffer, TrainConfig, train
from coopnav_advisor.provenance import git_commit, loaded_commit

TINY = dict(steps=2000, num_envs=20, batch_size=64, warmup=200, eval_every=1000, eval_episodes=2,
            torch_threads=1)


def test_git_commit_inside_and_outside_a_checkout(tmp_path) -> None:
    commit = git_commit()  # the tests run from this project's git checkout
    assert commit is not None and re.fullmatch(r"[0-9a-f]{40}(\+dirty)?", commit)
    assert git_commit(tmp_path) is None


def test_a_process_records_the_commit_of_the_code_it_imported(tmp_path, monkeypatch) -> None:
    # a pool worker that imported the code lives on while the checkout moves to a later commit
    import coopnav_advisor.provenance as provenance

    imported = loaded_commit()
    assert imported == git_commit()
    monkeypatch.setattr(provenance, "git_commit", lambda path=None: "f" * 40)  # the checkout moved on
    assert loaded_commit() == imported
    run = train(TrainConfig(method="rl", **{**TINY, "steps": 1000}), tmp_path / "run", progress=False)
    assert json.loads((run / "config.json").read_text())["git_commit"] == imported


def test_run_config_records_the_commit_and_each_resume(tmp_path) -> None:
    run = train(TrainConfig(method="rl", **{**TINY, "steps": 1000}), tmp_path / "run", progress=False)
    config = json.loads((run / "config.json").read_text())
    assert config["git_commit"] == git_commit()
    # pretend the budget was larger and resume: the resume is recorded too
    config["steps"] = 2000
    (run / "config.json").write_text(json.dumps(config))
    (run / "done.json").unlink()
    train(TrainConfig(), run, resume=True, progress=False)
    config = json.loads((run / "config.json").read_text())
    assert config["resumed_at"] == [{"git_commit": git_commit()}]
    assert TrainConfig.from_json(config).steps == 2000  # the extra keys do not disturb reading


def test_tensorboard_mirrors_metrics_csv(tmp_path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    teacher = tmp_path / "teacher.pt"
    from coopnav_advisor.actors import Actor, save_actor

    save_actor(teacher, Actor(14), {})
    run = train(TrainConfig(method="advisor", visibility=1.2, teacher=str(teacher), **TINY),
                tmp_path / "run", progress=False, tensorboard=True)
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    events = EventAccumulator(str(run / "tensorboard"), size_guidance={"histograms": 0}).Reload()
    scalars = events.Scalars("coopnav/return_mean")
    assert [s.step for s in scalars] == [int(r["step"]) for r in rows] == [0, 1000, 2000]
    np.testing.assert_allclose([s.value for s in scalars], [float(r["return_mean"]) for r in rows],
                               rtol=1e-6)
    histograms = events.Histograms("coopnav/advisor_weight")
    assert [h.step for h in histograms] == [1000, 2000]  # after the first updates
    assert histograms[-1].histogram_value.num == 64 * 3  # one weight per sample and agent


def test_tensorboard_missing_is_a_clear_error_and_writes_nothing(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as if not installed
    with pytest.raises(SystemExit) as exit_info:
        train_main(["--method", "rl", "--out", str(tmp_path / "run"), "--tensorboard", "--no-progress"])
    assert exit_info.value.code == 2
    assert "pip install -e '.[tensorboard]'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_grid_tensorboard_mirrors_both_csv_logs(tmp_path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from coopnav_advisor.ppo import TrainConfig as GridConfig
    from coopnav_advisor.ppo.ppo import train as grid_train

    config = GridConfig(task="poisoned_doors", method="advisor", total_steps=400, num_envs=4, rollout_steps=25,
                        eval_every=200, eval_episodes=4, out_dir=str(tmp_path), name="run", progress=False,
                        tensorboard=True)
    grid_train(config)
    run = tmp_path / "run"
    events = EventAccumulator(str(run / "tensorboard")).Reload()
    updates = list(csv.DictReader(open(run / "metrics.csv")))
    weights = events.Scalars("update/advisor_weight_mean")
    assert [w.step for w in weights] == [int(r["step"]) for r in updates] == [100, 200, 300, 400]
    np.testing.assert_allclose([w.value for w in weights], [float(r["advisor_weight_mean"]) for r in updates],
                               rtol=1e-6)
    evals = list(csv.DictReader(open(run / "eval.csv")))
    rewards = events.Scalars("eval/mean_return")
    assert [e.step for e in rewards] == [int(r["step"]) for r in evals] == [200, 400]
    np.testing.assert_allclose([e.value for e in rewards], [float(r["mean_return"]) for r in evals], rtol=1e-6)


def test_grid_tensorboard_missing_is_a_clear_error_and_writes_nothing(tmp_path, monkeypatch, capsys) -> None:
    from coopnav_advisor.ppo.cli import main as grid_main

    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as if not installed
    with pytest.raises(SystemExit) as exit_info:
        grid_main(["--task", "poisoned_doors", "--out-dir", str(tmp_path), "--tensorboard", "--progress", "false"])
    assert exit_info.value.code == 2
    assert "pip install -e '.[tensorboard]'" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_replay_buffer_keeps_no_teacher_observations() -> None:
    buffer = ReplayBuffer(1000, 3, 14, 14)
    assert set(buffer.fields) == {"obs", "next_obs", "teacher_probs", "actions", "reward"}
    per_transition = sum(store[0].nbytes for store in buffer.fields.values())
    assert per_transition == 4 * (2 * 3 * 14 + 2 * 3 * 5 + 1)  # 460 bytes: 460 MB at 1e6


def test_render_a_student_beside_the_teacher(tmp_path, capsys) -> None:
    from PIL import Image

    from coopnav_advisor.envs.rendering import record_episode
    from coopnav_advisor.teachers import load_teacher

    run = train(TrainConfig(method="rl", visibility=1.6, **{**TINY, "steps": 500}), tmp_path / "run",
                progress=False)
    out = tmp_path / "side.gif"
    assert render_main([str(run), "--with-teacher", "--deterministic", "--seed", "3", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    image = Image.open(out)
    assert image.size == (800, 400) and image.n_frames == 26  # two panels, 25 steps + the start
    # the teacher's panel is its own world from the same start: the same return as alone
    import torch

    teacher = load_teacher()

    def act(obs):
        with torch.no_grad():
            return torch.softmax(teacher(torch.from_numpy(obs)), -1).numpy()

    _, alone = record_episode(act, tmp_path / "alone.gif", visibility=float("inf"), seed=3)
    teacher_line = next(line for line in printed.splitlines() if line.strip().startswith("teacher"))
    assert f"{alone:.2f}" in teacher_line
    assert "rl, visibility 1.6" in printed  # the run's own visibility by default


def test_render_without_a_policy_and_with_a_bad_one(tmp_path, capsys) -> None:
    out = tmp_path / "random.gif"
    assert render_main(["--visibility", "0.8", "--max-cycles", "3", "--out", str(out)]) == 0
    assert "random, visibility 0.8" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        render_main([str(tmp_path / "missing.pt"), "--out", str(tmp_path / "x.gif")])
    assert exit_info.value.code == 2 and "missing.pt" in capsys.readouterr().err


def test_plot_marks_unfinished_runs(tmp_path, capsys) -> None:
    from coopnav_advisor.plotting import group_runs, find_runs, main as plot_main, summary_table

    finished = train(TrainConfig(method="rl", seed=0, **{**TINY, "steps": 1000}), tmp_path / "runs" / "a",
                     progress=False)
    stopped = train(TrainConfig(method="rl", seed=1, **{**TINY, "steps": 1000}), tmp_path / "runs" / "b",
                    progress=False)
    config = json.loads((stopped / "config.json").read_text())
    config["steps"] = 2000  # as if it had been stopped halfway
    (stopped / "config.json").write_text(json.dumps(config))
    (stopped / "done.json").unlink()
    (group,) = group_runs(find_runs([tmp_path / "runs"]))
    assert [r.finished for r in group.runs] == [True, False]
    assert group.label() == "RL (MADDPG+PIC) (n=1); unfinished, dashed: seed 1 at step 1,000"
    assert [r.seed for r in group.averaged().runs] == [0]  # the mean is over the finished run
    assert summary_table([group]).splitlines()[-1].endswith("seed 1")
    # a committed copy (config + metrics, no done.json) that reached its steps counts as finished
    (finished / "done.json").unlink()
    assert find_runs([finished])[0].finished
    assert plot_main([str(tmp_path / "runs"), "--out", str(tmp_path / "c.png"), "--no-teacher-at"]) == 0
