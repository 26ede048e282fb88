"""The compiled recurrence loops (``ppo.kernels``) against the Python loops they replace.

The kernels must build here: a machine where they do not would train at the Python loops' speed,
so their absence fails this file instead of skipping it.
"""

from __future__ import annotations

import collections
import contextlib

import pytest
import torch

from coopnav_advisor.ppo import kernels
from coopnav_advisor.ppo.recurrence import masked_gru, masked_lstm


class _CountingKernels:
    """The compiled module, counting the calls of each of its functions."""

    def __init__(self, module):
        self.module, self.calls = module, collections.Counter()

    def __getattr__(self, name):
        function = getattr(self.module, name)

        def counted(*args):
            self.calls[name] += 1
            return function(*args)

        return counted


@pytest.fixture
def calls(monkeypatch):
    """Counts of the compiled functions called during the test (python_loops() still turns them off)."""
    counting = _CountingKernels(kernels.build())
    monkeypatch.setattr(kernels, "compiled", lambda: None if kernels.python_loops_active() else counting)
    return counting.calls


def test_the_kernels_build_and_are_used():
    assert kernels.build() is not None
    assert kernels.compiled() is not None
    with kernels.python_loops():
        assert kernels.compiled() is None
    assert kernels.compiled() is not None


def _lstm_inputs(T, lead, H, dtype, seed, start=True):
    """LSTM inputs with resets: ``lead`` is (B,) for one LSTM or (K, B) for a population."""
    g = torch.Generator().manual_seed(seed)
    draws = lead[:-1]
    xw = torch.randn(T, *lead, 4 * H, generator=g, dtype=dtype)
    h0 = torch.randn(*lead, H, generator=g, dtype=dtype)
    c0 = torch.randn(*lead, H, generator=g, dtype=dtype)
    keep = (torch.rand(T, *lead, 1, generator=g) > 0.2).to(dtype)
    weight = 0.3 * torch.randn(*draws, 4 * H, H, generator=g, dtype=dtype)
    s = 0.5 * torch.randn(*draws, H, generator=g, dtype=dtype) if start else None
    return [t if t is None or t is keep else t.requires_grad_() for t in (xw, h0, c0, keep, weight, s)]


def _lstm_run(args, python: bool):
    """Outputs, last cell state and the gradients of every differentiable input."""
    for a in args:
        if a is not None and a.requires_grad:
            a.grad = None
    with kernels.python_loops() if python else torch.enable_grad():
        out, c_last = masked_lstm(*args[:5], return_cell=True, start=args[5])
        weights = torch.linspace(-1, 1, out.numel(), dtype=out.dtype).view_as(out)
        (out * weights).sum().backward()
    return [out.detach(), c_last] + [a.grad.clone() for a in args if a is not None and a.requires_grad]


@pytest.mark.parametrize("lead,H,start", [((7,), 16, True), ((7,), 16, False), ((3, 5), 16, True),
                                          ((4,), 13, True)])  # 13: a partial vector at each row's end
def test_lstm_kernel_matches_the_python_loop(lead, H, start, calls):
    args = _lstm_inputs(40, lead, H, torch.float32, seed=1, start=start)
    compiled = _lstm_run(args, python=False)
    assert calls == {"lstm_forward": 1, "lstm_backward": 1}
    python = _lstm_run(args, python=True)
    assert calls == {"lstm_forward": 1, "lstm_backward": 1}  # the reference ran the Python loops
    assert len(compiled) == (7 if start else 6)
    for a, b in zip(compiled, python):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("python", [False, True])
def test_lstm_gradients_are_exact_on_both_paths(python, calls):
    args = _lstm_inputs(6, (2, 3), 5, torch.double, seed=2)
    with kernels.python_loops() if python else contextlib.nullcontext():
        assert torch.autograd.gradcheck(lambda *a: masked_lstm(*a[:5], start=a[5]), args)
    assert (calls["lstm_backward"] > 0) != python


def _gru_inputs(T, B, H, dtype, seed):
    g = torch.Generator().manual_seed(seed)
    gi = torch.randn(T, B, 3 * H, generator=g, dtype=dtype)
    h0 = torch.randn(B, H, generator=g, dtype=dtype)
    keep = (torch.rand(T, B, 1, generator=g) > 0.2).to(dtype)
    weight = 0.3 * torch.randn(3 * H, H, generator=g, dtype=dtype)
    bias = 0.1 * torch.randn(3 * H, generator=g, dtype=dtype)
    return [t if t is keep else t.requires_grad_() for t in (gi, h0, keep, weight, bias)]


def _gru_run(args, python: bool):
    for a in args:
        a.grad = None
    with kernels.python_loops() if python else torch.enable_grad():
        out = masked_gru(*args)
        (out * torch.linspace(-1, 1, out.numel(), dtype=out.dtype).view_as(out)).sum().backward()
    return [out.detach()] + [a.grad.clone() for a in args if a.requires_grad]


@pytest.mark.parametrize("H", [16, 11])
def test_gru_kernel_matches_the_python_loop(H, calls):
    args = _gru_inputs(30, 6, H, torch.float32, seed=3)
    compiled = _gru_run(args, python=False)
    assert calls == {"gru_forward": 1, "gru_backward": 1}
    python = _gru_run(args, python=True)
    assert calls == {"gru_forward": 1, "gru_backward": 1}
    for a, b in zip(compiled, python):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("python", [False, True])
def test_gru_gradients_are_exact_on_both_paths(python, calls):
    args = _gru_inputs(6, 3, 5, torch.double, seed=4)
    with kernels.python_loops() if python else contextlib.nullcontext():
        assert torch.autograd.gradcheck(masked_gru, args)
    assert (calls["gru_backward"] > 0) != python


def test_inputs_the_kernels_do_not_take_run_the_python_loop():
    from coopnav_advisor.ppo.recurrence import _compiled_for

    x = torch.zeros(3, 4)
    assert _compiled_for(x, x) is not None
    assert _compiled_for(x, x.double()) is None  # mixed dtypes
    assert _compiled_for(x.half(), x.half()) is None
    assert _compiled_for(x.t(), x) is None  # not contiguous
    assert _compiled_for(x, x[:0]) is None  # empty: the Python loops return the empty results


def test_degenerate_shapes_run_the_python_loops(calls):
    xw, h0, c0, keep, weight, start = _lstm_inputs(3, (0, 2), 4, torch.float32, seed=5)  # a population of none
    assert masked_lstm(xw, h0, c0, keep, weight, start=start).shape == (3, 0, 2, 4)
    assert not calls


# ---- the crossing model's acting step ------------------------------------------------------------
def _crossing_rollout(task, start_state, steps=40, envs=12, seed=0):
    """A model and the observations and episode starts of a rollout of its policy on ``task``."""
    import numpy as np

    from coopnav_advisor.ppo import TrainConfig
    from coopnav_advisor.ppo.ppo import build_run_model
    from coopnav_advisor.ppo.rollout import RolloutCollector
    from coopnav_advisor.grid import make_batched

    cfg = TrainConfig(task=task, method="advisor", start_state=start_state).resolved()
    torch.manual_seed(seed)
    model = build_run_model(cfg)
    collector = RolloutCollector(make_batched(task, envs, seed=seed, **cfg.env_kwargs()), model,
                                 np.random.default_rng(seed))
    rollout = collector.collect(steps, [0.0] * steps)
    return build_run_model(cfg), rollout  # a fresh model: no contents seen yet


@pytest.mark.parametrize("task, start_state", [("wc_corrupt", "learned"), ("lc_once_switch", "zeros"),
                                               ("lc_corrupt", "learned")])
def test_the_compiled_acting_step_matches_the_python_step(task, start_state):
    model, rollout = _crossing_rollout(task, start_state)
    g = torch.Generator().manual_seed(1)
    compiled_state = python_state = torch.randn(rollout.obs.shape[1], 2 * model.hidden, generator=g)
    with torch.no_grad():
        for t in range(rollout.obs.shape[0]):
            starts = rollout.starts[t] | (torch.rand(rollout.obs.shape[1], generator=g) < 0.2)
            acted = model._compiled_step(rollout.obs[t], compiled_state, starts)
            assert acted is not None  # every step runs compiled, the first (no contents seen yet) included
            *compiled, compiled_state = acted
            with kernels.python_loops():
                *python, python_state = model.step(rollout.obs[t], python_state, starts)
            for a, b in zip([*compiled, compiled_state], [*python, python_state]):
                torch.testing.assert_close(a, b, rtol=1e-5, atol=2e-6)


def test_the_acting_step_falls_back_where_the_content_table_cannot_fold(calls):
    from coopnav_advisor.ppo.minigrid_model import MAX_CONTENTS, MiniGridActorCritic

    model = MiniGridActorCritic(num_actions=3)
    g = torch.Generator().manual_seed(2)
    obs = torch.stack([torch.randint(0, v, (6, 7, 7), generator=g) for v in (12, 7, 4)], -1)  # many contents
    assert len(torch.unique(obs[..., 0] * 28 + obs[..., 1] * 4 + obs[..., 2])) > MAX_CONTENTS
    state, starts = torch.randn(6, 256, generator=g), torch.tensor([True, False] * 3)
    with torch.no_grad():
        fallback = model.step(obs, state, starts)
        with kernels.python_loops():
            python = model.step(obs, state, starts)
    assert calls["lstm_act"] == 0
    for a, b in zip(fallback, python):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("channel, value", [(0, 99), (2, 4), (1, -1)])
def test_the_acting_step_refuses_a_cell_channel_outside_its_vocabulary(channel, value):
    from coopnav_advisor.ppo.minigrid_model import MiniGridActorCritic

    model = MiniGridActorCritic(num_actions=3)
    obs = torch.zeros(2, 7, 7, 3, dtype=torch.long)
    with torch.no_grad():
        model.step(obs, torch.zeros(2, 256), torch.ones(2, dtype=torch.bool))  # content (0, 0, 0) gets its rows
        obs[1, 3, 3, channel] = value  # (0, 0, 4) would alias the valid code of (0, 1, 0)
        with pytest.raises(RuntimeError, match=f"channel {channel} is {value}, outside its vocabulary"):
            model._compiled_step(obs, torch.zeros(2, 256), torch.ones(2, dtype=torch.bool))


def test_a_broadcast_state_or_an_empty_batch_runs_the_python_step(calls):
    model, rollout = _crossing_rollout("wc_corrupt", "learned", steps=3)
    obs, starts = rollout.obs[0], rollout.starts[0]
    before = calls["lstm_act"]
    with torch.no_grad():
        assert model._compiled_step(obs, torch.zeros(1, 2 * model.hidden), starts) is None
        assert model._compiled_step(obs[:0], torch.zeros(0, 2 * model.hidden), starts[:0]) is None
        logits = model.step(obs, torch.zeros(1, 2 * model.hidden), starts)[0]  # reset_state broadcasts
    assert logits.shape == (obs.shape[0], 3) and calls["lstm_act"] == before


def test_a_step_with_gradient_runs_the_python_step(calls):
    model, rollout = _crossing_rollout("wc_corrupt", "learned", steps=3)
    before = calls["lstm_act"]
    logits, _, value, _ = model.step(rollout.obs[0], model.initial_state(rollout.obs.shape[1]), rollout.starts[0])
    assert logits.requires_grad and value.requires_grad and calls["lstm_act"] == before


def test_the_compiled_acting_step_follows_an_update():
    model, rollout = _crossing_rollout("wc_corrupt", "learned", steps=6)
    obs, starts, state = rollout.obs[0], rollout.starts[0], torch.randn(rollout.obs.shape[1], 2 * model.hidden)
    with torch.no_grad():
        before = model.step(obs, state, starts)[0]
    optimizer = torch.optim.Adam(model.parameters(), lr=0.05, fused=True)  # moves no version counter
    logits, _, _ = model.unroll(rollout.obs, rollout.starts, state)
    logits.pow(2).sum().backward()
    optimizer.step()
    with torch.no_grad():
        after = model.step(obs, state, starts)
        with kernels.python_loops():
            python = model.step(obs, state, starts)
    assert not torch.allclose(after[0], before)
    for a, b in zip(after, python):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=2e-6)


def _selected_rows(N, k, R, G, dtype, seed):
    """rows (N, k) into a table (R, G): random picks, some rows picked twice by one output row."""
    g = torch.Generator().manual_seed(seed)
    rows = torch.randint(0, R, (N, k), generator=g)
    rows[::3, -1] = rows[::3, 0]  # the same table row twice in one sum
    return rows, torch.randn(R, G, generator=g, dtype=dtype, requires_grad=True)


def _sum_and_gradient(rows_sum, rows, table):
    """rows_sum(rows, table) and the gradient of a fixed random projection of it by the table."""
    weights = torch.randn(rows.shape[0], table.shape[1], generator=torch.Generator().manual_seed(0)).to(table.dtype)
    out = rows_sum(rows, table)
    (out * weights).sum().backward()
    return out.detach(), table.grad


def _assert_close_to_rounding(got, exact):
    """got equals the float64 reference to got's rounding: a table gradient entry sums 100-300 terms,
    so its rounding is set by the largest entries, not by its own size."""
    exact = exact.to(got.dtype)
    scale = exact.abs().max().item()
    eps = torch.finfo(got.dtype).eps
    torch.testing.assert_close(got, exact, rtol=20 * eps, atol=20 * eps * scale)


@pytest.mark.parametrize("G, dtype", [(64, torch.float32), (512, torch.float32), (37, torch.float32),
                                      (3, torch.float32), (70, torch.float64)])  # whole blocks, narrower ones
def test_sum_selected_rows_matches_the_one_hot_product(G, dtype, calls):
    from coopnav_advisor.ppo.minigrid_model import one_hot_rows_sum, sum_selected_rows

    rows, table = _selected_rows(300, 49, 120, G, dtype, seed=G)
    out, grad = _sum_and_gradient(sum_selected_rows, rows, table)
    want, want_grad = _sum_and_gradient(one_hot_rows_sum, rows, table.detach().double().requires_grad_())
    assert calls["rows_sum"] == 1 and calls["rows_sum_backward"] == 1
    _assert_close_to_rounding(out, want)
    _assert_close_to_rounding(grad, want_grad)


def _cell_rows(N, cells, U, G, dtype, seed):
    """rows (N, cells) as a crossing's update selects them, into a table (cells x U, G): cell c picks
    row c * U + u, mostly its column's dominant u. Column 0 always picks the same row, column 1 has two
    equally frequent rows (with N > 1), and output row 0 differs from the dominant rows nowhere."""
    g = torch.Generator().manual_seed(seed)
    u = torch.where(torch.rand(N, cells, generator=g) < 0.6, 2, torch.randint(0, U, (N, cells), generator=g))
    u[:, 0] = 1
    u[:, 1] = torch.arange(N) % 2
    if N > 1:
        u[0] = u[1:].mode(dim=0).values
    u[0, 1] = 0  # the first of column 1's two equally frequent rows
    rows = u + torch.arange(cells) * U
    return rows, torch.randn(cells * U, G, generator=g, dtype=dtype, requires_grad=True)


@pytest.mark.parametrize("N, G, dtype", [(300, 512, torch.float32), (300, 37, torch.float32),
                                         (300, 70, torch.float64), (1, 64, torch.float32)])
def test_sum_selected_rows_by_dominant_rows_matches_the_one_hot_product(N, G, dtype, calls):
    """Rows no two columns share (a crossing's) take the dominant rows' path of rows_sum."""
    from coopnav_advisor.ppo.minigrid_model import one_hot_rows_sum, sum_selected_rows

    rows, table = _cell_rows(N, 49, 5, G, dtype, seed=G)
    out, grad = _sum_and_gradient(sum_selected_rows, rows, table)
    want, want_grad = _sum_and_gradient(one_hot_rows_sum, rows, table.detach().double().requires_grad_())
    assert calls["rows_sum"] == 1 and calls["rows_sum_backward"] == 1
    _assert_close_to_rounding(out, want)
    _assert_close_to_rounding(grad, want_grad)
    assert torch.equal(grad[5 * torch.arange(49) + 4].abs().sum(1) == 0, (rows % 5 != 4).all(0))  # unused: 0


def test_sum_selected_rows_with_a_row_two_cells_share_matches_the_one_hot_product(calls):
    """One table row selected from two columns: the plain loops, still the same sums."""
    from coopnav_advisor.ppo.minigrid_model import one_hot_rows_sum, sum_selected_rows

    rows, table = _cell_rows(300, 49, 5, 64, torch.float32, seed=7)
    rows[10, 3] = rows[0, 2]
    out, grad = _sum_and_gradient(sum_selected_rows, rows, table)
    want, want_grad = _sum_and_gradient(one_hot_rows_sum, rows, table.detach().double().requires_grad_())
    _assert_close_to_rounding(out, want)
    _assert_close_to_rounding(grad, want_grad)


def test_sum_selected_rows_by_dominant_rows_keeps_infinities_where_the_plain_sum_does(calls):
    """An inf in a dominant row, or in one view's gradient, leaves the other sums finite, as the
    plain sum does: inf - inf would be NaN."""
    from coopnav_advisor.ppo.minigrid_model import sum_selected_rows

    rows, table = _cell_rows(50, 4, 3, 8, torch.float32, seed=8)
    with torch.no_grad():
        table[rows[1, 0], 2] = float("inf")  # column 0 always selects its dominant row
    out = sum_selected_rows(rows, table)
    assert torch.isinf(out[:, 2]).all() and torch.isfinite(out[:, [0, 1, 3]]).all()
    grad = torch.zeros_like(out)
    grad[3, 5] = float("inf")
    out.backward(grad)
    used = torch.zeros(table.shape[0], dtype=torch.bool)
    used[rows[3]] = True
    assert torch.isinf(table.grad[used, 5]).all() and (table.grad[~used] == 0).all()


def test_sum_selected_rows_by_dominant_rows_gradient_is_exact(calls):
    from coopnav_advisor.ppo.minigrid_model import sum_selected_rows

    rows, table = _cell_rows(12, 4, 3, 20, torch.float64, seed=6)
    assert torch.autograd.gradcheck(lambda t: sum_selected_rows(rows, t), (table,))
    assert calls["rows_sum_backward"] > 0


def test_sum_selected_rows_gradient_is_exact(calls):
    from coopnav_advisor.ppo.minigrid_model import sum_selected_rows

    rows, table = _selected_rows(20, 5, 9, 70, torch.float64, seed=3)
    assert torch.autograd.gradcheck(lambda t: sum_selected_rows(rows, t), (table,))
    assert calls["rows_sum_backward"] > 0


def test_sum_selected_rows_refuses_rows_outside_the_table():
    from coopnav_advisor.ppo.minigrid_model import sum_selected_rows

    rows, table = _selected_rows(4, 3, 5, 8, torch.float32, seed=4)
    rows[2, 1] = 5
    with pytest.raises(RuntimeError, match=r"rows selects table rows \d+ to 5, outside the table's 5"):
        sum_selected_rows(rows, table)


def test_sum_selected_rows_of_no_views_or_no_rows_is_empty_or_zeros(calls):
    from coopnav_advisor.ppo.minigrid_model import sum_selected_rows

    rows, table = _selected_rows(4, 3, 5, 8, torch.float32, seed=5)
    assert sum_selected_rows(rows[:0], table).shape == (0, 8)
    assert torch.equal(sum_selected_rows(rows[:, :0], table), torch.zeros(4, 8))


def test_the_crossing_update_sums_its_input_rows_compiled(calls):
    model, rollout = _crossing_rollout("lc_once_switch", "learned", steps=20, envs=20)  # 400 views: by contents
    logits, _, _ = model.unroll(rollout.obs, rollout.starts, model.initial_state(rollout.obs.shape[1]))
    logits.pow(2).sum().backward()
    assert calls["rows_sum"] == 1 and calls["rows_sum_backward"] == 1
