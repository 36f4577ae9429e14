"""A gch -> les study runs end to end in-process, every LES run a real les_solver under mpirun."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.runner import run_local
from service.settings import get_settings
from service.spec import load_spec

pytestmark = [pytest.mark.integration, pytest.mark.mpi, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]


def test_gch_to_les_study_on_the_ci_sized_case(monkeypatch, tmp_path):
    monkeypatch.delenv("MFBO_LES_COMMAND", raising=False)
    monkeypatch.setenv("MFBO_LES_RUN_DIR", str(tmp_path / "runs"))
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT", "1")
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    data = load_spec(ROOT / "cases" / "two_turbines_les.yaml").model_dump()
    data["fidelities"][1]["case"] = "ci_tiny"  # of the registry shipped in les_solver/examples
    data["optimizer"]["max_evaluations"] = {"gch": 20, "les": 5}
    get_settings.cache_clear()
    try:
        summary = run_local(load_spec(data))
    finally:
        get_settings.cache_clear()

    history = summary["history"]
    les = [r for r in history if r["fidelity"] == "les"]
    assert summary["evaluations"] == {"gch": sum(r["fidelity"] == "gch" for r in history), "les": 5}
    assert summary["stop_reason"].startswith("budget: les")
    # the zero-yaw baseline ran in the LES and defines eta
    (baseline,) = [r for r in les if r["source"] == "baseline"]
    assert baseline["x"] == [0.0]
    assert summary["baseline_power_w"] == pytest.approx(baseline["y"])
    # every LES point is a real run: two positive turbine powers, and distinct yaw angles
    assert all(len(r["turbine_powers"]) == 2 and min(r["turbine_powers"]) > 0 for r in les)
    assert len({round(r["x"][0], 6) for r in les}) == len(les)
    # the reported optimum is the best LES observation, never a wake-model one
    best = max(les, key=lambda r: r["y"])
    assert summary["best_farm_power_w"] == pytest.approx(best["y"])
    assert summary["best_efficiency"] == pytest.approx(best["y"] / baseline["y"])
