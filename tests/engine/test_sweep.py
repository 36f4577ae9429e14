"""The wake sweep and the farm geometry, on a small analytic wake model (no FLORIS)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import minimize

from service.engine import Candidate, Engine, FidelityConfig, Observation, Problem
from service.engine.geometry import WakeCone, downstream_sets, sweep_waves
from service.engine.strategies import AUTO_SWEEP_MIN_DIM, resolve_strategy

pytestmark = pytest.mark.unit

D = 126.0


def grid(rows: int, cols: int, sx: float, sy: float) -> tuple[tuple[float, float], ...]:
    return tuple((c * sx * D, r * sy * D) for r in range(rows) for c in range(cols))


class ToyFarm:
    """Gaussian wakes deflected by yaw, summed in squares; a yawed rotor loses cos^1.9.

    Powers depend on the layout in the wind frame of a westerly (270 deg) wind, or of
    ``wind_direction``; a secondary-steering-free stand-in for a wake model.
    """

    def __init__(self, layout, wind_direction: float = 270.0, shift: float = 0.0) -> None:
        xy = np.asarray(layout)
        phi = np.radians(wind_direction)
        towards = -np.array([np.sin(phi), np.cos(phi)])
        normal = np.array([-towards[1], towards[0]])
        self.along, self.across = xy @ towards / D, xy @ normal / D
        self.shift = shift  # the same farm with every yaw offset (a biased "low fidelity")

    def powers(self, yaw_deg: np.ndarray) -> np.ndarray:
        theta = np.radians(np.asarray(yaw_deg, dtype=float) - self.shift)
        dx = self.along[None, :] - self.along[:, None]  # [i, j]: j downstream of i
        dy = self.across[None, :] - self.across[:, None]
        ahead = dx > 0.1
        sigma = 0.3 + 0.04 * np.where(ahead, dx, 0.0)
        deflect = 0.6 * np.sin(theta)[:, None] * np.sqrt(np.where(ahead, dx, 0.0))
        amp = 0.35 * np.cos(theta)[:, None] ** 1.5 / (1 + 0.08 * np.where(ahead, dx, 0.0)) ** 2
        deficit = np.where(ahead, amp * np.exp(-((dy - deflect) ** 2) / (2 * sigma**2)), 0.0)
        speed = 1.0 - np.sqrt((deficit**2).sum(axis=0))
        return 1e6 * np.cos(theta) ** 1.9 * speed**3

    def observe(self, cand: Candidate) -> Observation:
        p = self.powers(np.asarray(cand.x))
        return Observation(
            x=cand.x,
            fidelity=cand.fidelity,
            y=float(p.sum()),
            source=cand.source,
            turbine_powers=tuple(p),
        )


def sweep_problem(layout, **changes) -> Problem:
    base = dict(
        lower=(-40.0,) * len(layout),
        upper=(40.0,) * len(layout),
        fidelities=(FidelityConfig(name="hf", initial_points=0, max_in_flight=64),),
        layout=layout,
        strategy="wake_sweep",
    )
    return Problem(**{**base, **changes})


def run(engine: Engine, farms, k: int = 64, limit: int = 10_000):
    obs = [farms[c.fidelity].observe(c) for c in engine.initial_design()]
    batches = []
    while not engine.should_stop(obs).stop and len(obs) < limit:
        cands = engine.suggest(obs, [], k=k)
        if not cands:
            break
        batches.append(cands)
        obs += [farms[c.fidelity].observe(c) for c in cands]
    return obs, batches


def test_downstream_sets_follow_the_wind_direction():
    row = grid(1, 4, 7, 7)
    west = downstream_sets(row, 270.0, D)
    assert west[0] == {1, 2, 3} and west[3] == set()
    east = downstream_sets(row, 90.0, D)  # wind from the east: the order reverses
    assert east[3] == {0, 1, 2} and east[0] == set()
    north = downstream_sets(row, 0.0, D)  # across the row: nobody in anybody's wake
    assert all(s == set() for s in north)


def test_neighbouring_rows_far_apart_are_outside_the_cone_near_but_inside_far():
    two_rows = grid(2, 10, 7, 7)
    sets = downstream_sets(two_rows, 270.0, D)
    assert 11 not in sets[0] and set(range(1, 10)) <= sets[0]
    wide = downstream_sets(two_rows, 270.0, D, WakeCone(half_width=1.5, spread=0.2))
    assert {17, 18, 19} <= wide[0]  # 49-63 D downstream the wider cone reaches the next row


def test_waves_of_a_grid_along_its_rows_are_its_columns():
    layout = grid(3, 4, 7, 7)
    controlled = list(range(12))
    waves = sweep_waves(controlled, layout, downstream_sets(layout, 270.0, D), 270.0)
    assert [sorted(w) for w in waves] == [[0, 4, 8], [1, 5, 9], [2, 6, 10], [3, 7, 11]]


def test_waves_of_a_diagonal_wind_never_share_a_cone():
    layout = grid(4, 4, 5, 5)
    sets = downstream_sets(layout, 225.0, D)
    waves = sweep_waves(list(range(16)), layout, sets, 225.0)
    assert sorted(v for w in waves for v in w) == list(range(16))
    for wave in waves:
        for a in wave:
            for b in wave:
                if a < b:
                    assert not ({a, *sets[a]} & {b, *sets[b]}), (a, b)


def test_auto_picks_the_sweep_for_farms_and_the_gp_otherwise():
    small = sweep_problem(grid(1, AUTO_SWEEP_MIN_DIM - 1, 7, 7), strategy="auto")
    big = sweep_problem(grid(2, AUTO_SWEEP_MIN_DIM, 7, 7), strategy="auto")
    no_layout = dataclasses.replace(big, layout=None, strategy="auto")
    assert resolve_strategy(small) == "gp"
    assert resolve_strategy(big) == "wake_sweep"
    assert resolve_strategy(no_layout) == "gp"
    two = (FidelityConfig(name="lf", initial_points=1), FidelityConfig(name="hf"))
    assert resolve_strategy(dataclasses.replace(small, fidelities=two)) == "wake_sweep"
    one_yaw = sweep_problem(
        grid(1, 2, 7, 7),
        strategy="auto",
        controlled=(0,),
        fidelities=two,
        lower=(-40.0,),
        upper=(40.0,),
    )
    assert resolve_strategy(one_yaw) == "gp"  # two turbines, one yaw: the paper's NARGP
    with pytest.raises(ValueError, match="unknown strategy 'nope'"):
        dataclasses.replace(big, strategy="nope")
    with pytest.raises(ValueError, match="needs Problem.layout"):
        Engine(dataclasses.replace(big, layout=None, strategy="wake_sweep"))


def test_sweep_passes_are_validated():
    with pytest.raises(ValueError, match="must be even"):
        sweep_problem(grid(1, 3, 7, 7), sweep_passes=(11, 9))
    with pytest.raises(ValueError, match="layout index"):
        sweep_problem(grid(1, 3, 7, 7), controlled=(0, 1, 5))


def test_sweep_reaches_the_optimum_of_a_3x4_farm_with_a_pass_per_column():
    layout = grid(3, 4, 6, 4)
    farm = ToyFarm(layout)
    engine = Engine(sweep_problem(layout))
    obs, batches = run(engine, [farm])
    decision = engine.should_stop(obs)
    assert decision.stop and decision.converged, decision
    assert "converged: wake sweep" in decision.reason
    base = farm.powers(np.zeros(12)).sum()
    gain = engine.best(obs).y / base - 1

    def loss(x):
        return -farm.powers(x).sum() / base

    # the same toy, optimised by L-BFGS-B from many starts (no structure used)
    rng = np.random.default_rng(0)
    starts = [np.full(12, s) for s in (-25.0, 25.0)] + list(rng.uniform(-30, 30, (12, 12)))
    best = min(minimize(loss, s, bounds=[(-40, 40)] * 12).fun for s in starts)
    assert gain > 0.05
    assert gain >= 0.995 * (-best - 1), (gain, -best - 1)
    # the 3 turbines of a column are varied together: a first pass costs 4 waves x 11 points
    assert len(engine._strategy.waves) == 4
    serial = 12 * sum(engine.problem.sweep_passes)  # Serial-Refine's count for one round
    assert len(obs) < serial, len(obs)


def test_sweep_is_deterministic_and_respects_pending_points():
    layout = grid(2, 3, 7, 5)
    farm = ToyFarm(layout, wind_direction=260.0)
    a_obs, a_batches = run(Engine(sweep_problem(layout, wind_direction=260.0)), [farm])
    b_obs, b_batches = run(Engine(sweep_problem(layout, wind_direction=260.0)), [farm])
    assert a_batches == b_batches and len(a_batches) > 3
    engine = Engine(sweep_problem(layout, wind_direction=260.0))
    obs = a_obs[: len(a_batches[0]) + 1]  # baseline + the first step
    first = engine.suggest(obs, [], k=64)
    assert first == a_batches[1]
    some = engine.suggest(obs, first[:3], k=64)
    assert some == first[3:]  # what is in flight is not proposed again
    assert engine.suggest(obs, first, k=64) == []  # the step waits for its points


def test_sweep_needs_turbine_powers():
    layout = grid(1, 3, 7, 7)
    engine = Engine(sweep_problem(layout))
    obs = [Observation(x=c.x, fidelity=0, y=1.0, source=c.source) for c in engine.initial_design()]
    with pytest.raises(ValueError, match="turbine powers; expected 3"):
        engine.suggest(obs, [])


def test_budget_stops_the_sweep_without_claiming_convergence():
    layout = grid(2, 4, 7, 7)
    fid = FidelityConfig(name="hf", initial_points=0, max_in_flight=64, max_evaluations=30)
    engine = Engine(sweep_problem(layout, fidelities=(fid,)))
    obs, _ = run(engine, [ToyFarm(layout)])
    decision = engine.should_stop(obs)
    assert len(obs) == 30
    assert decision.stop and not decision.converged and "max_evaluations" in decision.reason


def mf_run(layout, shift: float):
    low, high = ToyFarm(layout, shift=shift), ToyFarm(layout)
    fids = (
        FidelityConfig(name="lf", initial_points=0, max_in_flight=64),
        FidelityConfig(name="hf", initial_points=0, max_in_flight=64),
    )
    engine = Engine(sweep_problem(layout, fidelities=fids))
    obs, _ = run(engine, [low, high])
    return engine, obs


@pytest.mark.parametrize("shift", [1.0, 30.0])
def test_multi_fidelity_sweep_refines_a_faithful_low_answer_and_distrusts_a_misleading_one(
    shift,
):
    layout = grid(2, 4, 7, 7)
    engine, obs = mf_run(layout, shift)
    top = [o for o in obs if o.fidelity == 1]
    lf_answer = max((o for o in obs if o.fidelity == 0), key=lambda o: o.y).x
    assert [o.source for o in top[:2]] == ["baseline", "acquisition"]
    assert np.allclose(top[1].x, lf_answer, atol=1e-6)  # the low answer is tried first
    sf_engine = Engine(sweep_problem(layout))
    sf_obs, _ = run(sf_engine, [ToyFarm(layout)])
    reason = engine.should_stop(obs).reason
    # whatever the low fidelity says, the answer is as good as the single-fidelity one
    assert engine.best(obs).y >= 0.999 * sf_engine.best(sf_obs).y
    if shift == 1.0:
        assert "hf refined it" in reason, reason
        assert len(top) < 0.85 * len(sf_obs)  # a faithful low fidelity saves top evaluations
    else:
        assert "hf swept from zero yaw" in reason, reason
        assert len(top) <= len(sf_obs) + 1  # a misleading one costs one top evaluation


def test_partly_controlled_farm_judges_yaws_by_every_turbine_in_the_cone():
    layout = grid(1, 4, 6, 6)
    farm = ToyFarm(layout)

    class Partial:  # the design variables are the yaws of turbines 0 and 2
        def observe(self, cand):
            full = np.zeros(4)
            full[[0, 2]] = cand.x
            p = farm.powers(full)
            return Observation(
                x=cand.x,
                fidelity=0,
                y=float(p.sum()),
                source=cand.source,
                turbine_powers=tuple(p),
            )

    problem = sweep_problem(layout, controlled=(0, 2), lower=(-40.0,) * 2, upper=(40.0,) * 2)
    engine = Engine(problem)
    assert [list(s) for s in engine._strategy.judged] == [[0, 1, 2, 3], [2, 3]]
    obs, _ = run(engine, [Partial()])
    best = engine.best(obs)
    base = farm.powers(np.zeros(4)).sum()
    grid_best = max(
        farm.powers(np.array([a, 0.0, b, 0.0])).sum()
        for a in np.arange(-40, 40.1, 1.0)
        for b in np.arange(-40, 40.1, 1.0)
    )
    assert best.y / base - 1 >= (grid_best / base - 1) - 1e-3
