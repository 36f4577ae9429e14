"""FLORIS evaluator: batching is exact, wake models behave as their physics says."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from service.evaluators import EvaluationResult, EvaluatorUnavailable, get_evaluator
from service.evaluators.floris import WAKE_MODELS, FlorisEvaluator
from service.spec import load_spec

pytestmark = pytest.mark.unit

D = 126.0


def two_turbine_spec(wake_models=("gauss", "gch"), layout_y=(0.0, 0.0), spacing=7 * D):
    fidelities = [
        {"name": m, "evaluator": "floris", "wake_model": m, "initial_points": 3}
        for m in wake_models
    ]
    return load_spec(
        {
            "name": "t",
            "farm": {"layout_x": [0.0, spacing], "layout_y": list(layout_y)},
            "controls": {"turbines": [0], "yaw_bound": 40.0},
            "fidelities": fidelities,
            "optimizer": {"gamma": [8.0] * (len(fidelities) - 1)},
        }
    )


@pytest.fixture(scope="module")
def row_spec():
    from pathlib import Path

    return load_spec(Path(__file__).resolve().parents[2] / "cases" / "horns_rev_row.yaml")


def test_registry_returns_the_floris_evaluator():
    ev = get_evaluator("floris")
    assert isinstance(ev, FlorisEvaluator) and ev.name == "floris"
    assert get_evaluator("floris") is ev
    with pytest.raises(EvaluatorUnavailable, match="unknown evaluator 'rans'"):
        get_evaluator("rans")
    with pytest.raises(EvaluatorUnavailable, match="REST API"):
        get_evaluator("external").evaluate(None, two_turbine_spec().highest, np.zeros((1, 2)))


@pytest.mark.parametrize("wake_model", sorted(WAKE_MODELS))
def test_batched_equals_one_by_one(row_spec, wake_model):
    """One batched FLORIS run of n yaw sets gives the same powers as n single runs."""
    ev = get_evaluator("floris")
    fidelity = row_spec.highest.model_copy(update={"wake_model": wake_model})
    rng = np.random.default_rng(1)
    yaw = rng.uniform(-30.0, 30.0, size=(4, row_spec.n_turbines))
    batched = ev.evaluate(row_spec, fidelity, yaw)
    single = [ev.evaluate(row_spec, fidelity, y[None, :])[0] for y in yaw]
    assert len(batched) == 4 and all(isinstance(r, EvaluationResult) for r in batched)
    pb = np.array([r.turbine_powers for r in batched])
    ps = np.array([r.turbine_powers for r in single])
    np.testing.assert_allclose(pb, ps, rtol=1e-9, atol=0.0)
    np.testing.assert_allclose([r.farm_power for r in batched], pb.sum(axis=1), rtol=1e-12)
    assert pb.shape == (4, 10) and np.all(pb > 0) and np.all(pb < 5.3e6)
    assert batched[0].extra["batch_size"] == 4 and batched[0].extra["wake_model"] == wake_model


def test_repeated_calls_reuse_conditions_exactly(row_spec):
    """Same batch size and inflow as the last call: only the yaws are re-set (fast path);
    the powers equal those of a fresh evaluator that re-initialises FLORIS."""
    warm, rng = FlorisEvaluator(), np.random.default_rng(2)
    for _ in range(2):
        yaw = rng.uniform(-25.0, 25.0, size=(4, row_spec.n_turbines))
        again = warm.evaluate(row_spec, row_spec.highest, yaw)
        fresh = FlorisEvaluator().evaluate(row_spec, row_spec.highest, yaw)
        assert [r.turbine_powers for r in again] == [r.turbine_powers for r in fresh]
    faster = row_spec.model_copy(
        update={"inflow": row_spec.inflow.model_copy(update={"wind_speed": 9.0})}
    )
    (r9,) = warm.evaluate(faster, faster.highest, yaw[:1])
    (r9_fresh,) = FlorisEvaluator().evaluate(faster, faster.highest, yaw[:1])
    assert r9.turbine_powers == r9_fresh.turbine_powers != again[0].turbine_powers


def test_model_is_built_once_and_cached(row_spec):
    ev = FlorisEvaluator()
    yaw = np.zeros((2, row_spec.n_turbines))
    ev.evaluate(row_spec, row_spec.highest, yaw)
    fm = ev.model_for(row_spec, row_spec.highest)
    ev.evaluate(row_spec, row_spec.highest, yaw)
    assert ev.model_for(row_spec, row_spec.highest) is fm and len(ev._models) == 1


def test_aligned_zero_yaw_power_matches_the_nrel_5mw_curve():
    """Upstream turbine sees 8.2 m/s: its power is the NREL 5MW curve there (about 1.9 MW)."""
    spec = two_turbine_spec()
    for fidelity in spec.fidelities:
        (r,) = get_evaluator("floris").evaluate(spec, fidelity, np.zeros((1, 2)))
        assert r.turbine_powers[0] == pytest.approx(1.90e6, rel=0.02)
        assert 0.4 < r.turbine_powers[1] / r.turbine_powers[0] < 0.95  # waked


def test_positive_yaw_deflects_the_wake_towards_positive_y():
    """FLORIS's sign convention, which the project keeps: +yaw moves the wake to +y."""
    spec = two_turbine_spec(layout_y=(0.0, 0.5 * D))
    ev = get_evaluator("floris")
    for fidelity in spec.fidelities:
        plus, minus = ev.evaluate(spec, fidelity, np.array([[20.0, 0.0], [-20.0, 0.0]]))
        assert plus.turbine_powers[1] > 1.05 * minus.turbine_powers[1]
        assert plus.turbine_powers[0] == pytest.approx(minus.turbine_powers[0], rel=1e-9)


def test_gch_yaw_added_recovery_raises_downstream_power():
    """With the same upstream yaw, GCH (secondary steering + yaw-added recovery) gives the
    downstream turbine more power than plain Gauss; at zero yaw they nearly agree."""
    spec = two_turbine_spec()
    ev = get_evaluator("floris")
    gauss, gch = spec.fidelities
    yaw = np.array([[0.0, 0.0], [20.0, 0.0], [-20.0, 0.0]])
    pg = np.array([r.turbine_powers for r in ev.evaluate(spec, gauss, yaw)])
    ph = np.array([r.turbine_powers for r in ev.evaluate(spec, gch, yaw)])
    np.testing.assert_allclose(ph[0], pg[0], rtol=5e-3)  # only the weak wake-rotation term differs
    assert np.all(ph[1:, 1] > pg[1:, 1] * 1.005)
    # yawing upstream raises the downstream turbine's power in both models
    assert np.all(pg[1:, 1] > pg[0, 1]) and np.all(ph[1:, 1] > ph[0, 1])
    # the yawed turbine itself loses roughly cos^1.88 of its power
    assert ph[1, 0] / ph[0, 0] == pytest.approx(np.cos(np.radians(20.0)) ** 1.88, rel=0.01)


def test_jensen_top_hat_vs_gauss_lateral_profile():
    """A turbine 1.2 D off the wake centre line: Jensen's top-hat wake (width D + 2 k x,
    k = 0.05, half-width 0.85 D at 7D) misses it, the Gaussian wake still slows it down."""
    spec = two_turbine_spec(wake_models=("jensen", "gauss"), layout_y=(0.0, 1.2 * D))
    ev = get_evaluator("floris")
    jensen, gauss = spec.fidelities
    (rj,) = ev.evaluate(spec, jensen, np.zeros((1, 2)))
    (rg,) = ev.evaluate(spec, gauss, np.zeros((1, 2)))
    assert rj.turbine_powers[1] > rg.turbine_powers[1]
    assert rj.turbine_powers[1] / rj.turbine_powers[0] > 0.97


def test_all_wake_models_run_and_differ(row_spec):
    ev = get_evaluator("floris")
    yaw = np.zeros((1, row_spec.n_turbines))
    farm = {
        m: ev.evaluate(row_spec, row_spec.highest.model_copy(update={"wake_model": m}), yaw)[
            0
        ].farm_power
        for m in WAKE_MODELS
    }
    first = 1.90e6 * 10
    assert all(0.3 * first < p < 0.9 * first for p in farm.values()), farm
    assert len({round(p) for p in farm.values()}) == len(farm)


def test_bad_yaw_shapes_are_refused(row_spec):
    ev = get_evaluator("floris")
    with pytest.raises(ValueError, match=r"\(n, 10\)"):
        ev.evaluate(row_spec, row_spec.highest, np.zeros((2, 3)))
    bad = np.zeros((1, 10))
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ev.evaluate(row_spec, row_spec.highest, bad)
    assert ev.evaluate(row_spec, row_spec.highest, np.zeros((0, 10))) == []


def test_inflow_is_taken_from_the_study():
    spec = two_turbine_spec()
    faster = load_spec(
        copy.deepcopy(spec.model_dump()) | {"inflow": {"wind_speed": 9.0, "wind_direction": 270.0}}
    )
    ev = get_evaluator("floris")
    (slow,) = ev.evaluate(spec, spec.highest, np.zeros((1, 2)))
    (fast,) = ev.evaluate(faster, faster.highest, np.zeros((1, 2)))
    # below rated, power grows roughly like U^3
    ratio = fast.turbine_powers[0] / slow.turbine_powers[0]
    assert ratio == pytest.approx((9.0 / 8.2) ** 3, rel=0.08)
