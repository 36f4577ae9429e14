from __future__ import annotations

import numpy as np
import pytest

from service.engine import FidelityConfig, Problem
from service.engine.design import initial_points, latin_hypercube, maximin_subset

pytestmark = pytest.mark.unit


def test_problem_is_frozen_and_keyword_only():
    p = Problem(lower=[-40], upper=[40], fidelities=[FidelityConfig(name="gch")])
    assert p.lower == (-40.0,) and p.fidelities[0].name == "gch" and p.dim == 1
    with pytest.raises(AttributeError):
        p.beta = 2.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        Problem((-40.0,), (40.0,), (FidelityConfig(name="gch"),))  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"lower": (10.0,), "upper": (-10.0,)},
            r"Problem.lower\[0\]=10.0 must be < Problem.upper\[0\]",
        ),
        ({"lower": (0.0, 1.0), "upper": (1.0,)}, "lower has 2 entries but upper has 1"),
        ({"lower": (float("nan"),), "upper": (1.0,)}, r"Problem.lower\[0\]: expected a finite"),
        ({"kernel": "cubic"}, "Problem.kernel: expected one of"),
        ({"fidelities": ()}, "expected at least one FidelityConfig"),
        (
            {"fidelities": (FidelityConfig(name="a"), FidelityConfig(name="a"))},
            "names must be unique",
        ),
        ({"max_cost": -1.0}, "Problem.max_cost"),
    ],
)
def test_problem_errors_name_the_field(kwargs, message):
    base = {"lower": (-1.0,), "upper": (1.0,), "fidelities": (FidelityConfig(name="f"),)}
    with pytest.raises(ValueError, match=message):
        Problem(**{**base, **kwargs})


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"cost": 0.0}, r"\.cost: expected > 0"),
        ({"noise": -1.0}, r"\.noise"),
        ({"max_in_flight": 0}, r"\.max_in_flight"),
        ({"max_evaluations": 0}, r"\.max_evaluations"),
        ({"initial_points": 1.5}, r"\.initial_points"),
    ],
)
def test_fidelity_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FidelityConfig(name="les", **kwargs)


def test_betas_follow_gamma():
    p = Problem(
        lower=(-1.0,),
        upper=(1.0,),
        fidelities=(FidelityConfig(name="lo", gamma=8.0), FidelityConfig(name="hi", gamma=3.0)),
        beta=0.5,
    )
    assert p.betas() == (4.0, 0.5)  # the top's gamma is ignored: beta_M = beta
    assert p.fidelity_index("hi") == 1
    with pytest.raises(ValueError, match="unknown fidelity 'x'"):
        p.fidelity_index("x")


def test_latin_hypercube_is_seeded_stratified_and_inside_the_box():
    a = latin_hypercube(10, [-40, 0], [40, 5], seed=1)
    b = latin_hypercube(10, [-40, 0], [40, 5], seed=1)
    c = latin_hypercube(10, [-40, 0], [40, 5], seed=2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert (a >= [-40, 0]).all() and (a <= [40, 5]).all()
    # one point per stratum in every dimension
    for j, (lo, hi) in enumerate([(-40, 40), (0, 5)]):
        strata = np.floor((a[:, j] - lo) / (hi - lo) * 10).astype(int)
        assert sorted(strata) == list(range(10))


def test_maximin_subset_spreads_points():
    grid = np.linspace(0, 1, 11)[:, None]
    idx = maximin_subset(grid, 3)
    assert sorted(grid[idx, 0].tolist()) == [0.0, 0.5, 1.0]
    with pytest.raises(ValueError, match="expected 0 <= k <= 11"):
        maximin_subset(grid, 12)


def test_nested_design_is_a_subset_and_unnested_is_not():
    fids = (
        FidelityConfig(name="lo", initial_points=12),
        FidelityConfig(name="hi", initial_points=4),
    )
    nested = initial_points(Problem(lower=(-40.0,) * 3, upper=(40.0,) * 3, fidelities=fids, seed=5))
    assert nested[0].shape == (12, 3) and nested[1].shape == (4, 3)
    assert all(any(np.array_equal(h, lo) for lo in nested[0]) for h in nested[1])
    free = initial_points(
        Problem(lower=(-40.0,) * 3, upper=(40.0,) * 3, fidelities=fids, seed=5, nested=False)
    )
    assert not any(np.array_equal(h, lo) for h in free[1] for lo in free[0])
