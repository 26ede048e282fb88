"""The six routines of Table A.2 built on demonstrations or on teacher forcing 1 (bc_tf1_then_ppo,
bc_demo, bc_demo_ppo, gail, bc_tf1_then_advisor, advisor_demo_ppo), against the released code:
their schedules, update counts, losses, GAIL's reward, normalisation and warm-up, and smoke runs."""

from __future__ import annotations

import copy
import csv

import numpy as np
import pytest
import torch
from torch import nn

from coopnav_advisor import checkpoint
from coopnav_advisor.grid import TASKS, demos, make_batched
from coopnav_advisor.losses import cross_entropy
from coopnav_advisor.ppo import TrainConfig, resume, train
from coopnav_advisor.ppo import demos as demos_module
from coopnav_advisor.ppo import gail as gail_module
from coopnav_advisor.ppo import ppo as ppo_module
from coopnav_advisor.ppo import update as update_module
from coopnav_advisor.ppo.cli import config_from_args
from coopnav_advisor.ppo.demos import DemoStreams, demo_update
from coopnav_advisor.ppo.gail import Discriminator, RunningMeanStd, gail_rewards, gradient_penalty, masked_gru
from coopnav_advisor.ppo.models import build_model
from coopnav_advisor.ppo.rollout import RolloutCollector
from coopnav_advisor.ppo.routines import DEMO_METHODS, METHODS, compose_demo_loss, plan, stage_index

from killing import kill_at_call

NEW = ("bc_tf1_then_ppo", "bc_demo", "bc_demo_ppo", "gail", "bc_tf1_then_advisor", "advisor_demo_ppo")


def _cfg(tmp_path, method, task="poisoned_doors", **kw) -> TrainConfig:
    base = dict(task=task, method=method, total_steps=400, num_envs=4, rollout_steps=25, eval_every=0,
                eval_episodes=4, out_dir=str(tmp_path), progress=False, early_stop=False)
    return TrainConfig(**{**base, **kw})


def _rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ---- schedules --------------------------------------------------------------------------------------
def test_schedules_of_the_new_routines():
    total = 1_000_000
    (il, rl) = plan("bc_tf1_then_ppo", total, 0.3)
    assert (il.loss, il.steps, il.tf_start, il.tf_end, il.train_aux) == ("il", 300_000, 1.0, 1.0, False)
    assert (rl.loss, rl.steps, rl.tf_start, rl.tf_end, rl.clip_decay) == ("rl", 700_000, 0.0, 0.0, True)
    (il, adv) = plan("bc_tf1_then_advisor", total, 0.3)
    assert (il.loss, il.tf_start, il.tf_end, il.train_aux) == ("il", 1.0, 1.0, True)  # AdvisorImitationStage
    assert (adv.loss, adv.tf_start, adv.train_aux, adv.steps) == ("advisor", 0.0, True, 700_000)

    # the released offpolicy_demo_defaults with 4 epochs x 2 minibatches
    (s,) = plan("bc_demo", total)
    assert (s.loss, s.epochs, s.demo_loss, s.demo_updates, s.collects, s.steps) == ("none", 0, "il", 8, False, total)
    (s,) = plan("bc_demo_ppo", total)
    assert (s.loss, s.epochs, s.demo_loss, s.demo_updates, s.train_aux, s.collects) == ("rl", 2, "il", 4, False, True)
    (s,) = plan("advisor_demo_ppo", total)
    assert (s.loss, s.epochs, s.demo_loss, s.demo_updates, s.train_aux) == ("rl", 2, "advisor", 4, False)
    assert plan("bc_demo_ppo", total, epochs=6, num_minibatches=5)[0].demo_updates == 15

    warm, main = plan("gail", total, steps_per_rollout=2000)
    assert (warm.loss, warm.steps, warm.discriminator_epochs, warm.collects, warm.reward) == (
        "none", 20_000, 100, True, "discriminator")
    assert (main.loss, main.steps, main.discriminator_epochs, main.epochs, main.clip_decay, main.reward) == (
        "rl", 980_000, 5, None, False, "discriminator")
    assert plan("gail", 3000, steps_per_rollout=100)[0].steps == 300  # at most a tenth of a small budget
    assert [s.label for s in plan("gail", total)] == ["discriminator", "gail"]
    assert [plan(m, total)[0].label for m in ("bc_demo", "bc_demo_ppo", "advisor_demo_ppo")] == [
        "demo_il", "rl+demo_il", "rl+demo_advisor"]
    # exactly the demonstration routines touch demonstrations
    uses_demos = {m for m in METHODS if any(s.demo_updates or s.discriminator_epochs for s in plan(m, total))}
    assert uses_demos == set(DEMO_METHODS) == {"bc_demo", "bc_demo_ppo", "advisor_demo_ppo", "gail"}
    for m in set(METHODS) - uses_demos:
        assert all(s.reward == "env" and s.collects for s in plan(m, total))


def test_every_grid_task_accepts_all_fifteen_routines(capsys):
    assert len(METHODS) == 15 and set(NEW) <= set(METHODS)
    for task in TASKS:
        for method in METHODS:
            assert config_from_args(["--task", task, "--method", method]).method == method
    with pytest.raises(SystemExit):
        config_from_args(["--method", "bc_demo_advisor"])
    err = capsys.readouterr().err
    assert "invalid choice: 'bc_demo_advisor'" in err and all(f"'{m}'" in err for m in METHODS)
    with pytest.raises(ValueError, match="allowed: " + ", ".join(METHODS)):
        TrainConfig(method="bc_demo_advisor").resolved()


# ---- update counts --------------------------------------------------------------------------------
def _count_updates(monkeypatch):
    calls = {"onpolicy": 0, "demo": 0, "demo_shapes": set()}
    real_policy, real_demo = update_module.compose_policy_loss, demos_module.compose_demo_loss

    def policy(*a, **k):
        calls["onpolicy"] += 1
        return real_policy(*a, **k)

    def demo(kind, logits, *a, **k):
        calls["demo"] += 1
        calls["demo_shapes"].add(logits.shape[0])
        return real_demo(kind, logits, *a, **k)

    monkeypatch.setattr(update_module, "compose_policy_loss", policy)
    monkeypatch.setattr(demos_module, "compose_demo_loss", demo)
    return calls


@pytest.mark.parametrize("method, onpolicy, demo", [("bc_demo", 0, 8), ("bc_demo_ppo", 4, 4),
                                                     ("advisor_demo_ppo", 4, 4), ("ppo", 8, 0)])
def test_on_and_off_policy_updates_per_rollout_are_the_released_codes(tmp_path, monkeypatch, method, onpolicy, demo):
    calls = _count_updates(monkeypatch)
    train(_cfg(tmp_path, method))  # 4 rollouts of 4 envs x 25 steps, 4 epochs x 2 minibatches
    assert calls["onpolicy"] == 4 * onpolicy and calls["demo"] == 4 * demo
    if demo:
        assert calls["demo_shapes"] == {2 * 25}  # batches of num_envs / num_minibatches streams x rollout_steps


def test_bc_demo_never_steps_the_env_for_learning(tmp_path, monkeypatch):
    def no_rollouts(*a, **k):
        raise AssertionError("bc_demo collected a training rollout")

    monkeypatch.setattr(RolloutCollector, "collect", no_rollouts)
    summary = train(_cfg(tmp_path, "bc_demo", eval_every=200))
    rows = _rows(tmp_path / "poisoned_doors-bc_demo-s0" / "metrics.csv")
    assert [int(r["step"]) for r in rows] == [100, 200, 300, 400]  # the clock still advances a rollout per update
    assert all(r["episodes"] == "0" and r["stage"] == "demo_il" and float(r["demo_loss"]) > 0 for r in rows)
    assert len(_rows(tmp_path / "poisoned_doors-bc_demo-s0" / "eval.csv")) == 2  # evaluation still runs
    assert summary["steps"] == 400


def test_bc_demo_learns_the_demonstrations():
    """On PoisonedDoors the demonstrations are the good door at the first step, uniformly: imitation
    of them alone drives the first-step policy to doors 1..3 at a third each (the -2/3 of A.5.1)."""
    torch.manual_seed(0)
    d = demos.generate("poisoned_doors", 2000, max_steps=100)
    model = build_model("poisoned_doors", 4, 7)
    streams = DemoStreams(d, 10, 100, np.random.default_rng(0), model.initial_state)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(10):
        demo_update(model, optimizer, streams, "il", 4, alpha=4.0, max_grad_norm=0.5)
    logits, _, _, _ = model.step(torch.zeros(1, dtype=torch.long), model.initial_state(1), torch.ones(1, dtype=bool))
    probs = torch.softmax(logits, -1)[0]
    assert probs[4:].sum() > 0.95 and (probs[4:] - 1 / 3).abs().max() < 0.05, probs


# ---- demonstration batches ---------------------------------------------------------------------------
def _indexed_demos(lengths) -> demos.Demos:
    """A dataset whose observation at step k is k, so that batches show which steps they hold."""
    starts = np.zeros(sum(lengths), dtype=bool)
    starts[np.cumsum([0, *lengths[:-1]])] = True
    n = len(starts)
    return demos.Demos(np.arange(n, dtype=np.uint16), np.zeros(n, dtype=np.int64), starts,
                       {"episodes": len(lengths), "steps": n})


def test_demo_streams_deal_whole_trajectories_and_carry_the_state():
    lengths = [7, 3, 12, 5, 9, 4, 15, 6, 8, 11]
    d = _indexed_demos(lengths)
    streams = DemoStreams(d, 2, 10, np.random.default_rng(0), lambda n: torch.zeros(n, 3))
    first = streams.next_batch()
    assert first.obs.shape == (10, 2) and first.starts[0].all() and (first.state0 == 0).all()
    streams.carry(torch.ones(2, 3))
    second = streams.next_batch()
    assert (second.state0 == 1).all()  # the next batch continues the same streams
    begins = set(np.flatnonzero(d.starts).tolist())
    used = []
    for s in range(2):
        steps = torch.cat([first.obs[:, s], second.obs[:, s]]).tolist()
        starts = torch.cat([first.starts[:, s], second.starts[:, s]]).tolist()
        for t, (k, start) in enumerate(zip(steps, starts)):
            assert start == (k in begins)  # a new trajectory only ever begins at its start ...
            if t and not start:
                assert k == steps[t - 1] + 1  # ... and runs on in order, across the batch boundary too
        used += [k for k, start in zip(steps, starts) if start]
    assert len(used) == len(set(used))  # no trajectory twice in a pass
    # when a pass runs out mid-batch, that batch is dropped and the next pass starts afresh
    passes = streams.passes
    while streams.passes == passes:
        batch = streams.next_batch()
    assert batch.starts[0].all() and (batch.state0 == 0).all()
    with pytest.raises(ValueError, match="cannot fill one batch"):
        DemoStreams(d, 10, 10, np.random.default_rng(0))


@pytest.mark.parametrize("task, obs_shape", [("poisoned_doors", ()), ("wc_corrupt", (7, 7, 3)), ("lighthouse", ())])
def test_unroll_returns_the_state_that_stepping_reaches(task, obs_shape):
    """What a demonstration batch hands to the next one is the recurrent state after its last step."""
    torch.manual_seed(0)
    model = build_model(task, 4 if task != "lighthouse" else 6400, 7 if task == "poisoned_doors" else 3)
    obs = torch.randint(0, 4, (9, 3, *obs_shape))
    starts = torch.rand(9, 3) < 0.2
    state = torch.randn_like(model.initial_state(3))
    *_, final = model.unroll(obs, starts, state, return_state=True)
    s = state
    for t in range(9):
        *_, s = model.step(obs[t], s, starts[t])
    torch.testing.assert_close(final, s, atol=1e-5, rtol=1e-5)
    assert not final.requires_grad


# ---- losses -----------------------------------------------------------------------------------------
def test_advisor_demo_loss_is_weighted_ce_with_a_detached_aux_weight_and_no_rl_term():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(8, 5, generator=g, requires_grad=True)
    aux = torch.randn(8, 5, generator=g, requires_grad=True)
    expert = torch.randint(0, 5, (8,), generator=g)
    loss, parts = compose_demo_loss("advisor", logits, aux, expert, alpha=3.0)
    ce_aux = cross_entropy(aux, expert)
    w = torch.exp(-3.0 * ce_aux).detach()
    torch.testing.assert_close(parts["weight"], w)
    torch.testing.assert_close(loss, (w * cross_entropy(logits, expert)).mean() + ce_aux.mean())
    loss.backward()
    # the aux head gets only its own imitation gradient: none flows through the weight
    aux_only = aux.detach().clone().requires_grad_(True)
    cross_entropy(aux_only, expert).mean().backward()
    torch.testing.assert_close(aux.grad, aux_only.grad)
    il_loss, il_parts = compose_demo_loss("il", logits, aux, expert, alpha=3.0)
    torch.testing.assert_close(il_loss, cross_entropy(logits, expert).mean())
    with pytest.raises(ValueError, match="allowed: il, advisor"):
        compose_demo_loss("rl", logits, aux, expert, alpha=3.0)


def test_a_demo_update_trains_the_actors_and_never_the_critic():
    torch.manual_seed(0)
    d = demos.generate("poisoned_doors", 400, max_steps=100)
    model = build_model("poisoned_doors", 4, 7)
    before = copy.deepcopy(model.state_dict())
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    stats = demo_update(model, optimizer, DemoStreams(d, 2, 25, np.random.default_rng(0), model.initial_state),
                        "advisor", 3, alpha=4.0, max_grad_norm=0.5)
    after = model.state_dict()
    assert torch.equal(after["critic.weight"], before["critic.weight"])  # no RL term, no value loss on demos
    assert not torch.equal(after["actor.weight"], before["actor.weight"])
    assert not torch.equal(after["aux_actor.weight"], before["aux_actor.weight"])  # ADV^demo trains the aux head
    assert 0.0 < stats["demo_weight_mean"] < 1.0


# ---- GAIL --------------------------------------------------------------------------------------------
def test_masked_gru_is_grucell_with_resets():
    torch.manual_seed(0)
    cell = nn.GRUCell(5, 4)
    x = torch.randn(7, 3, 5, requires_grad=True)
    h0 = torch.randn(3, 4)
    keep = (torch.rand(7, 3, 1) > 0.3).float()
    h, ref = h0, []
    for t in range(7):
        h = cell(x[t], h * keep[t])
        ref.append(h)
    ref = torch.stack(ref)
    out = masked_gru(cell, x, h0, keep)
    torch.testing.assert_close(out, ref)
    weights = torch.randn(ref.shape)  # a loss that weighs every output differently
    leaves = [x, *cell.parameters()]
    for g_out, g_ref in zip(torch.autograd.grad((out * weights).sum(), leaves),
                            torch.autograd.grad((ref * weights).sum(), leaves)):
        torch.testing.assert_close(g_out, g_ref)


def test_masked_gru_gradients_are_exact():
    from coopnav_advisor.ppo.recurrence import masked_gru as recurrence_gru

    g = torch.Generator().manual_seed(4)
    T, B, H = 6, 3, 2
    gi = torch.randn(T, B, 3 * H, dtype=torch.double, generator=g, requires_grad=True)
    h0 = torch.randn(B, H, dtype=torch.double, generator=g, requires_grad=True)
    keep = (torch.rand(T, B, 1, generator=g) > 0.3).double()
    keep[0, 0] = 0.0
    weight = torch.randn(3 * H, H, dtype=torch.double, generator=g, requires_grad=True)
    bias = torch.randn(3 * H, dtype=torch.double, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(recurrence_gru, (gi, h0, keep, weight, bias))
    with pytest.raises(ValueError, match="keep"):
        recurrence_gru(gi, h0, keep[:, :, 0], weight, bias)


@pytest.mark.parametrize("task,T,B", [("poisoned_doors", 6, 4), ("lc_once_switch", 6, 4), ("wc_corrupt", 20, 16)])
def test_discriminator_encodes_as_a_grucell_over_its_embeddings(task, T, B):
    """The input projection by tables (PoisonedDoors; the actions; a crossing's distinct cell
    contents from 256 steps on, else the dense product) is nn.GRUCell's, values and gradients
    (in double precision: the tables sum the embeddings' gradients in another order)."""
    probe = make_batched(task, 1)
    torch.manual_seed(1)
    disc = Discriminator(task, probe.observation_size, probe.num_actions).double()
    nn.init.normal_(disc.start_state)
    obs = torch.from_numpy(np.stack([make_batched(task, B, seed=t).reset() for t in range(T)]))
    actions = torch.randint(0, probe.num_actions, (T, B))
    starts = torch.rand(T, B) < 0.3
    h, ref = disc.start_state.expand(B, -1), []
    for t, x in enumerate(disc.embed(obs, actions)):
        h = disc.rnn(x, torch.where(starts[t, :, None], 0.0, h))
        ref.append(h)
    ref = torch.stack(ref)
    embedded = []  # what encode embeds: whole views (dense) or the distinct contents (U, 3)
    disc.obs_embed.register_forward_hook(lambda module, args, result: embedded.append(args[0].shape[1:]))
    out = disc.encode(obs, actions, starts)
    torch.testing.assert_close(out, ref)
    if disc.cells:
        assert embedded == [(3,) if T * B >= 256 else (7, 7, 3)]
    weights = torch.randn(ref.shape, dtype=ref.dtype)
    leaves = list(disc.parameters())
    for g_out, g_ref in zip(torch.autograd.grad((out * weights).sum(), leaves, allow_unused=True),
                            torch.autograd.grad((ref * weights).sum(), leaves, allow_unused=True)):
        assert (g_out is None) == (g_ref is None)  # the classifier takes no part in encode
        if g_out is not None:
            torch.testing.assert_close(g_out, g_ref)


def test_gail_reward_is_the_discriminators_logit_over_the_running_return_std():
    torch.manual_seed(0)
    disc = Discriminator("poisoned_doors", 4, 7)
    obs, actions = torch.randint(0, 4, (6, 3)), torch.randint(0, 7, (6, 3))
    starts = torch.zeros(6, 3, dtype=torch.bool)
    starts[0] = True
    rms = RunningMeanStd()
    rms.var = 4.0
    torch.testing.assert_close(gail_rewards(disc, obs, actions, starts, rms),
                               disc(obs, actions, starts).detach() / (2.0 + 1e-8))


def test_running_mean_std_is_stable_baselines3s():
    rms = RunningMeanStd()
    data = [np.random.default_rng(k).normal(k, 1 + k, size=10 * (k + 1)) for k in range(3)]
    for x in data:
        rms.update(x)
    # prior: 1e-4 samples of mean 0 and variance 1, then the parallel update (exact pooled moments)
    allx, prior = np.concatenate(data), 1e-4
    n = prior + allx.size
    mean = allx.sum() / n
    var = (prior * (1.0 + mean**2) + ((allx - mean) ** 2).sum()) / n
    assert rms.count == pytest.approx(n) and rms.mean == pytest.approx(mean) and rms.var == pytest.approx(var)


def test_gradient_penalty_takes_the_released_norm_over_dim_1():
    """With a linear classifier the gradient is its weight at every (t, n): the released code's norm
    over dim 1 (the N sequences) is sqrt(N) |w_h| per (t, h)."""
    disc = Discriminator("poisoned_doors", 4, 7, rnn_size=3)
    disc.classifier = nn.Linear(3, 1)
    with torch.no_grad():
        disc.classifier.weight.copy_(torch.tensor([[0.5, -1.0, 2.0]]))
    e, p = torch.randn(4, 5, 3), torch.randn(4, 5, 3)
    expected = ((5**0.5 * torch.tensor([0.5, 1.0, 2.0]) - 1) ** 2).mean()
    torch.testing.assert_close(gradient_penalty(disc, e, p), expected)


def test_gradient_penalty_matches_the_released_formula_and_stays_finite_where_the_gradient_is_zero():
    """Against the released expression on a (T, N, H) gradient, ``grad.norm(2, dim=1)``, on the
    default classifier; and where dD/dmix is 0 (a zero last layer) the penalty is 1 and its
    gradient finite, as the norm's is (sqrt of a sum of squares would give NaN there)."""
    torch.manual_seed(0)
    disc = Discriminator("poisoned_doors", 4, 7, rnn_size=16)
    e, p = torch.randn(6, 5, 16), torch.randn(6, 5, 16)
    torch.manual_seed(1)
    ours = gradient_penalty(disc, e, p)
    torch.manual_seed(1)  # the same mixing weights
    a = torch.rand(6, 5, 1).expand_as(e)
    mix = (a * e + (1 - a) * p).requires_grad_(True)
    out = disc.classifier(mix)
    (grad,) = torch.autograd.grad(out, mix, torch.ones_like(out), create_graph=True)
    torch.testing.assert_close(ours, (grad.norm(2, dim=1) - 1).pow(2).mean())
    with torch.no_grad():
        disc.classifier[-1].weight.zero_()
    penalty = gradient_penalty(disc, e, p)
    penalty.backward()
    assert penalty.item() == 1.0
    assert all(torch.isfinite(q.grad).all() for q in disc.classifier.parameters() if q.grad is not None)


def _gail_rollout(tmp_path):
    """A model, discriminator, optimizer and rollout as a GAIL run has them."""
    cfg = _cfg(tmp_path, "gail").resolved()
    d, _ = demos_module.run_demos(cfg)
    torch.set_num_threads(cfg.torch_threads)  # as train() does: small ops on one thread
    torch.manual_seed(0)
    model = build_model("poisoned_doors", 4, 7)
    disc = Discriminator("poisoned_doors", 4, 7)
    optimizer = torch.optim.Adam([*model.parameters(), *disc.parameters()], lr=1e-3)
    collector = RolloutCollector(make_batched("poisoned_doors", 4, seed=0), model, np.random.default_rng(0))
    rollout = collector.collect(25, [0.0] * 25)
    return cfg, d, model, disc, optimizer, rollout


def _settings():
    return update_module.UpdateSettings(epochs=4, num_minibatches=2, clip=0.1, ent_coef=0.01, vf_coef=0.5,
                                        max_grad_norm=0.5, alpha=4.0, static_weight=None, clip_value_loss=True,
                                        norm_adv=True, adv_norm_scope="rollout")


def test_gail_ignores_the_env_reward(tmp_path):
    cfg, d, model, disc, optimizer, rollout = _gail_rollout(tmp_path)
    stage = plan("gail", 400, steps_per_rollout=100)[1]
    results = []
    for rewards in (rollout.rewards, torch.randn_like(rollout.rewards) * 100):
        m, dd, opt, r = copy.deepcopy(model), copy.deepcopy(disc), None, copy.copy(rollout)
        opt = torch.optim.Adam([*m.parameters(), *dd.parameters()], lr=1e-3)
        r.rewards = rewards
        torch.manual_seed(1)
        rms = RunningMeanStd()
        gail_module.gail_update(m, dd, opt, r, DemoStreams(d, 2, 25, np.random.default_rng(0)), stage, _settings(),
                                rms, 0.99, 1.0)
        results.append((m.state_dict(), dd.state_dict(), rms.state()))
    for name, tensor in results[0][0].items():
        assert torch.equal(tensor, results[1][0][name]), name
    assert results[0][2] == results[1][2]
    # 4 PPO epochs x 2 minibatches update the return statistics, each with T x b returns (the last row 0)
    assert results[0][2][2] == pytest.approx(1e-4 + 8 * 25 * 2)


def test_gail_rewards_reuse_the_discriminator_losss_logits_as_a_fresh_forward_would_give(tmp_path, monkeypatch):
    """Where the discriminator trains in the same minibatch, the PPO part takes its rewards from
    the logits the discriminator loss computed, at the same parameters: the update is the one that
    runs the discriminator again for them."""
    cfg, d, model, disc, optimizer, rollout = _gail_rollout(tmp_path)
    stage = plan("gail", 400, steps_per_rollout=100)[1]
    assert stage.discriminator_epochs > 0 and stage.loss != "none"
    reused = []
    real_ppo_loss = gail_module._ppo_loss

    def fresh_forward(*args):
        *rest, agent_logits = args
        reused.append(agent_logits is not None)
        return real_ppo_loss(*rest)  # without the logits: the discriminator runs again

    results = []
    for patched in (False, True):
        if patched:
            monkeypatch.setattr(gail_module, "_ppo_loss", fresh_forward)
        m, dd = copy.deepcopy(model), copy.deepcopy(disc)
        opt = torch.optim.Adam([*m.parameters(), *dd.parameters()], lr=1e-3)
        torch.manual_seed(1)
        rms = RunningMeanStd()
        stats = gail_module.gail_update(m, dd, opt, copy.copy(rollout), DemoStreams(d, 2, 25, np.random.default_rng(0)),
                                        stage, _settings(), rms, 0.99, 1.0)
        results.append((m.state_dict(), dd.state_dict(), rms.state(), stats))
    assert reused == [True] * 8  # 4 PPO epochs x 2 minibatches, each with the discriminator's logits
    for ours, fresh in zip(results[0][:2], results[1][:2]):
        for name, tensor in ours.items():
            torch.testing.assert_close(tensor, fresh[name], msg=name)
    assert results[0][2] == pytest.approx(results[1][2])
    assert results[0][3]["discriminator_reward"] == pytest.approx(results[1][3]["discriminator_reward"])


def test_gail_warmup_trains_the_discriminator_alone_then_both(tmp_path, monkeypatch):
    calls = {"disc": [], "ppo": []}
    real_disc, real_ppo = gail_module._discriminator_loss_and_agent_logits, gail_module._ppo_loss
    monkeypatch.setattr(gail_module, "_discriminator_loss_and_agent_logits",
                        lambda *a, **k: (calls["disc"].append(1), real_disc(*a, **k))[1])
    monkeypatch.setattr(gail_module, "_ppo_loss", lambda *a, **k: (calls["ppo"].append(1), real_ppo(*a, **k))[1])
    per_rollout = []
    real_update = ppo_module.gail_update

    def spy(model, *a, **k):
        actor = model.actor.weight.detach().clone()
        n_disc, n_ppo = len(calls["disc"]), len(calls["ppo"])
        out = real_update(model, *a, **k)
        per_rollout.append((len(calls["disc"]) - n_disc, len(calls["ppo"]) - n_ppo,
                            torch.equal(actor, model.actor.weight.detach())))
        return out

    monkeypatch.setattr(ppo_module, "gail_update", spy)
    train(_cfg(tmp_path, "gail", total_steps=320, rollout_steps=8))  # warm-up: a tenth of the run, one rollout here
    assert per_rollout[0] == (100 * 2, 0, True)  # warm-up: 100 discriminator epochs, the policy untouched
    assert per_rollout[1:] == [(5 * 2, 4 * 2, False)] * 9  # then 5 discriminator and 4 PPO epochs
    rows = _rows(tmp_path / "poisoned_doors-gail-s0" / "metrics.csv")
    assert [r["stage"] for r in rows] == ["discriminator"] + ["gail"] * 9
    assert rows[0]["policy_loss"] == "" and rows[1]["policy_loss"] != "" and rows[0]["discriminator_loss"] != ""
    assert {r["clip"] for r in rows[1:]} == {"0.1"}  # GAILPPO's clip is not decayed


def test_gail_resume_restores_the_discriminator(tmp_path, monkeypatch):
    cfg = _cfg(tmp_path, "gail", total_steps=320, rollout_steps=8, eval_every=160)
    real = kill_at_call(monkeypatch, ppo_module, "gail_update", 7)
    with pytest.raises(KeyboardInterrupt):
        train(cfg)
    monkeypatch.setattr(ppo_module, "gail_update", real)
    saved, _ = checkpoint.load_checkpoint(tmp_path / cfg.resolved().name / "checkpoints" / "last.pt")
    restored = {}
    real_restore = ppo_module._restore

    def spy(run, model, optimizer, rng, extras):
        counters = real_restore(run, model, optimizer, rng, extras)
        restored["disc"] = copy.deepcopy(extras.discriminator.state_dict())
        restored["rms"] = extras.returns_rms.state()
        return counters

    monkeypatch.setattr(ppo_module, "_restore", spy)
    summary = resume(tmp_path / cfg.resolved().name, progress=False)
    for name, tensor in saved["extras"]["discriminator"].items():
        assert torch.equal(restored["disc"][name], tensor)
    assert restored["rms"] == saved["extras"]["returns_rms"] and summary["steps"] == 320


# ---- smoke runs ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", NEW)
def test_smoke_run_on_a_crossing_task(tmp_path, method):
    cfg = TrainConfig(task="wc_corrupt", method=method, total_steps=96, num_envs=4, rollout_steps=8,
                      num_minibatches=2, epochs=2, max_steps=24, eval_every=48, eval_episodes=3,
                      out_dir=str(tmp_path), progress=False)
    summary = train(cfg)
    assert summary["steps"] == 96 and 0.0 <= summary["mean_return"] <= 1.0
    rows = _rows(tmp_path / f"wc_corrupt-{method}-s0" / "metrics.csv")
    stages = plan(method, 96, epochs=2, num_minibatches=2, steps_per_rollout=32)
    assert [r["stage"] for r in rows] == [stages[stage_index(stages, 32 * k)[0]].label for k in range(3)]
    assert rows[0]["stage"] != rows[-1]["stage"] or len(stages) == 1
    if method in ("bc_demo", "bc_demo_ppo", "advisor_demo_ppo", "gail"):
        assert summary["demo_steps"] >= 96


def test_bc_tf1_stage_executes_the_experts_actions_then_the_students(tmp_path):
    train(_cfg(tmp_path, "bc_tf1_then_advisor"))  # 2 rollouts in each stage
    rows = _rows(tmp_path / "poisoned_doors-bc_tf1_then_advisor-s0" / "metrics.csv")
    assert [(r["stage"], float(r["teacher_forcing"])) for r in rows] == [("il", 1.0)] * 2 + [("advisor", 0.0)] * 2
    assert all(float(r["mean_reward"]) == 2.0 for r in rows[:2])  # the expert always opens the good door
    assert all(float(r["aux_loss"]) > 0 for r in rows)  # the auxiliary head learns in both stages
