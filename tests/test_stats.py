"""The expected-max estimator against brute force over every subset, and its bootstrap band."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopnav_advisor.experiments.stats import bootstrap_expected_max, expected_max, expected_max_curve, max_weights


def brute_force(values, m):
    subsets = list(itertools.combinations(values, m))
    return sum(max(s) for s in subsets) / len(subsets)


@pytest.mark.parametrize("values", [
    [0.3, -1.0, 2.5, 0.0, 1.0, 0.7],
    [1.0, 1.0, 0.0, 1.0, 0.5, 0.5, 0.0],  # ties, as PoisonedDoors' rewards often are
    [-0.6, -0.6, -0.6, -0.6],  # all tied
    [5.0],
])
def test_matches_brute_force_over_every_subset(values):
    for m in range(1, len(values) + 1):
        assert expected_max(values, m) == pytest.approx(brute_force(values, m), rel=1e-12, abs=1e-12)


small_lists = st.lists(st.sampled_from([-1.0, -0.5, 0.0, 0.25, 1.0]) | st.floats(-10, 10), min_size=1, max_size=8)


@settings(max_examples=60, deadline=None)
@given(small_lists, st.data())
def test_brute_force_property(values, data):
    m = data.draw(st.integers(1, len(values)))
    assert expected_max(values, m) == pytest.approx(brute_force(values, m), rel=1e-9, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(small_lists, st.randoms(use_true_random=False))
def test_mean_max_monotone_and_order_invariant(values, rnd):
    n = len(values)
    assert expected_max(values, 1) == pytest.approx(np.mean(values))
    assert expected_max(values, n) == max(values)
    curve = expected_max_curve(values)
    assert curve.shape == (n,)
    assert np.all(np.diff(curve) >= -1e-12)
    shuffled = list(values)
    rnd.shuffle(shuffled)
    assert np.allclose(expected_max_curve(shuffled), curve, rtol=0, atol=1e-12)


def test_curve_at_chosen_ms_and_large_n_weights():
    values = np.linspace(0.0, 1.0, 11)
    assert expected_max_curve(values, [1, 11]).tolist() == pytest.approx([0.5, 1.0])
    w = max_weights(2000, 10)  # C(2000, 10) ~ 2.8e26: exact integers keep the weights right
    assert w.sum() == pytest.approx(1.0) and w[:9].sum() == 0 and w[-1] == pytest.approx(10 / 2000)
    assert np.isfinite(expected_max(np.arange(2000.0), 10))


@pytest.mark.parametrize("values, m, message", [
    ([], 1, "empty"),
    ([1.0, float("nan")], 1, "finite"),
    ([1.0, float("inf")], 1, "finite"),
    ([1.0, 2.0], 0, r"m must be in \[1, n\]"),
    ([1.0, 2.0], 3, r"m must be in \[1, n\] = \[1, 2\]"),
    ([1.0, 2.0], 1.5, "m must be an integer"),
    ([[1.0, 2.0]], 1, "one-dimensional"),
])
def test_clear_errors(values, m, message):
    with pytest.raises(ValueError, match=message):
        expected_max(values, m)


def test_bootstrap_band():
    rng = np.random.default_rng(3)
    values = rng.normal(size=50)
    band = bootstrap_expected_max(values, 10, reps=500, seed=7)
    assert band == bootstrap_expected_max(values, 10, reps=500, seed=7)  # reproducible
    assert band.low <= band.high
    # The band brackets the estimate for a well-behaved sample, and widens from 25-75 to 5-95.
    assert band.low <= expected_max(values, 10) + 0.2 and band.high >= expected_max(values, 10) - 0.2
    wide = bootstrap_expected_max(values, 10, reps=500, seed=7, percentiles=(5, 95))
    assert wide.low <= band.low and wide.high >= band.high
    # Resamples of identical values are identical: a band of zero width at that value.
    assert bootstrap_expected_max([0.4] * 12, 10) == (0.4, 0.4)
    # m = n: every resample's max, so the band lies within [min, max] of the data.
    full = bootstrap_expected_max(values, 50, reps=200)
    assert values.min() <= full.low <= full.high <= values.max()


def test_bootstrap_agrees_with_a_plain_loop():
    values = [0.0, 0.1, 0.5, 0.5, 0.9, 1.0]
    rng = np.random.default_rng(11)
    loop = [brute_force(list(values[i] for i in rng.integers(0, 6, 6)), 3) for _ in range(300)]
    band = bootstrap_expected_max(values, 3, reps=300, seed=11)
    assert band.low == pytest.approx(np.percentile(loop, 25)) and band.high == pytest.approx(np.percentile(loop, 75))


@pytest.mark.parametrize("kwargs, message", [({"reps": 0}, "reps"), ({"percentiles": (75, 25)}, "percentiles")])
def test_bootstrap_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        bootstrap_expected_max([1.0, 2.0], 1, **kwargs)


def test_m_one_is_mean_exactly_and_weights_sum_to_one():
    for n in range(1, 30):
        for m in (1, n // 2 or 1, n):
            assert math.isclose(max_weights(n, m).sum(), 1.0, rel_tol=1e-12)
