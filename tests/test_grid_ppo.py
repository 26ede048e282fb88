"""PPO and the training routines on the grid tasks: schedules, loss composition, runs, CLI."""

import csv
import json

import numpy as np
import pytest
import torch

from coopnav_advisor.checkpoint import CheckpointError
from coopnav_advisor.losses import cross_entropy
from coopnav_advisor.ppo import TrainConfig, compose_policy_loss, load_checkpoint, stage_at, train
from coopnav_advisor.ppo.cli import config_from_args
from coopnav_advisor.ppo.models import LSTMActorCritic, OneHotLinearActorCritic
from coopnav_advisor.ppo.routines import METHODS, entropy, plan, ppo_surrogate, stage_index


# ---------------------------------------------------------------- schedules --------------------
def test_schedules():
    assert stage_at("ppo", 0.3).loss == "rl" and stage_at("bc", 0.3).teacher_forcing == 0.0
    assert stage_at("bc_tf1", 0.9).teacher_forcing == 1.0
    assert [stage_at("dagger", p, 0.5).teacher_forcing for p in (0.0, 0.25, 0.5, 0.9)] == [1.0, 0.5, 0.0, 0.0]
    assert stage_at("dagger", 0.9).loss == "il"
    assert [stage_at("bc_then_ppo", p, 0.4).loss for p in (0.1, 0.39, 0.4, 0.8)] == ["il", "il", "rl", "rl"]
    assert stage_at("dagger_then_ppo", 0.2, 0.4).teacher_forcing == pytest.approx(0.5)
    assert stage_at("dagger_then_ppo", 0.6, 0.4) == stage_at("ppo", 0.6)
    first, second = stage_at("dagger_then_advisor", 0.1), stage_at("dagger_then_advisor", 0.6)
    assert (first.loss, first.train_aux, first.uses_rl) == ("il", True, False)
    assert (second.loss, second.teacher_forcing, second.train_aux) == ("advisor", 0.0, True)
    assert stage_at("bc_ppo", 0.5).loss == "static"
    # every RL stage runs on-policy (teacher forcing 0)
    for m in METHODS:
        for p in np.linspace(0, 0.99, 23):
            s = stage_at(m, p)
            assert not (s.uses_rl and s.teacher_forcing > 0)
    with pytest.raises(ValueError, match="allowed: ppo, bc"):
        stage_at("sac", 0.1)
    with pytest.raises(ValueError, match="stage_split"):
        stage_at("bc_then_ppo", 0.1, 1.0)


# ---------------------------------------------------------------- loss composition -------------
def _batch(n=6, a=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(n, a, generator=g, requires_grad=True)
    aux = torch.randn(n, a, generator=g, requires_grad=True)
    teacher = torch.randint(0, a, (n,), generator=g)
    actions = torch.randint(0, a, (n,), generator=g)
    old = torch.log_softmax(torch.randn(n, a, generator=g), -1).gather(-1, actions[:, None]).squeeze(-1)
    adv = torch.randn(n, generator=g)
    return logits, aux, teacher, actions, old, adv


KW = dict(clip=0.1, ent_coef=0.01, alpha=4.0)


def _rl(logits, actions, old, adv):
    return ppo_surrogate(logits, actions, old, adv, 0.1) - 0.01 * entropy(logits)


def test_il_loss_is_cross_entropy_and_ignores_rewards():
    logits, aux, teacher, actions, old, adv = _batch()
    loss, parts = compose_policy_loss("il", logits, aux, teacher, actions, old, adv, **KW)
    assert torch.allclose(loss, cross_entropy(logits, teacher).mean())
    loss2, _ = compose_policy_loss("il", logits, aux, teacher, actions, old, -5 * adv, **KW)
    assert torch.allclose(loss, loss2)
    assert (parts["weight"] == 1).all()


def test_rl_loss_is_ppo_plus_entropy_and_ignores_the_teacher():
    logits, aux, teacher, actions, old, adv = _batch()
    loss, parts = compose_policy_loss("rl", logits, aux, teacher, actions, old, adv, **KW)
    assert torch.allclose(loss, _rl(logits, actions, old, adv).mean())
    loss2, _ = compose_policy_loss("rl", logits, aux, (teacher + 1) % 4, actions, old, adv, **KW)
    assert torch.allclose(loss, loss2)
    # clipping: a ratio far above 1 + eps with positive advantage gives no gradient
    lg = torch.tensor([[5.0, 0.0]], requires_grad=True)
    ppo_surrogate(lg, torch.tensor([0]), torch.tensor([np.log(0.5)], dtype=torch.float32), torch.tensor([1.0]),
                  0.1).sum().backward()
    assert torch.all(lg.grad == 0)


def test_static_mix_is_half_and_half():
    logits, aux, teacher, actions, old, adv = _batch()
    loss, _ = compose_policy_loss("static", logits, aux, teacher, actions, old, adv, static_weight=0.5, **KW)
    expected = 0.5 * cross_entropy(logits, teacher) + 0.5 * _rl(logits, actions, old, adv)
    assert torch.allclose(loss, expected.mean())


def test_advisor_weight_interpolates_between_il_and_rl():
    logits, aux, teacher, actions, old, adv = _batch()
    il = cross_entropy(logits, teacher)
    rl = _rl(logits, actions, old, adv)
    # alpha = 0: weight 1 everywhere -> pure imitation (plus the aux imitation loss)
    loss, parts = compose_policy_loss("advisor", logits, aux, teacher, actions, old, adv,
                                      clip=0.1, ent_coef=0.01, alpha=0.0, train_aux=True)
    assert torch.allclose(parts["main"], il)
    assert torch.allclose(loss, il.mean() + cross_entropy(aux, teacher).mean())
    # aux head confidently right on sample 0, confidently wrong on sample 1
    aux2 = torch.full((6, 4), -20.0)
    aux2[0, teacher[0]] = 20.0
    aux2[1, (teacher[1] + 1) % 4] = 20.0
    aux2.requires_grad_(True)
    _, parts = compose_policy_loss("advisor", logits, aux2, teacher, actions, old, adv, **KW)
    w = parts["weight"]
    assert w[0] == pytest.approx(1.0, abs=1e-6) and w[1] == pytest.approx(0.0, abs=1e-6)
    assert torch.allclose(parts["main"][:2], torch.stack([il[0], rl[1]]), atol=1e-5)
    assert torch.allclose(w, torch.exp(-4.0 * cross_entropy(aux2, teacher)))


def test_advisor_weight_carries_no_gradient_to_the_aux_head():
    logits, aux, teacher, actions, old, adv = _batch()
    loss, _ = compose_policy_loss("advisor", logits, aux, teacher, actions, old, adv, train_aux=True, **KW)
    loss.backward()
    aux_ref = aux.detach().clone().requires_grad_(True)
    cross_entropy(aux_ref, teacher).mean().backward()
    assert torch.allclose(aux.grad, aux_ref.grad)
    # without train_aux the aux head gets no gradient at all
    logits, aux, teacher, actions, old, adv = _batch(seed=1)
    loss, _ = compose_policy_loss("advisor", logits, aux, teacher, actions, old, adv, **KW)
    loss.backward()
    assert aux.grad is None or torch.all(aux.grad == 0)


def test_unknown_loss_kind():
    with pytest.raises(ValueError, match="allowed: rl, il, static, advisor"):
        compose_policy_loss("gail", *_batch(), **KW)


# ---------------------------------------------------------------- models -----------------------
def test_lstm_unroll_matches_stepping_with_resets():
    torch.manual_seed(0)
    model = LSTMActorCritic(4, 7, hidden=16)
    obs = torch.randint(0, 4, (9, 3))
    starts = torch.rand(9, 3) < 0.3
    state0 = torch.randn(3, 32)
    logits, aux, values = model.unroll(obs, starts, state0)
    state = state0
    for t in range(9):
        keep = (~starts[t]).float().unsqueeze(-1)
        start = torch.cat([model.start_state, model.start_state]).detach()  # an episode starts from it
        entering = state * keep + start * (1 - keep)
        h, c = model.cell(model.embed(obs[t]), tuple(entering.split(16, dim=-1)))  # nn.LSTMCell itself
        lg, ax, v, state = model.step(obs[t], state, starts[t])
        torch.testing.assert_close(state, torch.cat([h, c], dim=-1))
        assert torch.allclose(lg, logits[t], atol=1e-6) and torch.allclose(v, values[t], atol=1e-6)
    # a reset really forgets: same obs after a start gives the same output whatever came before
    a = model.step(obs[0], torch.randn(3, 32), torch.ones(3, dtype=torch.bool))[0]
    b = model.step(obs[0], torch.randn(3, 32), torch.ones(3, dtype=torch.bool))[0]
    assert torch.allclose(a, b)


def test_onehot_linear_is_a_linear_map_of_the_onehot():
    torch.manual_seed(0)
    model = OneHotLinearActorCritic(50, 4)
    for p in model.parameters():
        torch.nn.init.normal_(p)
    idx = torch.tensor([0, 7, 49])
    onehot = torch.nn.functional.one_hot(idx, 50).float()
    logits, aux, value = model.heads(idx)
    assert torch.allclose(logits, onehot @ model.actor.weight + model.actor_bias)
    assert torch.allclose(value, (onehot @ model.critic.weight).squeeze(-1) + model.critic_bias)


# ---------------------------------------------------------------- config and CLI ---------------
def test_config_errors_name_the_argument():
    with pytest.raises(ValueError, match="unknown task 'lava'; allowed: poisoned_doors, lighthouse"):
        TrainConfig(task="lava").resolved()
    with pytest.raises(ValueError, match="unknown method 'sac'; allowed: " + ", ".join(METHODS) + "$"):
        TrainConfig(method="sac").resolved()
    assert len(METHODS) == 15
    for kwargs, name in [({"lr": -1.0}, "lr"), ({"total_steps": 0}, "total_steps"), ({"alpha": -2.0}, "alpha"),
                         ({"stage_split": 1.5}, "stage_split"), ({"num_envs": 5}, "num_minibatches"),
                         ({"view_radius": 0}, "view_radius")]:
        with pytest.raises(ValueError, match=name):
            TrainConfig(**kwargs).resolved()
    cfg = TrainConfig(task="lighthouse", view_radius=3).resolved()
    assert cfg.expert_view_radius == 3 and cfg.max_steps == 1000 and cfg.name == "lighthouse-advisor-s0-i3j3"


def test_cli_maps_onto_the_config(capsys):
    cfg = config_from_args(["--task", "lighthouse", "--method", "dagger", "--view-radius", "5",
                            "--expert-view-radius", "9", "--lr", "0.01", "--progress", "false"])
    assert (cfg.task, cfg.method, cfg.view_radius, cfg.expert_view_radius, cfg.lr, cfg.progress) == (
        "lighthouse", "dagger", 5, 9, 0.01, False)
    # a boolean flag alone is true; the default stays when it is not given
    assert config_from_args(["--tensorboard", "--early-stop", "false"]).tensorboard is True
    assert config_from_args(["--early-stop", "false"]).tensorboard is False
    assert config_from_args(["--task", "lighthouse", "--early-stop"]).early_stop is True
    with pytest.raises(SystemExit):
        config_from_args(["--progress", "maybe"])
    assert "expected true or false, got 'maybe'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        config_from_args(["--method", "sac"])
    assert "invalid choice: 'sac'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        config_from_args(["--stage-split", "2"])
    assert "stage_split must be in (0, 1)" in capsys.readouterr().err


# ---------------------------------------------------------------- smoke runs ------------------
def _small(tmp_path, task, method, **kw):
    return TrainConfig(task=task, method=method, total_steps=1000, num_envs=4, rollout_steps=25,
                       eval_every=500, eval_episodes=8, out_dir=str(tmp_path), progress=False,
                       **{"early_stop": False, **kw})


@pytest.mark.parametrize("task", ["poisoned_doors", "lighthouse"])
@pytest.mark.parametrize("method", METHODS)
def test_smoke_run_writes_a_run_directory(tmp_path, task, method):
    cfg = _small(tmp_path, task, method, view_radius=2, world_radius=4)
    summary = train(cfg)
    run = tmp_path / cfg.resolved().name
    config = json.loads((run / "config.json").read_text())
    assert config["method"] == method and config["lr"] is not None
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    assert len(rows) == 10 and int(rows[-1]["step"]) == 1000
    stages = plan(method, 1000, epochs=4, num_minibatches=2, steps_per_rollout=100)
    assert [r["stage"] for r in rows] == [stages[stage_index(stages, 100 * k)[0]].label for k in range(10)]
    assert len(list(csv.DictReader(open(run / "eval.csv")))) >= 2
    card = json.loads((run / "checkpoints" / "final.json").read_text())
    assert card["format_version"] == 1 and card["metrics"]["steps"] == 1000
    assert summary["steps"] == 1000 and np.isfinite(summary["mean_return"])
    assert not list(run.rglob("*.tmp"))


def test_teacher_forcing_executes_the_teachers_actions(tmp_path):
    train(_small(tmp_path, "poisoned_doors", "bc_tf1"))
    rows = list(csv.DictReader(open(tmp_path / "poisoned_doors-bc_tf1-s0" / "metrics.csv")))
    assert all(float(r["mean_reward"]) == 2.0 for r in rows)  # the expert always opens the good door
    train(_small(tmp_path, "poisoned_doors", "bc"))
    rows = list(csv.DictReader(open(tmp_path / "poisoned_doors-bc-s0" / "metrics.csv")))
    assert float(rows[0]["mean_reward"]) < 1.0  # the untrained student acts


def test_checkpoint_round_trip_and_corruption(tmp_path):
    cfg = _small(tmp_path, "poisoned_doors", "advisor")
    train(cfg)
    path = tmp_path / "poisoned_doors-advisor-s0" / "checkpoints" / "final.pt"
    model, loaded = load_checkpoint(path)
    assert loaded.method == "advisor"
    state = torch.load(path, weights_only=True)
    assert all(torch.equal(state[k], v) for k, v in model.state_dict().items())
    card = json.loads(path.with_suffix(".json").read_text())
    assert card["kind"] == "grid_ppo_model" and card["config"]["method"] == "advisor"
    path.with_suffix(".json").write_text(json.dumps({**card, "kind": "coopnav_actor"}))
    with pytest.raises(CheckpointError, match="'coopnav_actor', not a grid-task model"):
        load_checkpoint(path)
    path.with_suffix(".json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(FileNotFoundError):  # what it raised before checkpoints were shared
        load_checkpoint(tmp_path / "missing.pt")


# ---------------------------------------------------------------- learning (slow) -------------
@pytest.mark.slow
def test_poisoned_doors_advisor_learns_the_code_and_bc_does_not(tmp_path):
    kw = dict(total_steps=300_000, out_dir=str(tmp_path), progress=False, eval_every=0)
    adv = train(TrainConfig(task="poisoned_doors", method="advisor", **kw))
    bc = train(TrainConfig(task="poisoned_doors", method="bc", **kw))
    assert adv["mean_return"] >= 0.95
    assert bc["mean_return"] < 0.0


@pytest.mark.slow
def test_lighthouse_advisor_matches_the_teacher_without_gap(tmp_path):
    s = train(TrainConfig(task="lighthouse", method="advisor", view_radius=5, out_dir=str(tmp_path),
                          progress=False, eval_every=0))
    assert s["mean_episode_length"] <= 1.05 * s["expert_mean_episode_length"]


def test_the_released_lighthouse_model_is_linear_in_the_design_features():
    from coopnav_advisor.grid.lighthouse import OBS_SIZE, design_features
    from coopnav_advisor.ppo.models import DesignLinearActorCritic, build_model

    torch.manual_seed(0)
    model = DesignLinearActorCritic(4)
    w = model.weight[:OBS_SIZE].detach().t()  # (2A + 1, features), orthogonal rows as AllenAct's init
    assert torch.allclose(w @ w.t(), torch.eye(9), atol=1e-5) and (model.bias == 0).all()
    dense = torch.zeros(OBS_SIZE, OBS_SIZE + 1)
    dense[torch.arange(OBS_SIZE)[:, None], torch.from_numpy(design_features())] = 1.0
    obs = torch.randint(0, OBS_SIZE, (6, 5))
    expected = dense[obs.reshape(-1), :OBS_SIZE] @ model.weight[:OBS_SIZE] + model.bias
    main, aux, value = model.unroll(obs, torch.zeros(6, 5, dtype=torch.bool), model.initial_state(5))
    torch.testing.assert_close(torch.cat([main, aux, value[..., None]], -1).reshape(30, 9), expected)
    (main.sum() + aux.sum() + value.sum()).backward()
    assert model.weight.grad[OBS_SIZE].abs().max() == 0  # the padding row is never updated
    assert isinstance(build_model("lighthouse", OBS_SIZE, 4), DesignLinearActorCritic)
    assert isinstance(build_model("lighthouse", OBS_SIZE, 4, lighthouse_features="one_hot"), OneHotLinearActorCritic)
    with pytest.raises(ValueError, match="lighthouse_features must be one of design, one_hot"):
        build_model("lighthouse", OBS_SIZE, 4, lighthouse_features="tiles")
