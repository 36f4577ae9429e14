"""Batch-means standard errors and paired gains (les_solver.diagnostics.gains)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from les_solver.diagnostics.gains import batch_means_se, block_means, paired_gains

pytestmark = pytest.mark.unit


def ar1(rng: np.random.Generator, n: int, phi: float, shape: tuple[int, ...] = ()) -> np.ndarray:
    """An AR(1) series x_t = phi x_{t-1} + e_t with unit-variance innovations, (n, *shape)."""
    x = np.empty((n, *shape))
    x[0] = rng.standard_normal(shape) / math.sqrt(1 - phi**2)
    for t in range(1, n):
        x[t] = phi * x[t - 1] + rng.standard_normal(shape)
    return x


def test_block_means_cut_the_window_into_complete_blocks():
    times = np.arange(1.0, 11.0)  # samples at 1..10 s, window t > 0
    series = times.copy()
    means = block_means(times, series, t_start=0.0, block=3.0)
    np.testing.assert_allclose(means, [2.0, 5.0, 8.0])  # (1,2,3), (4,5,6), (7,8,9); 10 left out
    assert block_means(times, series, t_start=20.0, block=3.0).shape == (0,)


def test_batch_means_se_matches_the_ar1_theory():
    # the standard error of the mean of an AR(1) series of n samples is
    # sqrt((1 + phi) / (1 - phi) / n) / sqrt(1 - phi^2) for long series (unit innovations)
    rng = np.random.default_rng(0)
    phi, n, replicates = 0.9, 4000, 400
    series = ar1(rng, n, phi, (replicates,))
    times = np.arange(1, n + 1, dtype=float)
    se, blocks = batch_means_se(times, series, t_start=0.0, block=200.0)  # 20 blocks of 200
    assert blocks == 20
    theory = math.sqrt((1 + phi) / (1 - phi) / n) / math.sqrt(1 - phi**2)
    # the batch-means SE averaged over the replicates, and the spread of their actual means
    assert np.mean(se) == pytest.approx(theory, rel=0.08)
    assert np.std(series.mean(axis=0)) == pytest.approx(theory, rel=0.1)
    # a naive SE (independent samples) underestimates it by sqrt((1 + phi) / (1 - phi))
    naive = np.std(series, axis=0).mean() / math.sqrt(n)
    assert naive < 0.3 * theory


def test_paired_gain_has_the_se_of_the_difference_not_of_the_powers():
    rng = np.random.default_rng(1)
    n, phi = 6000, 0.95
    times = np.arange(1, n + 1, dtype=float)
    inflow = 1e6 * (2.0 + 0.3 * ar1(rng, n, phi, (2,)))  # (T, M): two inflow members
    own = 1e4 * ar1(rng, n, phi, (3, 2))  # (T, K, M): each yaw set's own fluctuation
    offsets = np.array([0.0, 0.02e6, -0.05e6])[None, :, None]  # true gains [W]
    farm = inflow[:, None, :] * np.array([1.0, 1.0, 1.0])[None, :, None] + own + offsets
    power = np.stack([0.6 * farm, 0.4 * farm], axis=-1)  # (T, K, M, N = 2)
    gains = paired_gains(times, power, reference=0, t_start=0.0, block=300.0)
    assert gains.blocks == 20 and gains.samples == n
    assert gains.gain[0] == 0.0 and gains.gain_se[0] == 0.0
    # the shared inflow cancels: the gain is known to the SE of the sets' own fluctuation
    for k in (1, 2):
        assert abs(gains.gain[k] - offsets[0, k, 0]) < 4 * gains.gain_se[k]
        assert gains.gain_se[k] < 0.1 * gains.farm_power_se[k]
    np.testing.assert_allclose(gains.turbine_power.sum(axis=1), gains.farm_power)
    assert gains.worst_relative_gain_se() == pytest.approx(
        gains.gain_se.max() / gains.farm_power[0]
    )
