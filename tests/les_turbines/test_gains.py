"""Batch-means standard errors and paired gains (les_solver.diagnostics.gains)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from les_solver.diagnostics.gains import (
    batch_means_se,
    block_means,
    converged_sets,
    paired_gains,
)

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


def test_member_gains_are_each_members_paired_mean_and_average_to_the_gain():
    rng = np.random.default_rng(3)
    times = np.arange(1, 1201, dtype=float)
    power = 1e6 + 1e5 * rng.standard_normal((1200, 3, 2, 2))  # (T, K sets, M members, N)
    power[:, 1, 1] += 2e4  # set 1 gains only on member 1
    gains = paired_gains(times, power, reference=0, t_start=0.0, block=300.0)
    assert gains.member_gain.shape == (3, 2)
    farm = power.sum(axis=3)
    for k in range(3):
        for m in range(2):
            assert gains.member_gain[k, m] == pytest.approx((farm[:, k, m] - farm[:, 0, m]).mean())
    np.testing.assert_allclose(gains.member_gain.mean(axis=1), gains.gain, rtol=1e-12)
    np.testing.assert_array_equal(gains.member_gain[0], [0.0, 0.0])


def test_a_mirrored_member_cancels_the_lateral_meander_of_a_steered_wake():
    # Two discs in line: the downstream power drops with the wake's lateral offset from its
    # axis, f(y) = 1 - a exp(-y^2 / (2 s^2)). Steering moves the wake by delta, the ABL's
    # lateral gusts by y(t) (slow AR(1)). A member and its mirror image see y and -y: at
    # +delta their mean is f(delta + y) + f(delta - y), where the term linear in y cancels.
    rng = np.random.default_rng(4)
    n, s, a, delta = 6000, 0.5, 0.4, 0.5
    times = np.arange(1, n + 1, dtype=float)

    def downstream(offset):
        return 1.0 - a * np.exp(-(offset**2) / (2 * s**2))

    def run(meander):  # (T, M) lateral positions -> (T, 2 sets, M, 1) downstream power
        return np.stack([downstream(meander), downstream(delta + meander)], axis=1)[..., None]

    y = 0.25 * ar1(rng, n, 0.98, (2,)) * math.sqrt(1 - 0.98**2)  # two independent members
    independent = paired_gains(times, run(y), reference=0, t_start=0.0, block=300.0)
    mirrored = np.stack([y[:, 0], -y[:, 0]], axis=1)  # one member and its mirror image
    antithetic = paired_gains(times, run(mirrored), reference=0, t_start=0.0, block=300.0)
    assert antithetic.gain_se[1] < 0.5 * independent.gain_se[1]  # 0.35 with this seed


def test_converged_sets_by_the_target_or_clearly_below_zero_yaw():
    gain = np.array([0.0, 0.004, -0.030, -0.004, 0.010])
    se = np.array([0.0, 0.002, 0.010, 0.003, np.nan])
    done, by_loss = converged_sets(gain, se, target_se=0.0025)
    np.testing.assert_array_equal(done, [True, True, False, False, False])
    assert not by_loss.any()
    done, by_loss = converged_sets(gain, se, target_se=0.0025, loss_sigma=2.0)
    # -3.0 % +- 1.0 %: 3 SEs below zero; -0.4 % +- 0.3 %: only 1.3 SEs; NaN SE: unknown
    np.testing.assert_array_equal(done, [True, True, True, False, False])
    np.testing.assert_array_equal(by_loss, [False, False, True, False, False])
    # a set that meets the target is counted there, not as a loss
    done, by_loss = converged_sets([-0.05], [0.001], target_se=0.0025, loss_sigma=2.0)
    assert done.all() and not by_loss.any()
