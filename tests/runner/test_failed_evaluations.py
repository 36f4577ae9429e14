"""Evaluations that fail for good (an LES that diverged): the study goes on without them.

A test evaluator wraps FLORIS GCH and fails every yaw set with a yaw beyond a limit, as an LES
fails past the yaw its grid resolves. ``run_local`` goes through the same loop as the service
(``service.loop.plan``), so these are the service's rules too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service import loop
from service.engine.records import Candidate, Observation
from service.engine.suggest import Engine
from service.evaluators import EvaluationError, Runs, get_evaluator, register_evaluator
from service.runner import run_local
from service.spec import load_spec

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
LIMIT_DEG = 15.0


@register_evaluator("test_diverging", runs=Runs.BATCH, queue="floris")
class DivergingFloris:
    """FLORIS, except that a yaw set with some |yaw| > LIMIT_DEG fails (one set per call)."""

    name = "test_diverging"
    calls: list[list[float]] = []

    def batch_size(self, fidelity) -> int:
        return 1  # one run per yaw set, as an LES fidelity with options.batch = 1

    def evaluate(self, spec, fidelity, yaw_sets):
        (yaw,) = np.atleast_2d(yaw_sets)
        self.calls.append([float(v) for v in yaw])
        if np.max(np.abs(yaw)) > LIMIT_DEG:
            raise EvaluationError(f"diverged: CFL exceeded at yaw {yaw.tolist()}")
        return get_evaluator("floris").evaluate(spec, fidelity, yaw_sets)

    def check_fidelity(self, spec, fidelity):
        return get_evaluator("floris").check_fidelity(spec, fidelity)


def spec(strategy: str = "gp", **optimizer):
    """Gauss -> a GCH that fails beyond 15 deg. Its optimum (12.48 deg, +0.675 %) is inside
    the limit; Gauss's own lies further out, and the initial design has points beyond it."""
    data = load_spec(ROOT / "cases" / "two_turbines_mf.yaml").model_dump()
    data["fidelities"][1]["evaluator"] = "test_diverging"
    data["optimizer"]["max_evaluations"] = {"gauss": 30, "gch": 12}
    data["optimizer"]["strategy"] = strategy
    data["optimizer"].update(optimizer)
    return load_spec(data)


@pytest.mark.parametrize("strategy", ["gp", "wake_sweep"])
def test_the_study_goes_on_without_its_failed_evaluations(strategy):
    DivergingFloris.calls.clear()
    summary = run_local(spec(strategy, max_failed=20))
    history = summary["history"]
    failed = [h for h in history if h["status"] == loop.FAILED]
    assert failed, "the case must make some evaluations fail"
    assert summary["failed"] == len(failed)
    assert all("CFL exceeded" in h["error"] for h in failed)
    assert all(abs(h["x"][0]) > LIMIT_DEG for h in failed)
    # a failed point is never proposed again
    keys = [(h["level"], round(h["x"][0], 9)) for h in history if h["level"] == 1]
    assert len(keys) == len(set(keys))
    # failed evaluations count against the budget, and the study ends on it or converges
    assert summary["evaluations"]["gch"] <= 12
    assert summary["best_controlled_yaw_deg"][0] <= LIMIT_DEG
    assert summary["gain_percent"] > 0
    if strategy == "gp":  # the failed points' neighbourhoods look bad: no crowding there
        acquisitions = [h for h in failed if h["source"] == "acquisition"]
        assert len(acquisitions) <= 3, [h["x"] for h in acquisitions]
        assert summary["gain_percent"] >= 0.99 * 0.675
    assert len(DivergingFloris.calls) == summary["evaluations"]["gch"]


def test_too_many_failures_fail_the_study():
    with pytest.raises(EvaluationError, match="more than optimizer.max_failed = 0"):
        run_local(spec("gp", max_failed=0))


def test_a_failed_baseline_fails_the_study():
    s = spec("gp")
    records = [
        loop.Record(level=1, x=(0.0,), source="baseline", status=loop.FAILED, key=0, error="NaN")
    ]
    step = loop.plan(s, records)
    assert step.action == loop.Action.FAIL
    assert "zero-yaw baseline" in step.error and "NaN" in step.error


def test_engine_steers_away_from_a_failed_point_and_counts_it():
    """The same observations with and without a failed candidate at the next proposal: the
    proposal moves, and the failed one uses up the budget it took."""
    s = spec("gp")
    problem = s.to_problem(0)
    engine = Engine(problem)
    observations = []
    for c in engine.initial_design():
        (result,) = get_evaluator("floris").evaluate(s, s.fidelities[c.fidelity], s.full_yaw(
            np.array([c.x])))  # fmt: skip
        observations.append(
            Observation(x=c.x, fidelity=c.fidelity, y=result.farm_power, source=c.source)
        )
    (first,) = Engine(problem).suggest(observations, k=1)
    lost = Candidate(x=first.x, fidelity=first.fidelity, source="acquisition")
    (second,) = Engine(problem).suggest(observations, k=1, failed=[lost])
    assert (second.x, second.fidelity) != (first.x, first.fidelity)
    assert second.x != pytest.approx(first.x, abs=1e-6) or second.fidelity != first.fidelity
    # a failed evaluation uses up its fidelity's max_evaluations (not its max_in_flight)
    budget = {f.name: 5 for f in s.fidelities}
    for o in observations:
        budget[s.fidelities[o.fidelity].name] += 1
    budget[s.fidelities[lost.fidelity].name] -= 4  # room for the failed one alone
    full = spec("gp", max_evaluations=budget).to_problem(0)
    (third,) = Engine(full).suggest(observations, k=1, failed=[lost])
    assert third.fidelity != lost.fidelity
    (fourth,) = Engine(full).suggest(observations, k=1)  # without it, the room is there
    assert (fourth.x, fourth.fidelity) == (first.x, first.fidelity)
