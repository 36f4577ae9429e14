"""Fixtures for the engine tests: small analytic problems (no FLORIS: the engine is pure)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from service.engine import Engine, FidelityConfig, Observation, Problem


@pytest.fixture(autouse=True)
def _one_thread():
    # the machine is shared; one thread also keeps float reductions in a fixed order
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def bimodal(x: np.ndarray) -> float:
    """A two-turbine-like 1-D curve on [-40, 40] deg: dip at 0, global peak near +18 deg."""
    t = float(np.asarray(x, dtype=float)[0])
    return (
        1.0
        + 0.020 * np.exp(-(((t - 18.0) / 8.0) ** 2))
        + 0.015 * np.exp(-(((t + 18.0) / 8.0) ** 2))
        - 0.030 * np.exp(-((t / 6.0) ** 2))
    )


def bimodal_low(x: np.ndarray) -> float:
    """A biased cheap version of ``bimodal``."""
    t = float(np.asarray(x, dtype=float)[0])
    return 1.01 * bimodal(x) + 0.004 * np.sin(t / 10.0)


def observe(engine: Engine, candidates, functions) -> list[Observation]:
    """Evaluate candidates with ``functions[fidelity]``."""
    return [
        Observation(x=c.x, fidelity=c.fidelity, y=functions[c.fidelity](c.x), source=c.source)
        for c in candidates
    ]


@pytest.fixture
def sf_problem() -> Problem:
    return Problem(
        lower=(-40.0,),
        upper=(40.0,),
        fidelities=(FidelityConfig(name="gch", initial_points=3),),
        beta=4.0,
        tolerance_deg=0.5,
        seed=0,
    )


@pytest.fixture
def mf_problem() -> Problem:
    return Problem(
        lower=(-40.0, -40.0),
        upper=(40.0, 40.0),
        fidelities=(
            FidelityConfig(name="gauss", initial_points=8, gamma=8.0, max_in_flight=4),
            FidelityConfig(name="gch", initial_points=4, cost=10.0, max_in_flight=2),
        ),
        beta=1.0,
        tolerance_deg=0.5,
        seed=3,
    )


def mf_functions():
    def high(x):
        x = np.asarray(x, dtype=float)
        return float(np.exp(-(((x[0] - 15.0) / 20.0) ** 2) - ((x[1] + 5.0) / 25.0) ** 2))

    def low(x):
        x = np.asarray(x, dtype=float)
        return 0.9 * high(x) + 0.05 * np.sin(x[0] / 15.0)

    return [low, high]


@pytest.fixture
def analytic():
    """The helpers above, for test modules (importlib mode cannot import conftest)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        bimodal=bimodal, bimodal_low=bimodal_low, mf_functions=mf_functions, observe=observe
    )
