"""The MiniGrid model (appendix A.8) and PPO / routine runs on the crossing tasks: smoke runs, CLI, checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from coopnav_advisor.grid import CROSSING_TASKS
from coopnav_advisor.grid.crossing import LIGHTS_OUT, OBS_VOCAB, BatchedCrossing
from coopnav_advisor.ppo import TrainConfig, load_checkpoint, train
from coopnav_advisor.experiments import minigrid_report
from coopnav_advisor.ppo.cli import config_from_args, main
from coopnav_advisor.ppo.minigrid_model import MAX_CONTENTS, MiniGridActorCritic
from coopnav_advisor.ppo.models import build_model
from coopnav_advisor.ppo.recurrence import masked_lstm


def _obs(*lead, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.stack([torch.randint(0, v, (*lead, 7, 7), generator=g) for v in OBS_VOCAB], -1)


def test_model_shapes_and_structure():
    model = build_model("lc_once_switch", 0, 4)
    assert isinstance(model, MiniGridActorCritic)
    assert model.embed.weight.shape == (sum(OBS_VOCAB), 8)  # type, colour, state tables of 8
    assert model.lstm.input_size == 7 * 7 * 24 and model.lstm.hidden_size == 128 and model.lstm.num_layers == 1
    assert [m.out_features for m in (model.actor, model.aux_actor, model.critic)] == [4, 4, 1]
    state = model.initial_state(5)
    logits, aux, value, state2 = model.step(_obs(5), state, torch.ones(5, dtype=torch.bool))
    assert logits.shape == aux.shape == (5, 4) and value.shape == (5,) and state2.shape == (5, 256)


def test_lights_out_has_its_own_embedding_rows():
    model = MiniGridActorCritic(4)
    dark = torch.tensor(LIGHTS_OUT).expand(1, 7, 7, 3)
    unseen = torch.zeros(1, 7, 7, 3, dtype=torch.long)  # MiniGrid's "unseen" cells
    rows_dark = (dark + model.offsets).unique()
    rows_unseen = (unseen + model.offsets).unique()
    assert len(set(rows_dark.tolist()) & set(rows_unseen.tolist())) == 0
    assert not torch.allclose(model.encode(dark), model.encode(unseen))


def test_unroll_equals_stepping_with_resets():
    torch.manual_seed(0)
    model = MiniGridActorCritic(3)
    T, B = 30, 6
    obs = _obs(T, B)
    starts = torch.rand(T, B) < 0.15
    starts[0, 0] = True
    state0 = torch.randn(B, 256) * 0.5
    logits, aux, value = model.unroll(obs, starts, state0)
    state = state0
    for t in range(T):
        lt, at, vt, state = model.step(obs[t], state, starts[t])
        torch.testing.assert_close(logits[t], lt, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(aux[t], at, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(value[t], vt, atol=1e-5, rtol=1e-5)
    # gradients flow to every parameter
    (logits.sum() + aux.sum() + value.sum()).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())


def test_unroll_equals_stepping_on_crossing_rollouts():
    """The update's path (per-content input table, T x B >= 256) against the rollout's, on real views."""
    torch.manual_seed(4)
    model = MiniGridActorCritic(3)
    env = BatchedCrossing.from_task("wc_corrupt", 8, seed=1)
    rng = np.random.default_rng(0)
    obs, starts = [env.reset()], [np.ones(8, dtype=bool)]
    for _ in range(39):
        _, _, term, trunc, _ = env.step(rng.choice(3, 8, p=[0.2, 0.2, 0.6]))
        obs.append(env.reset_done(term | trunc))
        starts.append(term | trunc)
    obs, starts = torch.from_numpy(np.stack(obs)), torch.from_numpy(np.stack(starts))
    state = model.initial_state(8)
    logits, _, value = model.unroll(obs, starts, state)
    for t in range(40):
        lt, _, vt, state = model.step(obs[t], state, starts[t])
        torch.testing.assert_close(logits[t], lt, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(value[t], vt, atol=1e-5, rtol=1e-5)


def test_masked_lstm_rejects_ambiguous_shapes():
    xw, h = torch.zeros(5, 4, 16), torch.zeros(4, 4)
    with pytest.raises(ValueError, match="keep must be"):  # (T, B) would broadcast over the hidden units
        masked_lstm(xw, h, h, torch.ones(5, 4), torch.zeros(16, 4))
    with pytest.raises(ValueError, match="xw must be"):  # 4H of xw disagrees with weight_hh
        masked_lstm(xw, h, h, torch.ones(5, 4, 1), torch.zeros(12, 4))
    with pytest.raises(ValueError, match="xw must be"):  # weight_hh is not (4H, H)
        masked_lstm(xw, h, h, torch.ones(5, 4, 1), torch.zeros(16, 5))
    with pytest.raises(ValueError, match="h0 and c0"):
        masked_lstm(xw, torch.zeros(3, 4), h, torch.ones(5, 4, 1), torch.zeros(16, 4))


def test_masked_lstm_gradients_are_exact():
    g = torch.Generator().manual_seed(3)
    T, B, H = 7, 3, 2
    xw = torch.randn(T, B, 4 * H, dtype=torch.double, generator=g, requires_grad=True)
    h0, c0 = (torch.randn(B, H, dtype=torch.double, generator=g, requires_grad=True) for _ in range(2))
    keep = (torch.rand(T, B, 1, generator=g) > 0.3).double()
    keep[0, 0] = 0.0  # a reset at the first step cuts the gradient to h0 and c0
    weight_hh = torch.randn(4 * H, H, dtype=torch.double, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(masked_lstm, (xw, h0, c0, keep, weight_hh))


def test_masked_lstm_matches_nn_lstm_with_resets():
    """Values and parameter gradients equal nn.LSTM's, run episode segment by episode segment."""
    torch.manual_seed(1)
    lstm = torch.nn.LSTM(5, 4)
    T, B = 12, 3
    x = torch.randn(T, B, 5)
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[4, 0] = starts[9, 0] = starts[1, 2] = True
    h0, c0 = torch.randn(B, 4), torch.randn(B, 4)
    xw = x @ lstm.weight_ih_l0.t() + lstm.bias_ih_l0 + lstm.bias_hh_l0
    out = masked_lstm(xw, h0, c0, (~starts).float().unsqueeze(-1), lstm.weight_hh_l0)
    out.pow(2).sum().backward()
    ours = [p.grad.clone() for p in lstm.parameters()]
    lstm.zero_grad()
    reference = torch.zeros(T, B, 4)
    for b in range(B):
        bounds = [0, *starts[:, b].nonzero().squeeze(-1).tolist(), T]
        for k, (t0, t1) in enumerate(zip(bounds[:-1], bounds[1:])):
            if t0 == t1:
                continue
            state = (h0[b], c0[b]) if k == 0 and not starts[0, b] else (torch.zeros(4), torch.zeros(4))
            seg, _ = lstm(x[t0:t1, b], tuple(s[None].contiguous() for s in state))
            reference[t0:t1, b] = seg
    reference.pow(2).sum().backward()
    torch.testing.assert_close(out, reference.detach())
    for got, want in zip(ours, (p.grad for p in lstm.parameters())):
        torch.testing.assert_close(got, want)


@pytest.mark.parametrize("few_contents", [True, False])
def test_input_projection_equals_the_dense_layer(few_contents):
    torch.manual_seed(2)
    model = MiniGridActorCritic(3)
    if few_contents:  # a crossing-like observation: 5 distinct cell contents, the per-content path
        palette = torch.tensor([[0, 0, 0], [1, 0, 0], [2, 5, 0], [9, 0, 0], [8, 1, 0]])
        obs = palette[torch.randint(0, 5, (300, 7, 7))]  # a batch large enough for it
    else:  # every content possible: the dense path
        obs = _obs(300)
    lstm = model.lstm
    dense = model.encode(obs) @ lstm.weight_ih_l0.t() + lstm.bias_ih_l0 + lstm.bias_hh_l0
    embedded = []  # the shapes embedded: whole observations (dense) or distinct contents (U, 3)
    model.embed.register_forward_hook(lambda module, args, out: embedded.append(tuple(args[0].shape)))
    torch.testing.assert_close(model.input_projection(obs), dense, atol=1e-5, rtol=1e-5)
    assert embedded[-1][1:] == ((3,) if few_contents else (7, 7, 3))  # the path this case is meant to test
    weights = torch.randn(300, dense.shape[1])
    (dense * weights).sum().backward()
    want = [p.grad.clone() for p in (model.embed.weight, lstm.weight_ih_l0, lstm.bias_ih_l0)]
    model.zero_grad()
    (model.input_projection(obs) * weights).sum().backward()
    for got, w in zip((model.embed.weight.grad, lstm.weight_ih_l0.grad, lstm.bias_ih_l0.grad), want):
        torch.testing.assert_close(got, w, atol=1e-4, rtol=1e-4)


def test_acting_uses_the_folded_table_and_rebuilds_it_when_the_weights_change():
    torch.manual_seed(3)
    model = MiniGridActorCritic(3)
    obs = _obs(40)
    lstm = model.lstm

    def dense():
        return model.encode(obs) @ lstm.weight_ih_l0.t() + lstm.bias_ih_l0 + lstm.bias_hh_l0

    with torch.no_grad():
        torch.testing.assert_close(model.input_projection(obs), dense(), atol=1e-5, rtol=1e-5)
        first = model._folded
        model.input_projection(obs)
        assert model._folded is first  # the same parameters: the cached table
    # an update: a forward with gradient (not by the table, which it drops), then an optimiser
    # step; the fused Adam moves the weights without bumping their version counters
    optimizer = torch.optim.Adam(model.parameters(), lr=0.1, fused=True)
    model.input_projection(obs).pow(2).sum().backward()
    assert model._folded is None
    optimizer.step()
    with torch.no_grad():
        torch.testing.assert_close(model.input_projection(obs), dense(), atol=1e-5, rtol=1e-5)
        assert model._folded is not first
        second = model._folded
        other = MiniGridActorCritic(3)
        model.load_state_dict(other.state_dict())  # an in-place copy, as a resumed run's
        torch.testing.assert_close(model.input_projection(obs), dense(), atol=1e-5, rtol=1e-5)
        assert model._folded is not second


def test_acting_by_cell_contents_grows_its_vocabulary_and_falls_back_beyond_it():
    torch.manual_seed(4)
    model = MiniGridActorCritic(3)
    lstm = model.lstm
    palette = torch.tensor([[0, 0, 0], [1, 0, 0], [2, 5, 0], [9, 0, 0], [8, 1, 0], list(LIGHTS_OUT)])

    def dense(obs):
        return model.encode(obs) @ lstm.weight_ih_l0.t() + lstm.bias_ih_l0 + lstm.bias_hh_l0

    with torch.no_grad():
        few = palette[torch.randint(0, 4, (20, 7, 7))]  # four contents
        torch.testing.assert_close(model.input_projection(few), dense(few), atol=1e-5, rtol=1e-5)
        assert len(model._contents) == 4 and model._content[1].shape == (49 * 4, 4 * model.hidden)
        table = model._content[1]
        model.input_projection(few)
        assert model._content[1] is table  # nothing new, the same parameters: the cached table
        more = palette[torch.randint(0, 6, (20, 7, 7))]  # two contents more: the table grows
        torch.testing.assert_close(model.input_projection(more), dense(more), atol=1e-5, rtol=1e-5)
        assert len(model._contents) == 6
        torch.testing.assert_close(model.input_projection(few), dense(few), atol=1e-5, rtol=1e-5)
        many = _obs(20)  # random contents, hundreds of them: the 147 rows of the folded table
        torch.testing.assert_close(model.input_projection(many), dense(many), atol=1e-5, rtol=1e-5)
        assert len(model._contents) == 6 < MAX_CONTENTS
    optimizer = torch.optim.Adam(model.parameters(), lr=0.1, fused=True)  # an update moves the weights
    model.input_projection(more).pow(2).sum().backward()
    optimizer.step()
    with torch.no_grad():
        torch.testing.assert_close(model.input_projection(more), dense(more), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("contents", [MAX_CONTENTS, MAX_CONTENTS + 1])
def test_acting_folds_at_most_max_contents(contents):
    torch.manual_seed(5)
    model = MiniGridActorCritic(3)
    codes = torch.randperm(OBS_VOCAB[0] * OBS_VOCAB[1] * OBS_VOCAB[2])[:contents]
    palette = torch.stack([codes // (OBS_VOCAB[1] * OBS_VOCAB[2]), codes // OBS_VOCAB[2] % OBS_VOCAB[1],
                           codes % OBS_VOCAB[2]], -1)
    obs = palette[torch.arange(20 * 49) % contents].view(20, 7, 7, 3)  # every content present
    lstm = model.lstm
    with torch.no_grad():
        dense = model.encode(obs) @ lstm.weight_ih_l0.t() + lstm.bias_ih_l0 + lstm.bias_hh_l0
        torch.testing.assert_close(model.input_projection(obs), dense, atol=1e-5, rtol=1e-5)
    folded = contents <= MAX_CONTENTS
    assert len(model._contents) == (contents if folded else 0) and (model._content is not None) == folded


def _tiny(task: str, method: str, tmp_path, **kw) -> TrainConfig:
    return TrainConfig(task=task, method=method, total_steps=64, num_envs=4, rollout_steps=8, num_minibatches=2,
                       epochs=1, max_steps=24, eval_every=32, eval_episodes=3, out_dir=str(tmp_path),
                       progress=False, **kw)


@pytest.mark.parametrize("task", list(CROSSING_TASKS))
def test_smoke_run_every_task(task, tmp_path):
    summary = train(_tiny(task, "advisor", tmp_path))
    assert summary["steps"] == 64 and 0.0 <= summary["mean_return"] <= 1.0
    run = tmp_path / f"{task}-advisor-s0"
    assert json.loads((run / "config.json").read_text())["max_steps"] == 24
    model, cfg = load_checkpoint(run / "checkpoints" / "final.pt")
    assert isinstance(model, MiniGridActorCritic) and cfg.task == task
    assert model.num_actions == (4 if CROSSING_TASKS[task]["switch"] else 3)


def test_report_table_and_plot(tmp_path):
    runs, results = tmp_path / "runs", tmp_path / "results"
    for method, seed in (("advisor", 0), ("advisor", 1), ("ppo", 0)):
        cfg = _tiny("lc_once_switch", method, runs)
        cfg.seed, cfg.max_steps = seed, 4  # short episodes, so that the training curves have points
        train(cfg)
    table = minigrid_report.report(str(runs), str(results))
    rows = [line for line in table.splitlines() if line.startswith("| lc_once_switch")]
    assert [row.split(" | ")[1:3] for row in rows] == [["advisor", "2"], ["ppo", "1"]]
    assert "| 0.8 |" in rows[0]  # the paper's value beside ours
    assert (results / "learning_curves.png").stat().st_size > 10_000
    grid, curves = minigrid_report._smoothed_curves(minigrid_report.collect(str(runs), str(results))[:2])
    assert curves.shape == (2, 200) and np.isfinite(curves).all()
    assert (results / "runs" / "lc_once_switch-advisor-s1" / "summary.json").is_file()


def test_smoothed_curve_is_a_running_mean_over_the_window():
    metrics = [{"step": str(s), "mean_reward": str(r)} for s, r in ((10, 0.0), (20, 1.0), (30, 1.0))]
    grid, curves = minigrid_report._smoothed_curves([{"metrics": metrics}], window=15, points=3)
    np.testing.assert_allclose(grid, [10, 20, 30])
    np.testing.assert_allclose(curves[0], [0.0, 0.5, 1.0])  # (0), (0 + 1) / 2, (1 + 1) / 2
    # a shorter run (its last update without a finished episode) is NaN past its end, and does
    # not cut the longer one short
    short = [{"step": "10", "mean_reward": "0.5"}, {"step": "20", "mean_reward": ""}]
    grid, curves = minigrid_report._smoothed_curves([{"metrics": metrics}, {"metrics": short}], window=15, points=3)
    np.testing.assert_allclose(grid, [10, 20, 30])
    np.testing.assert_allclose(curves[1], [0.5, 0.5, np.nan])


@pytest.mark.parametrize("method", ["ppo", "bc", "dagger", "bc_then_ppo", "bc_tf1"])
def test_smoke_run_methods(method, tmp_path):
    summary = train(_tiny("wc_corrupt", method, tmp_path))
    assert summary["method"] == method and np.isfinite(summary["mean_return"])


def test_cli_and_defaults(tmp_path, capsys):
    cfg = config_from_args(["--task", "lc_once_switch", "--method", "advisor"])
    assert cfg.max_steps == 4 * 15**2 and cfg.lr > 0 and cfg.alpha > 0
    assert config_from_args(["--task", "wc_corrupt"]).max_steps == 4 * 25**2
    main(["--task", "lc_faulty_switch", "--method", "advisor", "--total-steps", "32", "--num-envs", "2",
          "--rollout-steps", "16", "--num-minibatches", "1", "--epochs", "1", "--eval-every", "0",
          "--eval-episodes", "2", "--max-steps", "20", "--out-dir", str(tmp_path), "--progress", "false"])
    assert json.loads(capsys.readouterr().out)["task"] == "lc_faulty_switch"
    with pytest.raises(SystemExit):
        config_from_args(["--task", "lava_crossing"])


@pytest.mark.slow
def test_advisor_learns_to_use_the_once_switch(tmp_path):
    """ADVISOR on LC Once Switch (S15N7) reaches the goal within 200k steps (about 4 minutes here;
    the seed-0 run reached 0.22 mean reward at 200k), where imitation alone cannot: the expert
    never uses the switch."""
    summary = train(TrainConfig(task="lc_once_switch", method="advisor", total_steps=200_000, eval_every=0,
                                eval_episodes=50, out_dir=str(tmp_path), progress=False))
    assert summary["mean_return"] > 0.05 and summary["success_rate"] > 0.1
