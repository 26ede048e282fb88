"""End-to-end: coopnav-train writes a run that coopnav-eval loads and --resume continues."""

import csv
import json

import numpy as np
import pytest
import torch

from coopnav_advisor.actors import Actor, load_actor, save_actor
from coopnav_advisor.checkpoint import CheckpointError
from coopnav_advisor.cli import eval_main, parse_train_args, train_main

TINY = ["--steps", "2000", "--num-envs", "20", "--batch-size", "64", "--warmup", "200",
        "--eval-every", "1000", "--eval-episodes", "10", "--no-progress", "--torch-threads", "1"]


def read_metrics(run_dir):
    with open(run_dir / "metrics.csv") as f:
        return list(csv.DictReader(f))


@pytest.fixture
def tiny_teacher(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "teacher.pt"
    save_actor(path, Actor(14), {"note": "random test teacher"})
    return path


def test_train_writes_config_metrics_and_checkpoints(tmp_path, capsys):
    run = tmp_path / "run"
    assert train_main(["--method", "rl", "--visibility", "1.6", "--out", str(run), *TINY]) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["method"] == "rl" and config["visibility"] == 1.6 and config["lr"] == 0.01
    rows = read_metrics(run)
    assert [int(r["step"]) for r in rows] == [0, 1000, 2000]
    # One update per 100 environment steps once the warmup is collected.
    assert 15 <= int(rows[-1]["updates"]) <= (2000 - 200) // 100
    assert (run / "checkpoint.pt").is_file() and (run / "actor.json").is_file()
    assert (run / "done.json").is_file()

    capsys.readouterr()
    assert eval_main([str(run), "--episodes", "5"]) == 0
    table = capsys.readouterr().out
    assert "return_mean" in table and "@vis 1.6" in table
    # A training checkpoint evaluates too (its online actor), to the same numbers as actor.pt.
    assert eval_main([str(run / "checkpoint.pt"), "--episodes", "5"]) == 0
    from_checkpoint = capsys.readouterr().out.splitlines()[-1].split()[2:]
    assert from_checkpoint == table.splitlines()[-1].split()[2:]


def test_resume_continues_from_the_saved_step(tmp_path):
    run = tmp_path / "run"
    # A run "killed" after 1000 steps: train 1000 steps, then pretend the budget was larger.
    train_main(["--method", "rl", "--out", str(run), *TINY[:1], "1000", *TINY[2:]])
    config = json.loads((run / "config.json").read_text())
    config["steps"] = 2000
    (run / "config.json").write_text(json.dumps(config))
    (run / "done.json").unlink()
    saved_updates = int(read_metrics(run)[-1]["updates"])

    assert train_main(["--resume", str(run), "--no-progress"]) == 0
    rows = read_metrics(run)
    assert [int(r["step"]) for r in rows] == [0, 1000, 2000]  # no step evaluated twice
    assert int(rows[-1]["updates"]) > saved_updates


def test_resume_refuses_a_finished_run(tmp_path):
    run = tmp_path / "run"
    train_main(["--method", "rl", "--out", str(run), *TINY[:1], "500", *TINY[2:]])
    with pytest.raises(SystemExit) as exit_info:
        train_main(["--resume", str(run), "--no-progress"])
    assert exit_info.value.code == 2


@pytest.fixture
def confident_teacher(tmp_path):
    """A teacher that always picks action 2 (+x): a target far from the student's first policy."""
    teacher = Actor(14)
    with torch.no_grad():
        teacher.head.weight.zero_()
        teacher.head.bias.fill_(-20.0)
        teacher.head.bias[2] = 20.0
    path = tmp_path / "confident_teacher.pt"
    save_actor(path, teacher, {"note": "always +x"})
    return path


@pytest.mark.parametrize("method", ["dagger", "bc_rl_static", "advisor"])
def test_student_methods_run_end_to_end(tmp_path, confident_teacher, method):
    run = tmp_path / method
    assert train_main(["--method", method, "--visibility", "1.2", "--teacher", str(confident_teacher),
                       "--out", str(run), *TINY]) == 0
    rows = read_metrics(run)
    # a near-uniform student starts 0.8 away from a one-hot teacher; the imitation term shrinks
    first, last = float(rows[1]["imitation"]), float(rows[-1]["imitation"])
    assert last < first < 0.8
    if method == "advisor":
        alpha = json.loads((run / "config.json").read_text())["alpha"]
        # the distance is at most 2, so the weight is at least exp(-2 alpha) (the exact weights
        # are checked in test_maddpg_updates.py); the first logged update had the auxiliary policy
        # still far from the teacher, so its weight is below the last one
        assert np.exp(-2 * alpha) <= float(rows[1]["advisor_weight"]) < float(rows[-1]["advisor_weight"])
    if method == "dagger":
        assert rows[-1]["critic_loss"] == ""  # DAgger trains no critic
        assert 0 < float(rows[-1]["beta"]) < 1


def test_bad_inputs_are_clear_errors_and_leave_no_run(tmp_path, capsys):
    with pytest.raises(SystemExit):
        train_main(["--method", "nonsense", "--out", str(tmp_path / "a")])
    assert "invalid choice" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_main(["--visibility", "0", "--out", str(tmp_path / "b")])
    assert "--visibility" in capsys.readouterr().err

    wrong_shape = tmp_path / "wrong.pt"
    save_actor(wrong_shape, Actor(19), {})
    with pytest.raises(SystemExit):
        train_main(["--method", "advisor", "--teacher", str(wrong_shape), "--out", str(tmp_path / "c"), *TINY])
    assert "observations of size 19" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()

    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    (tmp_path / "corrupt.json").write_text(json.dumps({"format_version": 1, "kind": "coopnav_actor",
                                                     "obs_dim": 14, "hidden": 128}))
    with pytest.raises(SystemExit):
        train_main(["--method", "dagger", "--teacher", str(corrupt), "--out", str(tmp_path / "d"), *TINY])
    assert "corrupt" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()

    with pytest.raises(CheckpointError, match="does not exist"):
        load_actor(tmp_path / "missing.pt")


def test_preset_project_v1_rebuilds_the_committed_vis16_runs() -> None:
    from pathlib import Path

    from coopnav_advisor.maddpg.train import TrainConfig

    # seeds 1-3: seed 0's rl and advisor configs predate two fields (see that report)
    recorded = sorted(Path(__file__).parent.parent.glob("results/coopnav_vis1.6/*_seed[123]/config.json"))
    assert len(recorded) == 12
    for path in recorded:
        run = json.loads(path.read_text())
        config, _ = parse_train_args(["--preset", "project_v1", "--method", run["method"], "--visibility", "1.6",
                                      "--seed", str(run["seed"]), "--torch-threads", "1"])
        assert config.resolved().to_json() == TrainConfig.from_run_json(run).resolved().to_json(), path
    released, _ = parse_train_args(["--method", "advisor"])
    assert released.alpha == 0.4 and released.imitation_reduction == "mean"
    given, _ = parse_train_args(["--preset", "project_v1", "--method", "advisor", "--alpha", "0.4"])
    assert (given.alpha, given.imitation_reduction) == (0.4, "sum")  # a given flag wins over the preset


def test_plot_makes_a_png_from_two_runs_and_refuses_an_empty_folder(tmp_path, capsys):
    from coopnav_advisor.plotting import main as plot_main

    for seed in (0, 1):
        train_main(["--method", "rl", "--seed", str(seed), "--out", str(tmp_path / "runs" / f"rl{seed}"), *TINY])
    figure = tmp_path / "curves.png"
    assert plot_main([str(tmp_path / "runs"), "--out", str(figure), "--table"]) == 0
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = capsys.readouterr().out
    assert "rl" in table and "    2  " in table  # one group of two seeds

    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit) as exit_info:
        plot_main([str(tmp_path / "empty"), "--out", str(tmp_path / "x.png")])
    assert exit_info.value.code == 2
    assert "no runs found" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
