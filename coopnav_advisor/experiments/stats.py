"""Expected maximum validation performance (Dodge et al. 2019), estimated without bias.

A sweep trains a routine n times with hyperparameters drawn at random. How good is the routine
when a user can afford m of those draws and keeps the best? The expected maximum of m draws.
With the n results sorted, ``v(1) <= ... <= v(n)``, the mean of ``max`` over all ``C(n, m)``
subsets of m distinct results is

    E[max of m] = sum_{i=m..n} C(i-1, m-1) / C(n, m) * v(i)

(``v(i)`` is the maximum of exactly ``C(i-1, m-1)`` subsets: those holding ``i`` and m-1 of the
i-1 results below it). As a mean over all subsets it is a U-statistic, an unbiased estimate of
the expected best of m independent draws. Ties need no special case: tied values are equal, so
the order chosen among them does not change any subset's maximum. The paper's tables and
Fig. 5 use m = 10 of n = 50; its bands are the 25th-75th percentiles of a bootstrap.
"""

from __future__ import annotations

import math
from typing import Iterable, NamedTuple, Sequence

import numpy as np

__all__ = ["expected_max", "expected_max_curve", "bootstrap_expected_max", "bootstrap_expected_max_difference",
           "BootstrapBand", "max_weights"]


class BootstrapBand(NamedTuple):
    """Percentiles of the bootstrap distribution of ``expected_max`` (default: 25th and 75th)."""

    low: float
    high: float


def _as_values(values: Iterable[float]) -> np.ndarray:
    array = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"values must be one-dimensional, got shape {array.shape}")
    if array.size == 0:
        raise ValueError("values is empty: expected max needs at least one result")
    if not np.isfinite(array).all():
        bad = array[~np.isfinite(array)][0]
        raise ValueError(f"values must be finite, got {bad!r} (a failed or unfinished trial?)")
    return array


def _check_m(m: int, n: int) -> int:
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)):
        raise ValueError(f"m must be an integer, got {m!r}")
    if not 1 <= m <= n:
        raise ValueError(f"m must be in [1, n] = [1, {n}] (n: the number of results), got {m}")
    return int(m)


def max_weights(n: int, m: int) -> np.ndarray:
    """Weight of the i-th smallest of n results in ``expected_max`` (length n, sums to 1).

    ``C(i-1, m-1) / C(n, m)`` for i = 1..n (zero below i = m), computed from exact integers so
    that large n (thousands of trials) neither overflows nor loses precision.
    """
    _check_m(m, n)
    total = math.comb(n, m)
    return np.array([math.comb(i - 1, m - 1) / total for i in range(1, n + 1)])


def expected_max(values: Sequence[float], m: int) -> float:
    """Expected maximum of m distinct results drawn without replacement from ``values``.

    ``m = 1`` gives the mean, ``m = n`` the maximum. Raises ValueError for empty or non-finite
    ``values`` and for m outside [1, n].
    """
    array = _as_values(values)
    return float(np.sort(array) @ max_weights(array.size, _check_m(m, array.size)))


def expected_max_curve(values: Sequence[float], ms: Iterable[int] | None = None) -> np.ndarray:
    """``expected_max(values, m)`` for each m in ``ms`` (default: 1 .. n), as an array."""
    array = np.sort(_as_values(values))
    ms = range(1, array.size + 1) if ms is None else list(ms)
    return np.array([array @ max_weights(array.size, _check_m(m, array.size)) for m in ms])


def bootstrap_expected_max(
    values: Sequence[float], m: int, reps: int = 500, seed: int = 0, percentiles: tuple[float, float] = (25.0, 75.0)
) -> BootstrapBand:
    """Bootstrap band of ``expected_max(values, m)``: resample the n results with replacement
    ``reps`` times, estimate each resample's expected max, return the given percentiles.

    The paper shades the 25th-75th percentiles of 500 resamples. ``seed`` makes the band
    reproducible.
    """
    array = _as_values(values)
    weights = max_weights(array.size, _check_m(m, array.size))
    indices = _resample_indices(array.size, reps, seed, percentiles)
    return _band(np.sort(array[indices], axis=1) @ weights, percentiles)


def bootstrap_expected_max_difference(
    values: Sequence[float], others: Sequence[float], m: int, reps: int = 5000, seed: int = 0,
    percentiles: tuple[float, float] = (2.5, 97.5),
) -> BootstrapBand:
    """Paired bootstrap interval of ``expected_max(values, m) - expected_max(others, m)``.

    ``values[k]`` and ``others[k]`` are two results of the same hyperparameter draw k (say two
    implementations, or two seeds). Each resample draws the n draws with replacement and keeps
    both results of a drawn draw together, so what the draws share (their hyperparameters) is not
    counted as a difference. An interval holding 0 says the n draws cannot tell the two apart.
    """
    array, other = _as_values(values), _as_values(others)
    if array.size != other.size:
        raise ValueError(f"values and others must pair up, got {array.size} and {other.size} results")
    weights = max_weights(array.size, _check_m(m, array.size))
    indices = _resample_indices(array.size, reps, seed, percentiles)
    return _band(np.sort(array[indices], axis=1) @ weights - np.sort(other[indices], axis=1) @ weights, percentiles)


def _resample_indices(n: int, reps: int, seed: int, percentiles: tuple[float, float]) -> np.ndarray:
    if isinstance(reps, bool) or not isinstance(reps, (int, np.integer)) or reps < 1:
        raise ValueError(f"reps must be a positive integer, got {reps!r}")
    low, high = percentiles
    if not 0.0 <= low <= high <= 100.0:
        raise ValueError(f"percentiles must satisfy 0 <= low <= high <= 100, got {percentiles!r}")
    return np.random.default_rng(seed).integers(0, n, size=(reps, n))


def _band(estimates: np.ndarray, percentiles: tuple[float, float]) -> BootstrapBand:
    low, high = np.percentile(estimates, list(percentiles))
    return BootstrapBand(float(low), float(high))
