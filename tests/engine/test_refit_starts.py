"""Where a hyperparameter fit starts: a warm start never shuts out the default start of a
multi-start fit, and the highest level of a multi-fidelity surrogate is always fitted in full
(bench/mf_vs_sf.py --cases row2_5d: a chain of warm starts held the LES level in a basin its
data had left)."""

from __future__ import annotations

import numpy as np
import pytest

from service.engine import Engine, FidelityConfig, Observation, Problem
from service.engine.gp import GP, GPCore
from service.engine.nargp import NARGP

pytestmark = pytest.mark.unit


def _spy_starts(monkeypatch):
    """Record the starts each GPCore multi-start fit gets, and the default start's vector."""
    seen: list[tuple[list[np.ndarray], np.ndarray]] = []
    original = GPCore._multistart

    def spy(self, starts, bounds, maxiter, ftol):
        seen.append(([np.array(s) for s in starts], np.array(self._default)))
        return original(self, starts, bounds, maxiter, ftol)

    monkeypatch.setattr(GPCore, "_multistart", spy)
    return seen


def _has(starts: list[np.ndarray], vec: np.ndarray) -> bool:
    return any(s.shape == vec.shape and np.allclose(s, vec) for s in starts)


def test_a_warm_multistart_fit_also_starts_from_the_default(monkeypatch):
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (10, 1))
    # A warm start far from the default: a fit to data with a short lengthscale.
    state = GP(noise=0.01).fit(x, np.sin(25 * x[:, 0]), restarts=0).state_dict()
    y = np.sin(4 * x[:, 0])
    seen = _spy_starts(monkeypatch)
    GP(noise=0.01).fit(x, y, warm_start=state, restarts=2)
    starts, default = seen[-1]
    assert len(starts) == 4  # warm, default, two screened random draws
    assert not np.allclose(starts[0], default)  # the first is the warm start...
    assert _has(starts[1:], default)  # ...and the default is among the others
    GP(noise=0.01).fit(x, y, warm_start=state, restarts=0)
    starts, default = seen[-1]
    assert len(starts) == 1 and not _has(starts, default)  # a warm-only refit stays warm-only


def _two_level_data():
    rng = np.random.default_rng(1)
    x_lo = rng.uniform(-1, 1, (16, 1))
    x_hi = x_lo[:5]
    return [x_lo, x_hi], [np.sin(3 * x_lo[:, 0]), 1.1 * np.sin(3 * x_hi[:, 0]) + 0.2]


def _spy_restarts(monkeypatch, cls) -> list:
    """Record the ``restarts`` each call of ``cls.fit`` gets."""
    seen: list = []
    original = cls.fit

    def spy(self, *args, **kwargs):
        seen.append(kwargs["restarts"])
        return original(self, *args, **kwargs)

    monkeypatch.setattr(cls, "fit", spy)
    return seen


def test_nargp_takes_one_restart_count_per_level(monkeypatch):
    xs, ys = _two_level_data()
    counts = _spy_restarts(monkeypatch, GPCore)
    NARGP(seed=0, restarts=0).fit(xs, ys, restarts=[0, 2])
    assert counts == [0, 2]
    counts.clear()
    NARGP(seed=0, restarts=1).fit(xs, ys)
    assert counts == [1, 1]
    with pytest.raises(ValueError, match="expected 2 restart counts, got 3"):
        NARGP(seed=0).fit(xs, ys, restarts=[1, 1, 1])


def _observations(n_lo: int):
    xs = np.linspace(-30, 30, n_lo)
    lo = [Observation(x=(float(v),), fidelity=0, y=1e6 * (1 + 0.01 * np.sin(v / 10))) for v in xs]
    hi = [
        Observation(x=(float(v),), fidelity=1, y=1e6 * (1 + 0.012 * np.sin(v / 9)))
        for v in (-25.0, -5.0, 0.0, 12.0)
    ]
    return lo + hi


def test_the_engine_always_refits_the_highest_level_in_full(monkeypatch):
    problem = Problem(
        lower=(-30.0,),
        upper=(30.0,),
        fidelities=(
            FidelityConfig(name="gch", cost=1.0, initial_points=4),
            FidelityConfig(name="les", cost=100.0, initial_points=2),
        ),
        seed=0,
    )
    engine = Engine(problem, restarts=2, refit_growth=10.0, n_raw=64, n_starts=2)
    asked = _spy_restarts(monkeypatch, NARGP)
    engine.fit(_observations(11))  # 15 observations, the first fit: full
    engine.fit(_observations(12))  # 16: no power of 10 crossed, warm-started
    assert asked == [[2, 2], [0, 2]]
