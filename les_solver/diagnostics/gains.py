"""Paired yaw gains and their batch-means standard errors.

A batched run advances K yaw sets, each on the same M inflow members, one of the sets being
the zero-yaw reference. The farm power of set k on member m, P_km(t), and the reference's,
P_rm(t), see the same inflow, so their difference has much less variance than either: the
gain of set k is the time mean of

    d_k(t) = mean over m of (P_km(t) - P_rm(t)),

and its standard error comes from batch means (Flegal & Jones 2010; Law & Kelton, ch. 9): the
averaging window is cut into n blocks of equal length b, and SE = std(block means) / sqrt(n),
which holds for a correlated series once b is much longer than its integral time (a turbine's
power decorrelates over tens of seconds; b >= 300 s). Members are averaged before the blocks,
so the correlation between members (one precursor) is accounted for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def block_means(times: np.ndarray, series: np.ndarray, t_start: float, block: float) -> np.ndarray:
    """Means of ``series`` over consecutive blocks ``(t_start + i b, t_start + (i+1) b]``.

    Args:
        times: (T,) sample times [s].
        series: (T, ...) samples.
        t_start: start of the averaging window [s].
        block: block length b [s].

    Returns:
        (n, ...) the means of the n complete blocks (an incomplete last block is left out).
    """
    times = np.asarray(times, dtype=np.float64)
    series = np.asarray(series, dtype=np.float64)
    if not block > 0:
        raise ValueError(f"block length must be > 0 [s], got {block}")
    inside = times > t_start
    if not inside.any():
        return np.zeros((0, *series.shape[1:]))
    # a sample at t belongs to block ceil((t - t_start) / b) - 1; round-off at the boundaries
    # is absorbed by the tolerance (samples land exactly on them with a fixed dt)
    index = np.ceil((times[inside] - t_start) / block - 1e-9).astype(np.int64) - 1
    span = times[inside][-1] - t_start
    complete = int(math.floor(span / block + 1e-9))
    values = series[inside]
    return (
        np.stack([values[index == i].mean(axis=0) for i in range(complete)])
        if complete
        else (np.zeros((0, *series.shape[1:])))
    )


def batch_means_se(
    times: np.ndarray, series: np.ndarray, t_start: float, block: float
) -> tuple[np.ndarray, int]:
    """Batch-means standard error of the time mean of ``series`` and the number of blocks.

    Returns:
        (SE with the shape of one sample (NaN with fewer than two blocks), n blocks).
    """
    means = block_means(times, series, t_start, block)
    n = means.shape[0]
    if n < 2:
        return np.full(np.shape(series)[1:], np.nan), n
    return means.std(axis=0, ddof=1) / math.sqrt(n), n


@dataclass(frozen=True)
class PairedGains:
    """Per yaw set means, paired gains and standard errors of a batched run.

    Attributes (K yaw sets, N turbines; powers [W]):
        turbine_power: (K, N) member- and time-mean power of each turbine.
        turbine_power_se: (K, N) their batch-means standard errors.
        farm_power: (K,) member- and time-mean farm power.
        farm_power_se: (K,) its standard error.
        gain: (K,) farm power minus the reference's (0 for the reference).
        gain_se: (K,) paired batch-means standard error of `gain` (0 for the reference).
        member_gain: (K, M) the gain on each inflow member alone (`gain` is their mean): the
            spread between members is how much one realisation of the inflow moves a gain.
        reference: index of the zero-yaw reference among the K sets.
        blocks: number of complete blocks behind the standard errors.
        samples: samples in the averaging window.
    """

    turbine_power: np.ndarray
    turbine_power_se: np.ndarray
    farm_power: np.ndarray
    farm_power_se: np.ndarray
    gain: np.ndarray
    gain_se: np.ndarray
    member_gain: np.ndarray
    reference: int
    blocks: int
    samples: int

    def worst_relative_gain_se(self) -> float:
        """Largest gain SE relative to the reference's farm power (NaN before two blocks)."""
        return float(np.max(self.gain_se) / self.farm_power[self.reference])


def paired_gains(
    times: np.ndarray,
    power: np.ndarray,
    *,
    reference: int,
    t_start: float,
    block: float,
) -> PairedGains:
    """Means, gains against set ``reference`` and their batch-means SEs.

    Args:
        times: (T,) sample times [s].
        power: (T, K, M, N) turbine powers [W] of K yaw sets on M inflow members.
        reference: index of the zero-yaw set in K.
        t_start: start of the averaging window [s].
        block: batch-means block length [s].
    """
    times = np.asarray(times, dtype=np.float64)
    power = np.asarray(power, dtype=np.float64)
    if power.ndim != 4:
        raise ValueError(f"power must be (T, K, M, N), got shape {power.shape}")
    window = times > t_start
    if not window.any():
        raise ValueError(f"no samples after the spin-up (t > {t_start} s); increase time.average")
    turbines = power.mean(axis=2)  # (T, K, N): members averaged sample by sample
    farm = turbines.sum(axis=2)  # (T, K)
    member_difference = power.sum(axis=3) - power[:, reference : reference + 1].sum(axis=3)
    difference = member_difference.mean(axis=2)  # (T, K): paired member by member
    turbine_se, blocks = batch_means_se(times, turbines, t_start, block)
    farm_se, _ = batch_means_se(times, farm, t_start, block)
    gain_se, _ = batch_means_se(times, difference, t_start, block)
    gain_se[reference] = 0.0
    return PairedGains(
        turbine_power=turbines[window].mean(axis=0),
        turbine_power_se=turbine_se,
        farm_power=farm[window].mean(axis=0),
        farm_power_se=farm_se,
        gain=difference[window].mean(axis=0),
        gain_se=gain_se,
        member_gain=member_difference[window].mean(axis=0),
        reference=reference,
        blocks=blocks,
        samples=int(window.sum()),
    )


def converged_sets(
    gain_relative: np.ndarray,
    gain_se_relative: np.ndarray,
    *,
    target_se: float,
    loss_sigma: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Which yaw sets are known well enough to stop averaging, and which by the loss rule.

    A set has converged when its paired SE is at most ``target_se`` (both relative to the
    reference's farm power), or, with ``loss_sigma``, when its gain is below zero by more
    than ``loss_sigma`` SEs: it is then clearly worse than zero yaw, which every study can
    choose, so a finer estimate of how much worse does not change the search. The
    reference's SE is 0, so it has always converged. An SE that is not known yet (NaN, fewer
    than two blocks) converges nothing.

    Args:
        gain_relative, gain_se_relative: (K,) gains and their paired SEs over P0.
        target_se: the SE target over P0.
        loss_sigma: the loss rule's number of SEs; None: the target alone.

    Returns:
        ((K,) converged, (K,) converged by the loss rule and not by the target).
    """
    gain = np.asarray(gain_relative, dtype=np.float64)
    se = np.asarray(gain_se_relative, dtype=np.float64)
    by_target = se <= target_se  # NaN compares False
    by_loss = np.zeros_like(by_target)
    if loss_sigma is not None:
        by_loss = (gain + loss_sigma * se < 0.0) & ~by_target
    return by_target | by_loss, by_loss
