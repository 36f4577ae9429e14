"""run_local on two_turbines_mf with a tiny budget: a consistent, deterministic summary."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from service.runner import run_local
from service.spec import load_spec

pytestmark = pytest.mark.unit

CASE = Path(__file__).resolve().parents[2] / "cases" / "two_turbines_mf.yaml"


def tiny_spec():
    """The shipped MF case with budgets small enough for the suite (about 3 BO steps)."""
    data = load_spec(CASE).model_dump()
    data["optimizer"]["max_evaluations"] = {"gauss": 8, "gch": 5}
    return load_spec(data)


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("runner") / "summary.json"
    lines: list[str] = []
    first = run_local(tiny_spec(), progress=lines.append, json_out=out)
    second = run_local(tiny_spec())
    return first, second, lines, out


def test_summary_is_consistent(two_runs):
    summary, _, _, _ = two_runs
    spec = tiny_spec()
    history = summary["history"]
    assert summary["evaluations"] == {
        name: sum(r["fidelity"] == name for r in history) for name in ("gauss", "gch")
    }
    # budgets are respected and include the initial design (6 + 3 + baseline)
    assert summary["evaluations"]["gauss"] <= 8 and summary["evaluations"]["gch"] <= 5
    assert summary["iterations"] == sum(r["source"] == "acquisition" for r in history)
    assert summary["iterations"] >= 1
    assert isinstance(summary["converged"], bool) and summary["stop_reason"]
    if not summary["converged"]:  # then a budget stopped it
        assert summary["evaluations"]["gauss"] == 8 or summary["evaluations"]["gch"] == 5
    # the baseline is the zero-yaw highest-fidelity evaluation and normalises eta
    (baseline,) = [r for r in history if r["source"] == "baseline"]
    assert baseline["fidelity"] == "gch" and baseline["x"] == [0.0]
    assert summary["baseline_power_w"] == pytest.approx(baseline["y"])
    top = [r for r in history if r["fidelity"] == "gch"]
    best = max(top, key=lambda r: r["y"])
    assert summary["best_efficiency"] == pytest.approx(best["y"] / baseline["y"])
    assert summary["best_efficiency"] >= 1.0
    assert summary["gain_percent"] == pytest.approx(100 * (summary["best_efficiency"] - 1))
    assert summary["best_yaw_deg"] == list(spec.full_yaw(best["x"]))
    assert len(summary["best_yaw_deg"]) == spec.n_turbines and summary["best_yaw_deg"][1] == 0.0
    assert all(-40.0 <= r["x"][0] <= 40.0 for r in history)
    assert all(r["y"] == pytest.approx(sum(r["turbine_powers"])) for r in history)
    assert all(r["eta"] == pytest.approx(r["y"] / baseline["y"]) for r in history)


def test_summary_powers_are_floris_powers(two_runs):
    """Re-evaluating the best yaw set with FLORIS directly gives the reported power."""
    from service.evaluators import get_evaluator

    summary, _, _, _ = two_runs
    spec = tiny_spec()
    (r,) = get_evaluator("floris").evaluate(spec, spec.highest, np.array([summary["best_yaw_deg"]]))
    assert r.farm_power == pytest.approx(summary["best_farm_power_w"], rel=1e-12)


def test_same_seed_same_run_and_json_written(two_runs):
    first, second, lines, out = two_runs
    keys = ("history", "best_yaw_deg", "evaluations", "iterations", "stop_reason")
    assert {k: first[k] for k in keys if k != "history"} == {
        k: second[k] for k in keys if k != "history"
    }
    strip = lambda h: [(r["x"], r["fidelity"], r["y"], r["source"]) for r in h]  # noqa: E731
    assert strip(first["history"]) == strip(second["history"])
    on_disk = json.loads(out.read_text())
    assert on_disk["best_yaw_deg"] == first["best_yaw_deg"]
    assert on_disk["evaluations"] == first["evaluations"]
    assert lines[0].startswith("[two-turbines-mf] initial design")
    assert any("iteration 1:" in line and "best eta" in line for line in lines)
    assert "stopped after" in lines[-1]


def test_seed_argument_overrides_the_spec_seed_and_max_iterations_caps(two_runs):
    """The initial design depends on the seed; seed=None uses the spec's own (0)."""
    n_design = 6 + 3 + 1  # LHS per fidelity plus the zero-yaw baseline

    def design(summary):
        return [(r["fidelity"], r["x"]) for r in summary["history"][:n_design]]

    zero = run_local(tiny_spec(), seed=0, max_iterations=0)
    one = run_local(tiny_spec(), seed=1, max_iterations=1)
    assert zero["iterations"] == 0 and len(zero["history"]) == n_design
    assert design(two_runs[0]) == design(zero) != design(one)
    assert one["iterations"] == 1 and one["stop_reason"] == "max_iterations"
    assert one["converged"] is False and len(one["history"]) == n_design + 1
