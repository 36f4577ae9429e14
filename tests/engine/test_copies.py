"""A repeat's copied result counts as an evaluation, but the surrogate is fitted without it.

Session 10's MF arm on the D/8 LES took 12.13 deg once and then twice more as repeats (one
precursor: the same realisation). Fitted as three measurements, the copies cut that point's
noise variance to a third and pulled the posterior to it; they carry no new information.
"""

from __future__ import annotations

import numpy as np
import pytest

from service.engine import Engine, FidelityConfig, Observation, Problem

pytestmark = pytest.mark.unit


def _problem(finish: int = 30) -> Problem:
    return Problem(
        finish_evaluations=finish,
        lower=[-40.0],
        upper=[40.0],
        fidelities=[FidelityConfig(name="les", initial_points=3, max_evaluations=20)],
        tolerance_deg=0.5,
        seed=0,
    )


def _runs() -> list[Observation]:
    xs = [-25.0, 0.0, 8.0, 30.0, 12.0]
    ys = [0.990, 1.000, 1.003, 0.97, 1.004]
    se = [0.003, 0.0, 0.001, 0.005, 0.002]
    return [
        Observation(
            x=(x,), fidelity=0, y=y, noise=s, source="baseline" if x == 0 else "acquisition"
        )
        for x, y, s in zip(xs, ys, se, strict=True)
    ]


def test_an_observation_names_its_copy_kind():
    assert Observation(x=(1.0,), fidelity=0, y=1.0).repeat is None
    for kind in ("same", "mirror"):
        assert Observation(x=(1.0,), fidelity=0, y=1.0, repeat=kind).repeat == kind
    with pytest.raises(ValueError, match="repeat"):
        Observation(x=(1.0,), fidelity=0, y=1.0, repeat="twice")


def test_copies_leave_the_posterior_where_the_runs_put_it():
    runs = _runs()
    last = runs[-1]
    same = Observation(x=last.x, fidelity=0, y=last.y, noise=last.noise, repeat="same")
    grid = np.linspace(-40.0, 40.0, 41)[:, None]

    plain = Engine(_problem())
    mean, std = plain.predict(grid, observations=runs)
    with_copies = Engine(_problem())
    mean_c, std_c = with_copies.predict(grid, observations=[*runs, same, same])
    np.testing.assert_allclose(mean_c, mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(std_c, std, rtol=0, atol=1e-12)
    assert with_copies.measurements([*runs, same, same]) == runs

    # the same copies fitted as measurements (what the engine did before): tighter at 12 deg
    measured = Engine(_problem())
    as_runs = [*runs, *(Observation(x=last.x, fidelity=0, y=last.y, noise=last.noise),) * 2]
    _, std_m = measured.predict(np.array([[12.0]]), observations=as_runs)
    _, std_at = plain.predict(np.array([[12.0]]), observations=runs)
    assert std_m[0] < 0.8 * std_at[0]


def test_a_mirror_copy_is_data_only_for_a_surrogate_without_the_symmetry():
    runs = _runs()
    image = Observation(x=(-12.0,), fidelity=0, y=1.004, noise=0.002, repeat="mirror")
    assert Engine(_problem()).measurements([*runs, image]) == [*runs, image]
    assert Engine(_problem(), mirror=(0,)).measurements([*runs, image]) == runs


def test_copies_still_count_for_the_stopping_rule_and_the_budget():
    runs = _runs()
    last = runs[-1]
    copy = Observation(x=last.x, fidelity=0, y=last.y, noise=last.noise, repeat="same")
    engine = Engine(_problem(finish=0))  # the paper's rule: stop at lambda
    assert not engine.should_stop(runs).stop
    decision = engine.should_stop([*runs, copy])  # lambda met through the copy: 0 deg apart
    assert decision.stop and decision.converged and "differ by 0 deg" in decision.reason
    budget = Problem(
        lower=[-40.0],
        upper=[40.0],
        fidelities=[FidelityConfig(name="les", initial_points=3, max_evaluations=6)],
        tolerance_deg=0.01,
        seed=0,
    )
    far = Observation(x=(-30.0,), fidelity=0, y=0.98, noise=0.004, repeat="mirror")
    assert Engine(budget).should_stop([*runs, far]).reason.startswith("budget")
