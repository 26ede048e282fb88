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
