from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from service.engine import Candidate, Engine, FidelityConfig, Observation, Problem

pytestmark = pytest.mark.unit


def observe(engine, candidates, functions):
    return [
        Observation(x=c.x, fidelity=c.fidelity, y=functions[c.fidelity](c.x), source=c.source)
        for c in candidates
    ]


def run_loop(engine: Engine, functions, max_iter: int):
    obs = observe(engine, engine.initial_design(), functions)
    proposals = []
    for _ in range(max_iter):
        (cand,) = engine.suggest(obs, [])
        proposals.append(cand)
        obs += observe(engine, [cand], functions)
        if engine.should_stop(obs, []).stop:
            break
    return obs, proposals


def test_initial_design_has_lhs_points_and_the_zero_yaw_baseline(mf_problem):
    design = Engine(mf_problem).initial_design()
    assert [c.fidelity for c in design].count(0) == 8
    assert [c.fidelity for c in design].count(1) == 5
    assert design[-1] == Candidate(x=(0.0, 0.0), fidelity=1, source="baseline")
    assert design == Engine(mf_problem).initial_design()


def test_single_fidelity_finds_the_global_peak_of_a_bimodal_curve(sf_problem, analytic):
    engine = Engine(sf_problem)
    obs, proposals = run_loop(engine, [analytic.bimodal], max_iter=30)
    decision = engine.should_stop(obs, [])
    assert decision.stop and decision.converged, decision
    best = engine.best(obs)
    assert best is not None and abs(best.x[0] - 18.0) < 1.0, best  # not the -18 deg local peak
    assert all(-40.0 <= c.x[0] <= 40.0 for c in proposals)


def test_same_seed_same_inputs_same_proposals(mf_problem, analytic):
    funcs = analytic.mf_functions()
    a_obs, a_prop = run_loop(Engine(mf_problem), funcs, max_iter=5)
    b_obs, b_prop = run_loop(Engine(mf_problem), funcs, max_iter=5)
    assert a_prop == b_prop
    # a fresh engine loading the saved warm-start state proposes what the original proposes
    engine = Engine(mf_problem)
    engine.suggest(a_obs[:-1], [])
    state = json.loads(json.dumps(engine.state_dict()))
    restored = Engine(mf_problem)
    restored.load_state_dict(state)
    assert restored.suggest(a_obs, []) == engine.suggest(a_obs, [])
    # another seed gives another design
    other = Engine(
        Problem(**{**mf_problem.__dict__, "seed": 4} if False else _reseed(mf_problem, 4))
    )
    assert other.initial_design() != Engine(mf_problem).initial_design()


def _reseed(problem: Problem, seed: int) -> dict:
    return {
        "lower": problem.lower,
        "upper": problem.upper,
        "fidelities": problem.fidelities,
        "beta": problem.beta,
        "tolerance_deg": problem.tolerance_deg,
        "seed": seed,
    }


def test_pending_points_are_never_duplicated_and_batches_are_spread(mf_problem, analytic):
    funcs = analytic.mf_functions()
    engine = Engine(mf_problem)
    obs = observe(engine, engine.initial_design(), funcs)
    first = engine.suggest(obs, [], k=1)
    batch = engine.suggest(obs, first, k=3)
    everything = first + batch
    lower, span = (
        np.array(mf_problem.lower),
        np.array(mf_problem.upper) - np.array(mf_problem.lower),
    )
    for i, a in enumerate(everything):
        assert all(
            lo <= v <= hi for v, lo, hi in zip(a.x, mf_problem.lower, mf_problem.upper, strict=True)
        )
        for b in everything[i + 1 :]:
            if a.fidelity == b.fidelity:
                gap = np.linalg.norm(
                    (np.array(a.x) - lower) / span - (np.array(b.x) - lower) / span
                )
                assert gap > 1e-3, (a, b)
    # Without the pending point the engine proposes it again (deterministic); with it, the
    # fantasy at that point flattens the acquisition around it, so the next proposal of its
    # fidelity lands well away from it, not merely outside the duplicate filter's 1e-3.
    assert engine.suggest(obs, [], k=1) == first
    same = [b for b in batch if b.fidelity == first[0].fidelity]
    gaps = [np.linalg.norm((np.array(b.x) - np.array(first[0].x)) / span) for b in same]
    assert same and min(gaps) > 0.05, gaps


def test_max_in_flight_and_max_evaluations_limit_the_fidelities(mf_problem, analytic):
    funcs = analytic.mf_functions()
    engine = Engine(mf_problem)
    obs = observe(engine, engine.initial_design(), funcs)
    hf_pending = [Candidate(x=(10.0, -5.0), fidelity=1), Candidate(x=(20.0, 0.0), fidelity=1)]
    out = engine.suggest(obs, hf_pending, k=6)
    assert len(out) == 4 and all(c.fidelity == 0 for c in out)  # 2 HF in flight = its limit
    problem = Problem(
        lower=mf_problem.lower,
        upper=mf_problem.upper,
        fidelities=(
            FidelityConfig(name="gauss", initial_points=8, gamma=8.0, max_evaluations=8),
            FidelityConfig(name="gch", initial_points=4, max_evaluations=7),
        ),
        seed=3,
    )
    engine = Engine(problem)
    obs = observe(engine, engine.initial_design(), funcs)  # 8 LF (spent), 5 HF
    out = engine.suggest(obs, [], k=5)
    assert [c.fidelity for c in out] == [1]  # max_in_flight = 1 and LF has no budget left
    out2 = engine.suggest(obs, out, k=5)
    assert out2 == []  # 5 done + 1 pending + 1 more would be 7: the last slot
    # ... is in fact still free: one more HF may be proposed once the pending one is done
    done = obs + observe(engine, out, funcs)
    assert [c.fidelity for c in engine.suggest(done, [], k=2)] == [1]
    decision = engine.should_stop(done + observe(engine, engine.suggest(done, []), funcs), [])
    assert decision.stop and not decision.converged and "max_evaluations = 7" in decision.reason


def test_lambda_criterion_uses_consecutive_highest_fidelity_acquisition_points(mf_problem):
    engine = Engine(dataclasses.replace(mf_problem, finish_evaluations=0))  # the paper's rule
    obs = [
        Observation(x=(10.0, 10.0), fidelity=1, y=1.0, source="initial"),
        Observation(x=(10.2, 10.0), fidelity=1, y=1.0, source="initial"),
        Observation(x=(5.0, 5.0), fidelity=1, y=1.0, source="acquisition"),
    ]
    assert not engine.should_stop(obs, []).stop  # initial points do not count
    obs.append(Observation(x=(5.5, 5.2), fidelity=0, y=1.0, source="acquisition"))
    assert not engine.should_stop(obs, []).stop  # nor do lower-fidelity ones
    # ||(0.9, 0.6)|| / N = 1.08 / 2 = 0.54: not below lambda = 0.5
    obs.append(Observation(x=(5.9, 5.6), fidelity=1, y=1.0, source="acquisition"))
    assert not engine.should_stop(obs, []).stop
    obs.append(Observation(x=(6.3, 5.9), fidelity=1, y=1.0, source="acquisition"))  # 0.25
    decision = engine.should_stop(obs, [])
    assert decision.stop and decision.converged and "lambda = 0.5" in decision.reason


def _lambda_met(problem: Problem) -> list[Observation]:
    """Observations whose last two highest-fidelity acquisition points meet lambda."""
    return [
        Observation(x=(10.0, 10.0), fidelity=0, y=1.0, source="initial"),
        Observation(x=(-10.0, 20.0), fidelity=0, y=0.9, source="initial"),
        Observation(x=(10.0, 10.0), fidelity=1, y=1.1, source="initial"),
        Observation(x=(0.0, 0.0), fidelity=1, y=1.0, source="baseline"),
        Observation(x=(5.0, 5.0), fidelity=1, y=1.2, source="acquisition"),
        Observation(x=(5.4, 5.3), fidelity=1, y=1.21, source="acquisition"),  # 0.25 < 0.5
    ]


def test_finishing_phase_after_lambda_proposes_highest_fidelity_until_points_settle(mf_problem):
    problem = dataclasses.replace(mf_problem, finish_evaluations=3, finish_beta=0.0)
    assert problem.finish_tolerance == pytest.approx(0.05)  # lambda / 10 by default
    engine = Engine(problem)
    obs = _lambda_met(problem)
    assert not engine.should_stop(obs, []).stop  # lambda met: the finishing phase begins
    # only the highest fidelity, at the posterior mean's argmax (finish_beta = 0)
    (cand,) = engine.suggest(obs, [], k=1)
    assert cand.fidelity == 1 and cand.source == "acquisition"
    mean, _ = engine.predict(np.array([cand.x]))
    grid = np.array([[a, b] for a in np.linspace(-40, 40, 41) for b in np.linspace(-40, 40, 41)])
    assert mean[0] >= engine.predict(grid)[0].max() - 1e-9
    # a pending finishing point counts towards finish_evaluations
    two = obs + [Observation(x=(5.6, 5.1), fidelity=1, y=1.2, source="acquisition")]
    pending = [Candidate(x=(7.0, 7.0), fidelity=1), Candidate(x=(8.0, 7.0), fidelity=1)]
    assert not engine.should_stop(two, pending[:1]).stop
    decision = engine.should_stop(two, pending)
    assert decision.stop and decision.converged and "3 finishing evaluations" in decision.reason
    # two consecutive points within finish_tolerance end it
    settled = two + [Observation(x=(5.62, 5.1), fidelity=1, y=1.2, source="acquisition")]
    decision = engine.should_stop(settled, [])
    assert decision.stop and decision.converged and "finishing point(s)" in decision.reason
    # budgets still apply, and count the finishing evaluations
    capped = dataclasses.replace(
        problem,
        fidelities=(
            problem.fidelities[0],
            dataclasses.replace(problem.fidelities[1], max_evaluations=5),
        ),
    )
    decision = Engine(capped).should_stop(two, [])
    assert decision.stop and decision.converged and "max_evaluations = 5" in decision.reason


def test_no_finishing_phase_before_lambda_is_met(mf_problem):
    engine = Engine(mf_problem)
    obs = _lambda_met(mf_problem)[:-1]
    assert not engine.should_stop(obs, []).stop
    fidelities = {c.fidelity for c in engine.suggest(obs, [], k=1)}
    assert fidelities <= {0, 1}


def test_cost_budget_counts_pending_evaluations():
    problem = Problem(
        lower=(-40.0,),
        upper=(40.0,),
        fidelities=(FidelityConfig(name="lo", cost=1.0), FidelityConfig(name="hi", cost=10.0)),
        max_cost=25.0,
    )
    engine = Engine(problem)
    obs = [Observation(x=(0.0,), fidelity=1, y=1.0, source="baseline")]
    assert not engine.should_stop(obs, []).stop
    pending = [Candidate(x=(5.0,), fidelity=1)] + [
        Candidate(x=(float(i),), fidelity=0) for i in range(4)
    ]
    decision = engine.should_stop(obs, pending)  # 10 + 10 + 4 = 24, one more LF fits
    assert not decision.stop
    decision = engine.should_stop(obs, pending + [Candidate(x=(9.0,), fidelity=0)])
    assert decision.stop and not decision.converged and "max_cost" in decision.reason


def test_multi_fidelity_loop_converges_with_few_high_fidelity_runs(analytic):
    problem = Problem(
        lower=(-40.0,),
        upper=(40.0,),
        fidelities=(
            FidelityConfig(name="gauss", initial_points=6, gamma=8.0),
            FidelityConfig(name="gch", initial_points=3),
        ),
        beta=1.0,
        tolerance_deg=0.5,
    )
    engine = Engine(problem)
    obs, proposals = run_loop(engine, [analytic.bimodal_low, analytic.bimodal], max_iter=30)
    assert engine.should_stop(obs, []).converged
    best = engine.best(obs)
    assert abs(best.x[0] - 18.0) < 1.0, best
    n_hf = sum(c.fidelity == 1 for c in proposals)
    assert n_hf < len(proposals) and n_hf <= 10, proposals


def test_engine_rejects_points_outside_the_problem(mf_problem):
    engine = Engine(mf_problem)
    with pytest.raises(ValueError, match=r"observations\[0\].x: expected 2 coordinates"):
        engine.suggest([Observation(x=(1.0,), fidelity=0, y=1.0)], [])
    with pytest.raises(ValueError, match=r"pending\[0\].fidelity = 5"):
        engine.suggest([], [Candidate(x=(1.0, 2.0), fidelity=5)])
    assert engine.suggest([Observation(x=(1.0, 2.0), fidelity=0, y=1.0)], []) == []  # no HF yet


def test_importing_the_engine_pulls_in_no_service_dependencies():
    code = (
        "import sys, service.engine, service.engine.suggest;"
        "bad = [m for m in ('fastapi', 'sqlalchemy', 'celery', 'floris', 'pydantic') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_noisy_high_fidelity_learns_its_noise_and_still_proposes(analytic):
    problem = Problem(
        lower=(-40.0,),
        upper=(40.0,),
        fidelities=(
            FidelityConfig(name="gch", initial_points=10, gamma=8.0),
            FidelityConfig(name="les", initial_points=6, noise=0.002, max_in_flight=3),
        ),
        beta=1.0,
    )
    rng = np.random.default_rng(0)
    noisy = [analytic.bimodal_low, lambda x: analytic.bimodal(x) + 0.004 * rng.standard_normal()]
    engine = Engine(problem)
    obs = observe(engine, engine.initial_design(), noisy)
    out = engine.suggest(obs, [], k=3)
    assert 1 <= len(out) <= 3 and all(-40.0 <= c.x[0] <= 40.0 for c in out)
    assert sum(c.fidelity == 1 for c in out) <= 3
    # A noisy level is smoothed, not interpolated: at the observed LES points the posterior
    # keeps an uncertainty of the declared noise (0.002) and its mean misses the noisy values
    # by about the noise. (The same problem without noise: std 0.0011, misses by 0.0006.)
    les = [o for o in obs if o.fidelity == 1]
    mean, std = engine.predict(np.array([o.x for o in les]))
    assert mean.shape == (len(les),) and (std > 0.0018).all(), std
    assert np.abs(mean - np.array([o.y for o in les])).max() > 0.0015


def test_proposals_do_not_depend_on_the_callers_thread_count(mf_problem, analytic):
    import torch

    funcs = analytic.mf_functions()
    design = Engine(mf_problem).initial_design()
    obs = observe(Engine(mf_problem), design, funcs)
    one = Engine(mf_problem).suggest(obs, [], k=2)
    torch.set_num_threads(2)
    two = Engine(mf_problem).suggest(obs, [], k=2)
    assert torch.get_num_threads() == 2  # the engine restores the caller's setting
    assert one == two
