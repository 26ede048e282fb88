"""The grid PPO trainer in parts: GAE, the update, the schedules, evaluation, the run directory.

Each fidelity test pins one behaviour of the paper's released code (allenai/advisor on AllenAct)
that the trainer reproduces by default.
"""

from __future__ import annotations

import copy
import csv
import json
import math

import numpy as np
import pytest
import torch

from coopnav_advisor import checkpoint
from coopnav_advisor.grid import make_batched
from coopnav_advisor.ppo import TrainConfig, resume, train
from coopnav_advisor.ppo import update as update_module
from coopnav_advisor.ppo.models import build_model
from coopnav_advisor.ppo.ppo import learning_rate, stage_clip, update_settings
from coopnav_advisor.ppo.rollout import RolloutCollector, gae
from coopnav_advisor.ppo.routines import Stage, compose_policy_loss, plan, value_loss
from coopnav_advisor.ppo.update import UpdateSettings, minibatch_groups, normalise, ppo_update
from coopnav_advisor.runs import RunExistsError

from killing import kill_at_call


def _cfg(tmp_path, **kw) -> TrainConfig:
    base = dict(task="poisoned_doors", method="advisor", total_steps=2000, num_envs=4, rollout_steps=25,
                eval_every=0, eval_episodes=12, out_dir=str(tmp_path), progress=False)
    return TrainConfig(**{**base, **kw})


def _rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _settings(**kw) -> UpdateSettings:
    base = dict(epochs=1, num_minibatches=2, clip=0.1, ent_coef=0.01, vf_coef=0.5, max_grad_norm=0.5, alpha=4.0,
                static_weight=None, clip_value_loss=True, norm_adv=True, adv_norm_scope="rollout")
    return UpdateSettings(**{**base, **kw})


# ---- GAE -------------------------------------------------------------------------------------------
def test_gae_by_hand_with_an_episode_end_and_the_bootstrap():
    gamma, lam = 0.9, 0.5
    rewards = torch.tensor([[1.0], [0.0], [2.0]])
    values = torch.tensor([[0.5], [1.0], [0.2]])
    dones = torch.tensor([[0.0], [1.0], [0.0]])  # the episode ends after step 1; step 2 starts a new one
    next_value = torch.tensor([3.0])
    d2 = 2.0 + gamma * 3.0 - 0.2  # bootstrap from the state after the rollout
    d1 = 0.0 - 1.0  # no bootstrap across the episode end
    d0 = 1.0 + gamma * 1.0 - 0.5
    expected = torch.tensor([[d0 + gamma * lam * d1], [d1], [d2]])
    torch.testing.assert_close(gae(rewards, values, dones, next_value, gamma, lam), expected)


def test_gae_treats_truncation_as_termination():
    """A time-limit end cuts the bootstrap like any other end (the released code's masks)."""
    out = gae(torch.zeros(2, 1), torch.ones(2, 1), torch.tensor([[1.0], [0.0]]), torch.tensor([5.0]), 0.99, 1.0)
    assert out[0, 0].item() == pytest.approx(-1.0)  # 0 - V, nothing from the next episode


# ---- the update --------------------------------------------------------------------------------------
def _collected(seed=0, T=12, B=4, rollouts=2):
    torch.manual_seed(seed)
    env = make_batched("poisoned_doors", B, seed=seed)
    model = build_model("poisoned_doors", env.observation_size, env.num_actions)
    collector = RolloutCollector(env, model, np.random.default_rng(seed))
    for _ in range(rollouts):  # the last rollout starts from a non-zero recurrent state
        rollout = collector.collect(T, [0.0] * T)
    return model, rollout


def test_first_minibatch_ratio_is_one_from_the_rollout_start_state(monkeypatch):
    """Before the first optimiser step, the re-unrolled policy (from the rollout's first recurrent
    state) gives exactly the stored log-probabilities: the PPO ratio is 1."""
    model, rollout = _collected()
    assert rollout.state0.abs().sum() > 0
    seen = []

    def spy(kind, logits, aux, teacher, actions, old_log_probs, *args, **kw):
        new = torch.log_softmax(logits, -1).gather(-1, actions[:, None]).squeeze(-1)
        seen.append(torch.exp(new - old_log_probs).detach())
        return compose_policy_loss(kind, logits, aux, teacher, actions, old_log_probs, *args, **kw)

    monkeypatch.setattr(update_module, "compose_policy_loss", spy)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    adv = gae(rollout.rewards, rollout.values, rollout.dones, rollout.next_value, 0.99, 1.0)
    ppo_update(model, optimizer, rollout, adv, Stage("rl", 0.0, False, True), _settings())
    torch.testing.assert_close(seen[0], torch.ones_like(seen[0]), atol=1e-5, rtol=0)
    assert not torch.allclose(seen[1], torch.ones_like(seen[1]), atol=1e-5)  # the model did change


def test_advantages_are_normalised_over_the_whole_rollout(monkeypatch):
    model, rollout = _collected()
    adv = gae(rollout.rewards, rollout.values, rollout.dones, rollout.next_value, 0.99, 1.0)
    passed = []

    def spy(kind, logits, aux, teacher, actions, old_log_probs, advantages, **kw):
        passed.append(advantages.detach().clone())
        return compose_policy_loss(kind, logits, aux, teacher, actions, old_log_probs, advantages, **kw)

    monkeypatch.setattr(update_module, "compose_policy_loss", spy)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.0)
    ppo_update(model, optimizer, rollout, adv, Stage("rl", 0.0, False, True), _settings())
    both = torch.cat(passed)
    assert both.mean().abs() < 1e-5 and both.std().item() == pytest.approx(1.0, abs=1e-3)
    assert any(p.mean().abs() > 1e-3 for p in passed)  # each half alone is not normalised
    passed.clear()
    ppo_update(model, optimizer, rollout, adv, Stage("rl", 0.0, False, True), _settings(adv_norm_scope="minibatch"))
    assert all(p.mean().abs() < 1e-5 for p in passed)
    torch.testing.assert_close(normalise(torch.tensor([1.0, 3.0])), torch.tensor([-1.0, 1.0]) / (2 ** 0.5 + 1e-5))


def test_minibatches_are_fixed_contiguous_groups_in_random_order():
    g = torch.Generator().manual_seed(0)
    orders = {tuple(tuple(m.tolist()) for m in minibatch_groups(20, 2, g)) for _ in range(20)}
    assert orders == {((*range(10),), (*range(10, 20),)), ((*range(10, 20),), (*range(10),))}


def test_value_loss_is_allenacts_clipped_form():
    v, old, ret = torch.tensor([1.0, 0.0, 2.0]), torch.tensor([0.0, 0.0, 2.5]), torch.tensor([3.0, 1.0, 0.0])
    clipped = old + (v - old).clamp(-0.2, 0.2)
    expected = 0.5 * torch.max((v - ret) ** 2, (clipped - ret) ** 2)
    torch.testing.assert_close(value_loss(v, old, ret, 0.2), expected)
    torch.testing.assert_close(value_loss(v, old, ret, None), 0.5 * (v - ret) ** 2)
    assert value_loss(v, old, ret, 0.2)[0] > value_loss(v, old, ret, None)[0]  # clipping bound the move


def test_static_mix_is_the_plain_sum_by_default():
    torch.manual_seed(0)
    logits, aux = torch.randn(6, 7), torch.randn(6, 7)
    teacher, actions = torch.randint(7, (6,)), torch.randint(7, (6,))
    old, adv = torch.randn(6), torch.randn(6)
    kw = dict(clip=0.1, ent_coef=0.01, alpha=4.0)
    _, il = compose_policy_loss("il", logits, aux, teacher, actions, old, adv, **kw)
    _, rl = compose_policy_loss("rl", logits, aux, teacher, actions, old, adv, **kw)
    _, static = compose_policy_loss("static", logits, aux, teacher, actions, old, adv, **kw)
    torch.testing.assert_close(static["main"], il["main"] + rl["main"])
    _, convex = compose_policy_loss("static", logits, aux, teacher, actions, old, adv, static_weight=0.5, **kw)
    torch.testing.assert_close(convex["main"], 0.5 * il["main"] + 0.5 * rl["main"])


# ---- schedules ---------------------------------------------------------------------------------------
def test_lr_decays_linearly_on_the_global_step(tmp_path):
    train(_cfg(tmp_path, lr=0.01, method="bc_then_ppo"))
    rows = _rows(tmp_path / "poisoned_doors-bc_then_ppo-s0" / "metrics.csv")
    lrs = [float(r["lr"]) for r in rows]
    # update k runs at lr * (1 - k * 100 / 2000), set before its rollout (AllenAct steps after each update)
    assert lrs == pytest.approx([0.01 * (1 - k * 100 / 2000) for k in range(20)])
    train(_cfg(tmp_path, lr=0.01, lr_schedule="constant", name="constant"))
    assert {float(r["lr"]) for r in _rows(tmp_path / "constant" / "metrics.csv")} == {0.01}


def test_clip_decays_within_each_stage_and_restarts(tmp_path):
    train(_cfg(tmp_path, method="dagger_then_ppo", stage_split=0.5))
    rows = _rows(tmp_path / "poisoned_doors-dagger_then_ppo-s0" / "metrics.csv")
    clips = [float(r["clip"]) for r in rows]
    stages = [r["stage"] for r in rows]
    assert stages == ["il"] * 10 + ["rl"] * 10
    expected = [0.1 * (1 - (k + 1) / 10) for k in range(10)] * 2  # 1000 steps per stage, 100 per update
    assert clips == pytest.approx(expected, abs=1e-5)
    tf = [float(r["teacher_forcing"]) for r in rows]
    assert tf[0] == 1.0 and tf[9] == pytest.approx(0.1) and set(tf[10:]) == {0.0}


def test_stage_clip_learning_rate_and_settings_as_the_stage_plans_them():
    cfg = TrainConfig(task="wc_corrupt", method="gail", clip=0.1, lr=0.01, total_steps=1_000_000).resolved()
    warm, main = plan("gail", 1_000_000, steps_per_rollout=2000)
    ppo_stage, = plan("ppo", 1_000_000)
    assert stage_clip(cfg, ppo_stage, 250_000) == pytest.approx(0.075)
    assert stage_clip(cfg, ppo_stage, 1_000_000) == 0.0 and stage_clip(cfg, ppo_stage, 1_002_000) == 0.0
    assert stage_clip(cfg, main, 490_000) == 0.1  # GAIL's PPO keeps its clip
    no_decay = TrainConfig(**{**cfg.__dict__, "clip_decay": False})
    assert stage_clip(no_decay, ppo_stage, 500_000) == 0.1
    assert learning_rate(cfg, 250_000) == pytest.approx(0.0075)
    assert learning_rate(TrainConfig(**{**cfg.__dict__, "lr_schedule": "constant"}), 250_000) == 0.01
    demo_ppo, = plan("bc_demo_ppo", 1_000_000)
    assert update_settings(cfg, demo_ppo, 0.05).epochs == demo_ppo.epochs == 2  # the stage's own count
    settings = update_settings(cfg, ppo_stage, 0.05)
    assert (settings.epochs, settings.clip, settings.num_minibatches) == (cfg.epochs, 0.05, cfg.num_minibatches)


def test_stage_plan_rounds_like_the_released_code():
    stages = plan("bc_then_ppo", 300_000, 0.3333)
    assert [s.steps for s in stages] == [int(300_000 * 0.3333), 300_000 - int(300_000 * 0.3333)]
    assert [s.loss for s in plan("dagger_then_advisor", 100, 0.5)] == ["il", "advisor"]


def test_task_defaults_are_the_papers_budgets_and_evaluation():
    wc = TrainConfig(task="wc_corrupt").resolved()
    assert (wc.total_steps, wc.eval_every, wc.eval_episodes) == (1_000_000, 250_000, 1000)
    assert (wc.corruption, wc.repeat_failed_for, wc.lights_out) == ("sticky", 0, "zeros")
    assert TrainConfig(task="lc_once_switch").resolved().repeat_failed_for == 1000
    pd = TrainConfig(task="poisoned_doors").resolved()
    assert (pd.total_steps, pd.eval_every, pd.max_steps, pd.static_weight) == (300_000, 75_000, 100, None)
    lh = TrainConfig(task="lighthouse").resolved()
    assert (lh.lr, lh.alpha, lh.early_stop, lh.eval_every, lh.eval_episodes) == (0.0242, 20.0, True, 0, 200)
    assert (pd.lr_schedule, pd.adam_eps, pd.head_init, pd.clip_value_loss, pd.adv_norm_scope) == (
        "linear", 1e-8, "orthogonal", True, "rollout")


def test_lighthouse_stops_early_near_optimal(tmp_path):
    """On a small world without an imitation gap BC soon acts as the expert does: the run stops as
    soon as 50 of its own episodes average within 5% of the optimal length."""
    kw = dict(task="lighthouse", method="bc", world_radius=4, view_radius=4, num_envs=10, rollout_steps=50)
    summary = train(_cfg(tmp_path, total_steps=60_000, **kw))
    assert summary["stopped_early"] and summary["steps"] < 60_000
    assert summary["mean_episode_length"] < 1.1 * summary["student_view_expert_mean_episode_length"]
    assert train(_cfg(tmp_path, total_steps=4_000, early_stop=False, name="no-stop", **kw))["steps"] == 4_000


def test_heads_and_lstm_are_initialised_as_released():
    torch.manual_seed(0)
    for task, obs_size, actions in (("poisoned_doors", 4, 7), ("lc_once_switch", 12, 4)):
        model = build_model(task, obs_size, actions)
        joint = torch.cat([model.actor.weight, model.aux_actor.weight, model.critic.weight])
        torch.testing.assert_close(joint @ joint.t(), torch.eye(2 * actions + 1), atol=1e-5, rtol=0)  # gain 1
        for head in (model.actor, model.aux_actor, model.critic):
            assert head.bias.abs().sum() == 0
        w_hh = model.cell.weight_hh if task == "poisoned_doors" else model.lstm.weight_hh_l0
        torch.testing.assert_close(w_hh.t() @ w_hh, torch.eye(w_hh.shape[1]), atol=1e-5, rtol=0)
    small = build_model("poisoned_doors", 4, 7, head_init="small")
    assert small.actor.weight.abs().max() < 0.05


def test_adam_eps_is_torchs_default(tmp_path):
    train(_cfg(tmp_path, eval_every=1000))
    tensors, _ = checkpoint.load_checkpoint(tmp_path / "poisoned_doors-advisor-s0" / "checkpoints" / "last.pt")
    assert tensors["optimizer"]["param_groups"][0]["eps"] == 1e-8


# ---- evaluation ----------------------------------------------------------------------------------------
def test_evaluation_does_not_change_training(tmp_path):
    """Evaluation draws from its own generators: how often it runs leaves training untouched."""
    a = _cfg(tmp_path, eval_every=0, name="a")
    b = _cfg(tmp_path, eval_every=300, name="b")
    train(a)
    train(b)
    drop = ("wall_time",)
    rows_a = [{k: v for k, v in r.items() if k not in drop} for r in _rows(tmp_path / "a" / "metrics.csv")]
    rows_b = [{k: v for k, v in r.items() if k not in drop} for r in _rows(tmp_path / "b" / "metrics.csv")]
    assert rows_a == rows_b
    final_a = _rows(tmp_path / "a" / "eval.csv")[-1]
    final_b = _rows(tmp_path / "b" / "eval.csv")[-1]
    assert final_a["mean_return"] == final_b["mean_return"]  # the same validation episodes


def test_evaluation_keeps_up_when_an_update_spans_several_intervals(tmp_path):
    """100 steps per update, an evaluation every 30: one evaluation per update, never a backlog."""
    train(_cfg(tmp_path, eval_every=30, total_steps=500))
    steps = [int(r["step"]) for r in _rows(tmp_path / "poisoned_doors-advisor-s0" / "eval.csv")]
    assert steps == [100, 200, 300, 400, 500]


# ---- the run directory ---------------------------------------------------------------------------------
def test_training_flushes_subnormal_floats_and_restores_the_setting(tmp_path, monkeypatch):
    from coopnav_advisor.ppo import ppo as ppo_module
    from coopnav_advisor.ppo.recurrence import flushes_subnormals

    seen = []
    real_update = ppo_module.ppo_update

    def spy(*args, **kwargs):
        seen.append(flushes_subnormals())
        return real_update(*args, **kwargs)

    monkeypatch.setattr(ppo_module, "ppo_update", spy)
    torch.set_flush_denormal(False)
    train(_cfg(tmp_path, total_steps=200))
    assert seen and all(seen)  # flushed while training: the slow subnormal path is gone
    assert not flushes_subnormals()  # and the process's own setting back afterwards


def test_a_run_is_never_overwritten(tmp_path):
    cfg = _cfg(tmp_path, total_steps=200)
    train(cfg)
    with pytest.raises(RunExistsError, match="already holds a run"):
        train(cfg)
    config = json.loads((tmp_path / "poisoned_doors-advisor-s0" / "config.json").read_text())
    assert "git_commit" in config


def test_resume_continues_a_killed_run(tmp_path, monkeypatch):
    from coopnav_advisor.ppo import ppo as ppo_module

    cfg = _cfg(tmp_path, eval_every=500, total_steps=2000)
    run = tmp_path / "poisoned_doors-advisor-s0"
    # killed at update 13, between resume points (the last at step 1200)
    real_update = kill_at_call(monkeypatch, ppo_module, "ppo_update", 13)
    with pytest.raises(KeyboardInterrupt):
        train(cfg)
    assert not (run / "summary.json").exists()
    saved, card = checkpoint.load_checkpoint(run / "checkpoints" / "last.pt")
    assert saved["counters"]["step"] == 1200  # resume points every tenth of the run and at evaluations
    assert all(group["fused"] for group in saved["optimizer"]["param_groups"])
    for group in saved["optimizer"]["param_groups"]:  # as the code before the fused Adam saved them
        group.update(fused=None, foreach=None)
    checkpoint.save_checkpoint(run / "checkpoints" / "last.pt", saved, card)
    monkeypatch.setattr(ppo_module, "ppo_update", real_update)

    restored = {}
    real_restore = ppo_module._restore

    def spy_restore(run_dir, model, optimizer, rng, *extras):
        counters = real_restore(run_dir, model, optimizer, rng, *extras)
        restored["model"] = {k: v.clone() for k, v in model.state_dict().items()}
        restored["optimizer"] = copy.deepcopy(optimizer.state_dict())  # training goes on in place
        restored["groups"] = [dict(g) for g in optimizer.param_groups]
        return counters

    monkeypatch.setattr(ppo_module, "_restore", spy_restore)
    summary = resume(run, progress=False)
    for name, tensor in saved["model"].items():
        torch.testing.assert_close(restored["model"][name], tensor, rtol=0, atol=0)
    for key, state in saved["optimizer"]["state"].items():
        for name, tensor in state.items():
            torch.testing.assert_close(restored["optimizer"]["state"][key][name], tensor, rtol=0, atol=0)
    assert all(g["fused"] and not g["foreach"] for g in restored["groups"])  # fused again, whatever it was saved by
    assert summary["steps"] == 2000
    steps = [int(r["step"]) for r in _rows(run / "metrics.csv")]
    assert steps == list(range(100, 2001, 100))  # rows after the checkpoint were dropped, none twice
    assert [int(r["step"]) for r in _rows(run / "eval.csv")] == [500, 1000, 1500, 2000]
    with pytest.raises(ValueError, match="already finished"):
        resume(run, progress=False)


def test_resume_of_a_run_without_a_checkpoint_says_so(tmp_path):
    from coopnav_advisor.runs import RunDirectory

    run = RunDirectory(tmp_path / "r")
    run.start({"task": "poisoned_doors", "method": "advisor", "total_steps": 200, "num_envs": 4,
               "rollout_steps": 25, "progress": False}, resume=False)
    with pytest.raises(checkpoint.CheckpointNotFoundError, match="no checkpoint yet"):
        resume(tmp_path / "r", progress=False)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        resume(tmp_path / "missing", progress=False)


def test_cli_resume(tmp_path, capsys):
    from coopnav_advisor.ppo.cli import main

    with pytest.raises(SystemExit):
        main(["--resume", str(tmp_path / "nothing")])
    assert "does not exist" in capsys.readouterr().err
    assert math.isfinite(train(_cfg(tmp_path, total_steps=200))["mean_return"])
    with pytest.raises(SystemExit):
        main(["--task", "poisoned_doors", "--total-steps", "200", "--num-envs", "4", "--rollout-steps", "25",
              "--out-dir", str(tmp_path), "--progress", "false"])
    assert "already holds a run" in capsys.readouterr().err


def test_near_optimal_is_allenacts_stop_if_near_optimal():
    from coopnav_advisor.ppo.ppo import near_optimal, near_optimal_state

    state = near_optimal_state(10_000)  # refreshed at the first update at or after step 10k, then every 10k
    assert not near_optimal(state, [70] * 60, 8_000, 10_000, 72.0)  # no refresh before the check
    assert near_optimal(state, [], 10_000, 10_000, 72.0)  # 60 episodes in the window: memory of 60 at 70
    assert len(state["memory"]) == 60 and state["next_check"] == 20_000 and state["window"] == []
    # a window of fewer episodes than the memory overwrites only its first slots
    assert not near_optimal(state, [100] * 20, 20_000, 10_000, 72.0)
    assert np.mean(state["memory"]) == pytest.approx(80.0)  # (20 x 100 + 40 x 70) / 60
    state = near_optimal_state(10_000)
    # windows of fewer than 50 episodes never fill the memory: no stop however short the episodes
    for step in range(10_000, 100_001, 10_000):
        assert not near_optimal(state, [30] * 49, step, 10_000, 72.0)
    state = near_optimal_state(10_000)
    assert not near_optimal(state, [76] * 50, 10_000, 10_000, 72.0)  # 76 > 1.05 x 72 = 75.6
    assert near_optimal(state, [75] * 50, 20_000, 10_000, 72.0)


def test_early_stop_ignores_teacher_forced_episodes_and_starts_each_stage_empty(tmp_path):
    """bc_tf1 executes the expert, so its training episodes are optimal while the student is not:
    they must not stop the run; bc_tf1_then_ppo's PPO stage must not stop on stage 1's episodes.
    A rollout of 200 steps holds fewer than the 50 episodes (of at least 8 steps) the criterion
    needs, so a stop at the PPO stage's first update would have counted stage 1's."""
    kw = dict(task="lighthouse", world_radius=4, view_radius=4, num_envs=10, rollout_steps=20)
    tf1 = train(_cfg(tmp_path, method="bc_tf1", total_steps=6_000, name="tf1", **kw))
    assert not tf1["stopped_early"] and tf1["steps"] == 6_000
    two = train(_cfg(tmp_path, method="bc_tf1_then_ppo", total_steps=8_000, name="two", **kw))
    rows = _rows(tmp_path / "two" / "metrics.csv")
    first_rl = next(int(r["step"]) for r in rows if r["stage"] == "rl")
    assert two["steps"] > first_rl  # not stopped at the PPO stage's first update


def test_checkpoints_keep_their_schedule_across_a_resume(tmp_path, monkeypatch):
    from coopnav_advisor.ppo import ppo as ppo_module

    cfg = _cfg(tmp_path, eval_every=500, checkpoint_every=500, total_steps=2000)
    real_update = kill_at_call(monkeypatch, ppo_module, "ppo_update", 13)
    with pytest.raises(KeyboardInterrupt):
        train(cfg)
    monkeypatch.setattr(ppo_module, "ppo_update", real_update)
    resume(tmp_path / "poisoned_doors-advisor-s0", progress=False)
    kept = sorted(p.name for p in (tmp_path / "poisoned_doors-advisor-s0" / "checkpoints").glob("step*.pt"))
    assert kept == ["step1000.pt", "step1500.pt", "step500.pt"]


def test_resume_points_are_written_without_evaluations(tmp_path):
    train(_cfg(tmp_path, eval_every=0, total_steps=2000))
    tensors, _ = checkpoint.load_checkpoint(tmp_path / "poisoned_doors-advisor-s0" / "checkpoints" / "last.pt")
    assert tensors["counters"]["step"] == 1800  # every tenth of the 20 updates; the last is the final one


def test_runs_recorded_before_the_released_defaults_keep_their_settings():
    from coopnav_advisor.ppo.config import APPENDIX_READING

    old = {"task": "lc_once_switch", "method": "advisor", "static_weight": 0.5}  # an old config lacks the new fields
    cfg = TrainConfig.from_run_json(old).resolved()
    assert (cfg.lights_out, cfg.corruption, cfg.lr_schedule, cfg.adam_eps, cfg.head_init) == (
        "distinct", "current", "constant", 1e-5, "small")
    assert cfg.repeat_failed_for == 0 and set(APPENDIX_READING) <= set(vars(cfg))
    new = TrainConfig.from_run_json({**old, "lights_out": "zeros"}).resolved()
    assert new.lights_out == "zeros"  # recorded fields win
    with pytest.raises(ValueError, match="unknown config fields bogus"):
        TrainConfig.from_run_json({**old, "bogus": 1})


def test_lighthouse_runs_use_the_released_teacher_and_features_and_old_runs_their_own():
    from coopnav_advisor.grid import make_batched

    cfg = TrainConfig(task="lighthouse", view_radius=9).resolved()
    assert cfg.lighthouse_teacher == "released"
    assert make_batched("lighthouse", 2, seed=0, **cfg.env_kwargs()).teacher == "released"
    old = TrainConfig.from_run_json({"task": "lighthouse", "method": "advisor", "view_radius": 9}).resolved()
    assert old.lighthouse_teacher == "wall_follower" and old.lighthouse_features == "one_hot"
    assert cfg.lighthouse_features == "design"
    assert make_batched("lighthouse", 2, seed=0, **old.env_kwargs()).teacher == "wall_follower"
    with pytest.raises(ValueError, match="lighthouse_teacher must be one of released, wall_follower"):
        TrainConfig(task="lighthouse", lighthouse_teacher="oracle").resolved()
