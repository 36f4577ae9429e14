"""The wake-width fit of bench/les_wake_validation.py on synthetic deficits with known sigma."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

from les_wake_validation import wake_widths  # noqa: E402

pytestmark = pytest.mark.unit

D, LY, U_INF, X_T, Y_T = 126.0, 882.0, 8.0, 378.0, 441.0


def synthetic_slice(
    k_star: float, background: float, streaks: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hub slice of a Gaussian wake sigma = (k* x/D + 0.3) D on a uniform background deficit,
    in an inflow with streaks of amplitude `streaks` [m/s] fixed in y (two per period)."""
    x = np.arange(86) * 2142.0 / 86
    y = np.arange(36) * LY / 36
    distance = np.clip((x - X_T) / D, 0.0, None)
    sigma = (k_star * distance + 0.3) * D
    amplitude = np.where(distance > 0, 2.0 / (1.0 + distance) ** 0.5, 0.0)
    yy = (y[None, :] - Y_T - 20.0) / sigma[:, None]  # the wake off the hub line by 20 m
    deficit = (
        amplitude[:, None] * np.exp(-0.5 * yy**2) + np.where(distance > 0, background, 0.0)[:, None]
    )
    inflow = U_INF + streaks * np.cos(2 * np.pi * 2 * (y - Y_T + 150.0) / LY)
    return x, y, inflow[None, :] - deficit


@pytest.mark.parametrize("background", [0.0, -0.4])
def test_fit_with_a_background_recovers_k_star(background):
    x, y, u = synthetic_slice(0.035, background)
    distance, sigma, amplitude, offset = wake_widths(x, y, u, U_INF, X_T, D, Y_T, LY)
    window = (distance >= 4) & (distance <= 10)
    k_star, epsilon = np.polyfit(distance[window], sigma[window], 1)
    assert k_star == pytest.approx(0.035, rel=1e-3)
    assert epsilon == pytest.approx(0.3, rel=1e-3)
    assert offset[window] * U_INF == pytest.approx(background, abs=1e-6)


def test_fit_without_a_background_takes_a_faster_bypass_for_a_narrower_wake():
    # what the LES shows in a 7D-wide periodic domain: the flow beside the wake is faster
    x, y, u = synthetic_slice(0.035, -0.4)
    distance, sigma, _, _ = wake_widths(x, y, u, U_INF, X_T, D, Y_T, LY, offset=False)
    window = (distance >= 4) & (distance <= 10)
    k_star = np.polyfit(distance[window], sigma[window], 1)[0]
    assert k_star < 0.02  # biased low: the pure Gaussian fit is not a measure of k*


def test_fit_against_the_upstream_profile_is_not_misled_by_streaks():
    x, y, u = synthetic_slice(0.035, 0.0, streaks=0.3)
    upstream = u[int(np.argmin(abs(x - (X_T - 2 * D))))]
    distance, sigma, _, _ = wake_widths(x, y, u, U_INF, X_T, D, Y_T, LY, reference=upstream)
    window = (distance >= 4) & (distance <= 10)
    assert np.polyfit(distance[window], sigma[window], 1)[0] == pytest.approx(0.035, rel=1e-3)
    # against a uniform U_inf the same wake's width follows the streaks
    distance, sigma, _, _ = wake_widths(x, y, u, U_INF, X_T, D, Y_T, LY)
    window = (distance >= 4) & (distance <= 10)
    assert abs(np.polyfit(distance[window], sigma[window], 1)[0] - 0.035) > 0.005
