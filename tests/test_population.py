"""Population training (K draws of one grid routine in one process) against the single-run trainer."""

import csv
import shutil

import numpy as np
import pytest
import torch

import coopnav_advisor.ppo.population as population_module
from coopnav_advisor import checkpoint
from coopnav_advisor.ppo import TrainConfig, train
from coopnav_advisor.ppo.ppo import build_run_model
from coopnav_advisor.ppo.population import check_population, population_update, train_population
from coopnav_advisor.ppo.rollout import Rollout, RolloutCollector, gae
from coopnav_advisor.ppo.routines import plan
from coopnav_advisor.ppo.stacked import StackedAdam, StackedModel
from coopnav_advisor.ppo.update import UpdateSettings, ppo_update
from coopnav_advisor.grid import make_batched
from killing import kill_at_call

NUMERIC = ["teacher_forcing", "mean_reward", "mean_episode_length", "episodes", "policy_loss", "value_loss",
           "entropy", "il_loss", "aux_loss", "advisor_weight_mean", "clip", "lr"]


#: Whole-run comparisons turn the clip decay off. A stage's last update runs at clip 0, where the
#: surrogate min(r A, clip(r, 1, 1) A) has its kink at the ratio r = 1 that every sample starts at;
#: float rounding then decides per sample whether its gradient flows, and two runs that differ by
#: rounding alone (the single run's and the population's matrix products) part there by ~1e-3.
NO_CLIP_KINK = dict(clip_decay=False)


def _cfg(tmp_path, name, **kw) -> TrainConfig:
    base = dict(task="poisoned_doors", method="advisor", total_steps=8000, eval_every=4000, eval_episodes=60,
                out_dir=str(tmp_path), name=name, progress=False, lr=3e-3)
    return TrainConfig(**{**base, **kw})


def _rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _assert_same_run(a, b, atol=1e-4):
    """Two run directories with the same logs (to float tolerance) and the same final model."""
    for name in ("metrics.csv", "eval.csv"):
        rows_a, rows_b = _rows(a / name), _rows(b / name)
        assert len(rows_a) == len(rows_b) > 0
        for ra, rb in zip(rows_a, rows_b):
            assert ra["step"] == rb["step"] and ra.get("stage") == rb.get("stage")
            for column in NUMERIC + ["mean_return", "success_rate"]:
                if column in ra and ra[column] != "":
                    assert float(ra[column]) == pytest.approx(float(rb[column]), abs=atol, rel=atol), (name, column)
    final_a, _ = checkpoint.load_checkpoint(a / "checkpoints" / "final.pt")
    final_b, _ = checkpoint.load_checkpoint(b / "checkpoints" / "final.pt")
    assert final_a.keys() == final_b.keys()
    for key in final_a:
        torch.testing.assert_close(final_a[key], final_b[key], atol=1e-3, rtol=1e-3)


@pytest.mark.parametrize("method", ["advisor", "bc_then_ppo"])
def test_a_population_of_one_is_the_single_run(tmp_path, method):
    train(_cfg(tmp_path, "single", method=method, stage_split=0.4, **NO_CLIP_KINK))
    summary = train_population([_cfg(tmp_path, "population", method=method, stage_split=0.4, **NO_CLIP_KINK)])[0]
    _assert_same_run(tmp_path / "single", tmp_path / "population")
    assert summary["population"] == 1 and summary["steps"] == 8000
    # the resume point has the single run's format: same keys, same optimiser layout, same counters
    single, _ = checkpoint.load_checkpoint(tmp_path / "single" / "checkpoints" / "last.pt")
    pop, _ = checkpoint.load_checkpoint(tmp_path / "population" / "checkpoints" / "last.pt")
    assert single.keys() == pop.keys()
    assert single["counters"] == pop["counters"] | {"wall_time": single["counters"]["wall_time"]}
    assert single["optimizer"]["state"].keys() == pop["optimizer"]["state"].keys()
    for i, entry in single["optimizer"]["state"].items():
        assert float(entry["step"]) == float(pop["optimizer"]["state"][i]["step"])
        torch.testing.assert_close(entry["exp_avg_sq"], pop["optimizer"]["state"][i]["exp_avg_sq"], atol=1e-6, rtol=1e-3)
    assert single["torch_rng"].equal(pop["torch_rng"])  # the draw's stream is the single run's global one


def test_a_minigrid_population_of_one_is_the_single_run(tmp_path):
    # NO_CLIP_KINK, and a large Adam eps: with 1e-8, Adam's step lr * m / sqrt(v) turns a gradient
    # component that is zero up to rounding into a step of lr times its (random) sign, so the two
    # runs' weights part by ~lr after one update and a sampled action soon flips (it did, one update
    # in, with the released crossing expert's labels). With eps 1e-3 such components move by
    # ~lr * g / eps and these three updates agree to rounding; over longer runs a flip still comes
    # (by 16k steps).
    kw = dict(task="lc_once_switch", method="dagger_then_advisor", total_steps=6000, eval_every=0, eval_episodes=20,
              adam_eps=1e-3, **NO_CLIP_KINK)
    train(_cfg(tmp_path, "single", **kw))
    train_population([_cfg(tmp_path, "population", **kw)])
    _assert_same_run(tmp_path / "single", tmp_path / "population")


def _rollouts(models, cfgs, T=12, B=4):
    """One rollout per draw, from each draw's own single model and envs, stacked to (T, K, B)."""
    parts = []
    for model, cfg in zip(models, cfgs):
        env = make_batched(cfg.task, B, seed=cfg.seed, **cfg.env_kwargs())
        parts.append(RolloutCollector(env, model, np.random.default_rng(cfg.seed)).collect(T, [0.0] * T))
    fields = ["obs", "starts", "actions", "teacher", "log_probs", "values", "rewards", "dones"]
    stacked = {f: torch.stack([getattr(r, f) for r in parts], 1) for f in fields}
    return parts, Rollout(**stacked, state0=torch.stack([r.state0 for r in parts]),
                          next_value=torch.stack([r.next_value for r in parts]))


def test_one_update_equals_each_draws_single_update():
    """Three learning rates, three different stages (advisor, imitation, RL): after one update on
    fixed rollouts every draw's parameters and Adam moments are its single update's."""
    # in double precision: Adam's first steps are about lr * sign(gradient), so float32 rounding in a
    # near-zero gradient would show as a difference of up to 2 lr in that parameter
    torch.set_default_dtype(torch.float64)
    try:
        _one_update_equals_each_draws_single_update()
    finally:
        torch.set_default_dtype(torch.float32)


def _one_update_equals_each_draws_single_update():
    cfgs = [TrainConfig(task="poisoned_doors", seed=s, lr=lr, alpha=a, num_envs=4, num_minibatches=2).resolved()
            for s, lr, a in ((0, 1e-3, 4.0), (1, 3e-3, 8.0), (2, 1e-2, 16.0))]
    stages = [plan("advisor", 1000)[0].at(0), plan("bc", 1000)[0].at(0), plan("ppo", 1000)[0].at(0)]
    models = []
    for c in cfgs:
        torch.manual_seed(c.seed)
        models.append(build_run_model(c))
    parts, rollout = _rollouts(models, cfgs)
    stacked = StackedModel(models)
    optimizer = StackedAdam(stacked.named_stacked(), torch.tensor([c.lr for c in cfgs]), eps=cfgs[0].adam_eps)
    advantages = gae(rollout.rewards, rollout.values, rollout.dones, rollout.next_value, 0.99, 1.0)
    clip = torch.tensor([0.1, 0.05, 0.08])
    generators = [torch.Generator().manual_seed(10 + k) for k in range(3)]
    population_update(stacked, optimizer, rollout, advantages, stages, generators, epochs=2, num_minibatches=2,
                      clip=clip, alpha=torch.tensor([c.alpha for c in cfgs]), cfg=cfgs[0])
    for k, (model, cfg, part) in enumerate(zip(models, cfgs, parts)):
        single_opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, eps=cfg.adam_eps)
        settings = UpdateSettings(epochs=2, num_minibatches=2, clip=float(clip[k]), ent_coef=cfg.ent_coef,
                                  vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm, alpha=cfg.alpha,
                                  static_weight=None, clip_value_loss=True, norm_adv=True, adv_norm_scope="rollout")
        torch.manual_seed(10 + k)  # the single update's minibatch order comes from the global stream
        ppo_update(model, single_opt, part, advantages[:, k], stages[k], settings)
        for name, value in model.state_dict().items():
            torch.testing.assert_close(stacked.draw_state_dict(k)[name], value, atol=1e-5, rtol=1e-5)
        ours = optimizer.draw_state_dict(k, cfg.lr)["state"]
        theirs = single_opt.state_dict()["state"]
        assert ours.keys() == theirs.keys()  # the critic is not stepped in imitation, the aux head not in RL
        for i in theirs:
            torch.testing.assert_close(ours[i]["exp_avg"], theirs[i]["exp_avg"], atol=1e-6, rtol=1e-4)
    assert set(optimizer.draw_state_dict(1, 1e-3)["state"]) != set(optimizer.draw_state_dict(2, 1e-3)["state"])


@pytest.mark.parametrize("task", ["poisoned_doors", "lc_once_switch"])
def test_no_draw_reaches_another_draws_parameters(task):
    cfgs = [TrainConfig(task=task, seed=s).resolved() for s in range(3)]
    models = []
    for c in cfgs:
        torch.manual_seed(c.seed)
        models.append(build_run_model(c))
    _, rollout = _rollouts(models, cfgs, T=6, B=2)
    stacked = StackedModel(models)
    logits, aux, values = stacked.unroll(rollout.obs, rollout.starts, rollout.state0)
    loss = logits[:, 0].pow(2).sum() + aux[:, 0].pow(2).sum() + values[:, 0].pow(2).sum()
    grads = torch.autograd.grad(loss, [p for _, p in stacked.named_stacked()])
    for (name, _), grad in zip(stacked.named_stacked(), grads):
        assert grad[0].abs().sum() > 0, name
        assert grad[1:].abs().sum() == 0, name


def test_draws_switch_stages_at_their_own_steps(tmp_path):
    splits = (0.25, 0.75)
    cfgs = [_cfg(tmp_path, f"d{k}", method="dagger_then_ppo", stage_split=s, seed=k, eval_every=0)
            for k, s in enumerate(splits)]
    train_population(cfgs)
    for k, split in enumerate(splits):
        rows = _rows(tmp_path / f"d{k}" / "metrics.csv")
        stages = [r["stage"] for r in rows]
        first = int(8000 * split) // 2000  # updates of 2000 steps in the imitation stage
        assert stages == ["il"] * first + ["rl"] * (4 - first)
        forcing = [float(r["teacher_forcing"]) for r in rows][:first]
        assert forcing == pytest.approx([1 - i * 2000 / (8000 * split) for i in range(first)], abs=1e-4)
        single = train(_cfg(tmp_path / "single", f"d{k}", method="dagger_then_ppo", stage_split=split, seed=k,
                            eval_every=0))
        assert single["mean_return"] == pytest.approx(
            checkpoint.read_json(tmp_path / f"d{k}" / "summary.json")["mean_return"], abs=0.05)


def test_a_killed_population_resumes_like_single_runs(tmp_path, monkeypatch):
    """Killed after its second resume point, the population resumes; a copy of one draw's run
    directory resumed as a single run ends where that draw ends."""
    cfgs = [_cfg(tmp_path, f"d{k}", seed=k, lr=lr, eval_every=4000, **NO_CLIP_KINK)
            for k, lr in enumerate((1e-3, 5e-3))]
    real = kill_at_call(monkeypatch, population_module, "population_update", 3)
    with pytest.raises(KeyboardInterrupt):
        train_population(cfgs)
    monkeypatch.setattr(population_module, "population_update", real)
    assert not (tmp_path / "d0" / "summary.json").exists()
    saved, _ = checkpoint.load_checkpoint(tmp_path / "d0" / "checkpoints" / "last.pt")
    assert saved["counters"]["step"] == 4000
    shutil.copytree(tmp_path / "d0", tmp_path / "copy" / "d0")
    with pytest.raises(FileExistsError):
        train_population(cfgs)  # without resume an existing run is never overwritten
    summaries = train_population(cfgs, resume=True)
    assert [s["steps"] for s in summaries] == [8000, 8000]
    steps = [int(r["step"]) for r in _rows(tmp_path / "d0" / "metrics.csv")]
    assert steps == [2000, 4000, 6000, 8000]  # rows after the resume point were dropped, none twice
    train(_cfg(tmp_path / "copy", "d0", seed=0, lr=1e-3, eval_every=4000, **NO_CLIP_KINK), resume=True)
    _assert_same_run(tmp_path / "copy" / "d0", tmp_path / "d0")


def test_each_draw_of_a_population_is_its_own_single_run(tmp_path):
    """K = 2 with different learning rates, seeds and stage splits, a whole (short) run each, each
    evaluated on its own sampling stream."""
    kw = [dict(seed=0, lr=1e-3, stage_split=0.3, eval_sampling="per_run"),
          dict(seed=5, lr=8e-3, stage_split=0.7, eval_sampling="per_run")]
    train_population([_cfg(tmp_path / "pop", f"d{k}", method="dagger_then_advisor", **x) for k, x in enumerate(kw)])
    for k, x in enumerate(kw):
        train(_cfg(tmp_path / "single", f"d{k}", method="dagger_then_advisor", **x))
        _assert_same_run(tmp_path / "single" / f"d{k}", tmp_path / "pop" / f"d{k}")


def test_resuming_a_run_without_a_resume_point_fails_before_writing(tmp_path, monkeypatch):
    cfgs = [_cfg(tmp_path, f"d{k}", seed=k) for k in range(2)]
    real = kill_at_call(monkeypatch, population_module, "population_update", 1)  # before the first resume point
    with pytest.raises(KeyboardInterrupt):
        train_population(cfgs)
    monkeypatch.setattr(population_module, "population_update", real)
    before = (tmp_path / "d0" / "config.json").read_text()
    with pytest.raises(checkpoint.CheckpointNotFoundError):
        train_population(cfgs, resume=True)
    assert (tmp_path / "d0" / "config.json").read_text() == before  # no resume recorded


def test_what_cannot_train_as_one_population(tmp_path):
    a = _cfg(tmp_path, "a")
    with pytest.raises(ValueError, match="differ only in seed, lr, alpha, stage_split, name; total_steps"):
        check_population([a, _cfg(tmp_path, "b", total_steps=6000)])
    with pytest.raises(ValueError, match="gail on poisoned_doors cannot train as a population"):
        check_population([_cfg(tmp_path, "a", method="gail")])
    with pytest.raises(ValueError, match="lighthouse"):
        check_population([_cfg(tmp_path, "a", task="lighthouse")])
    with pytest.raises(ValueError, match="run directories of their own"):
        check_population([a, _cfg(tmp_path, "a", seed=3)])
    with pytest.raises(ValueError, match="tensorboard is written by single runs only"):
        check_population([_cfg(tmp_path, "a", tensorboard=True)])
    assert len(check_population([a, _cfg(tmp_path, "b", seed=1, lr=0.01, alpha=8.0, stage_split=0.3)])) == 2
