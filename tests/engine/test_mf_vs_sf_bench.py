"""The harness of ``bench/mf_vs_sf.py``: its LES stand-in, and one MF / SF pair on it."""

from __future__ import annotations

import numpy as np
import pytest

from tests.les_turbines.benches import load_bench

pytestmark = pytest.mark.integration


def _bench():
    module = load_bench("mf_vs_sf")
    module._register()  # its evaluator reads this module's SETTINGS
    return module


def test_the_stand_in_is_one_mirror_symmetric_realisation_with_the_les_kind_of_error():
    bench = _bench()
    bench.SETTINGS["realisation"] = 3
    x = np.array([15.0])
    assert bench._error(x) == bench._error(-x)  # mirrored members: one ensemble for +-theta
    assert bench._error(x) != pytest.approx(bench._error(x + 0.5), abs=1e-9)
    assert bench._error(x) == pytest.approx(bench._error(x + 0.01), abs=0.01)  # smooth in yaw
    bench.SETTINGS["realisation"] = 4
    other = bench._error(x)
    bench.SETTINGS["realisation"] = 3
    assert other != bench._error(x)  # another realisation, another error
    assert bench._se(np.zeros(1)) == 0.0  # the paired reference itself
    assert bench._se(np.array([10.0])) == pytest.approx(0.00066)
    assert bench._se(np.array([25.0])) == pytest.approx(0.0028, rel=0.02)

    sf = bench.specs("row2", 3)["sf"]
    from service.evaluators import get_evaluator

    evaluator = get_evaluator("bench_les_standin")
    zero, yawed = evaluator.evaluate(sf, sf.fidelities[0], sf.full_yaw(np.array([[0.0], [x[0]]])))
    assert zero.extra["gain_relative"] == 0.0 and zero.extra["gain_se_relative"] == 0.0
    noise_free = bench.true_gain(sf, x)
    assert yawed.extra["gain_relative"] == pytest.approx(
        noise_free + bench._se(x) * bench._error(x)
    )
    assert yawed.extra["mirror_turbines"] == [0, 1]
    # the stand-in is fitted to the D/8 LES's gains: its peak is away from GCH's 12.48 deg
    peak = max(np.arange(0.0, 30.0, 0.25), key=lambda t: bench.true_gain(sf, np.array([t])))
    assert 13.25 <= peak <= 14.25
    assert bench.true_gain(sf, np.array([peak])) == pytest.approx(0.00426, rel=0.03)
    assert bench.true_gain(sf, -x) == pytest.approx(bench.true_gain(sf, x), abs=1e-15)
    for theta, les, se in ((10.0, 0.0033, 0.0007), (20.0, 0.00007, 0.0019), (25.0, -0.011, 0.0028)):
        assert bench.true_gain(sf, np.array([theta])) == pytest.approx(les, abs=se)


def test_one_realisation_of_mf_against_sf_on_two_turbines():
    bench = _bench()
    out = bench.run_case("row2", [0], verbose=False)
    row = out["realisations"]["0"]
    mf, sf = row["mf"], row["sf"]
    assert mf["les_evaluations"] <= 7 and sf["les_evaluations"] <= 20
    assert mf["les_runs"] <= mf["les_evaluations"]  # repeats are not runs
    assert row["gain_ratio"] == mf["gain_pct"] / sf["gain_pct"]
    # scored noise-free: MF at 95 % of SF's gain (the target) with fewer LES runs,
    # both within 10 % of the stand-in's optimum (MF's pick leans to GCH's 12.48 deg)
    assert row["gain_ratio"] >= 0.95 and mf["les_runs"] < sf["les_runs"]
    for arm in (mf, sf):
        assert arm["gain_pct"] >= 0.9 * out["optimum"]["gain_pct"]
    assert 11.0 <= mf["pick_x"][0] <= 13.5
    assert out["reached_095"] == 1


def test_the_recommendation_does_not_take_a_noisy_edge_its_mean_reverts_at():
    """The flat-tailed variant, realisation 4: MF's LES runs at -40 deg measured -0.36 +-
    0.59 %; there the surrogate's mean reverts towards its prior, above better-known points.
    The largest mean is that edge; mean - SD (loop.RECOMMEND_RISK) is a point with a gain."""
    from service import loop
    from service.engine.suggest import Engine
    from service.runner import _record, run_local

    bench = _bench()
    bench.SETTINGS.update(warp=0.69, scale=0.64, tail=0.0, realisation=4)
    spec = bench.specs("row2", 4)["mf"]
    records = [_record(h) for h in run_local(spec)["history"]]
    top = sorted({r.x for r in records if r.level == 1 and r.succeeded})
    engine = Engine(spec.to_problem(spec.seed))
    mean, sd = engine.predict(np.array(top), observations=loop.observations(records))
    assert top[int(np.argmax(mean))] == (-40.0,)  # what the posterior mean alone would take
    pick = loop.recommend(spec, records, seed=spec.seed)
    k = int(np.argmax(mean - loop.RECOMMEND_RISK * sd))
    assert pick["x"] == list(top[k]) and top[k] != (-40.0,)
    assert (
        bench.true_gain(spec, np.array(pick["x"]))
        > 0.001
        > bench.true_gain(spec, np.array([-40.0]))
    )
