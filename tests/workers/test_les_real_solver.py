"""The launcher with its default command template runs the real ``les_solver`` under mpirun."""

from __future__ import annotations

import numpy as np
import pytest

from service.evaluators import get_evaluator
from service.settings import get_settings

pytestmark = [pytest.mark.integration, pytest.mark.mpi, pytest.mark.slow]


def test_default_template_runs_the_real_les(kit, monkeypatch, tmp_path):
    monkeypatch.delenv("MFBO_LES_COMMAND", raising=False)
    monkeypatch.setenv("MFBO_LES_RUN_DIR", str(tmp_path))
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT", "1")
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    get_settings.cache_clear()
    try:
        assert get_settings().les_command.startswith("mpirun -n {ranks} {python} -m les_solver")
        data = kit.tiny_spec().model_dump()
        data["fidelities"][1] = {"name": "les", "evaluator": "les", "case": "ci_tiny"}
        data["optimizer"]["max_evaluations"] = {"gauss": 8, "les": 5}
        spec = type(kit.tiny_spec()).model_validate(data)
        yawed, straight = get_evaluator("les").evaluate(
            spec, spec.fidelity("les"), np.array([[-20.0, 0.0], [0.0, 0.0]])
        )
    finally:
        get_settings.cache_clear()
    for result in (yawed, straight):
        assert len(result.turbine_powers) == 2 and all(p > 0 for p in result.turbine_powers)
        assert result.extra["cells"] == 24 * 8 * 8 and result.extra["steps"] > 0
        assert result.core_seconds > 0
    # a disc yawed by 20 deg takes less power out of the same uniform inflow
    assert yawed.turbine_powers[0] < straight.turbine_powers[0]


def test_an_les_fidelity_with_two_ranks_runs_them_and_agrees_with_one(kit, monkeypatch, tmp_path):
    """``options.ranks: 2``: the default template starts two z-slab ranks under mpirun; their
    powers are the one-rank run's (float32, to its round-off)."""
    monkeypatch.delenv("MFBO_LES_COMMAND", raising=False)
    monkeypatch.setenv("MFBO_LES_RUN_DIR", str(tmp_path))
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT", "1")
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    get_settings.cache_clear()
    results = {}
    try:
        for ranks in (1, 2):
            data = kit.tiny_spec().model_dump()
            data["fidelities"][1] = {
                "name": "les",
                "evaluator": "les",
                "case": "ci_tiny",
                "options": {"ranks": ranks, "batch": 2},
            }
            data["optimizer"]["max_evaluations"] = {"gauss": 8, "les": 5}
            spec = type(kit.tiny_spec()).model_validate(data)
            results[ranks] = get_evaluator("les").evaluate(
                spec, spec.fidelity("les"), np.array([[-20.0, 0.0], [10.0, 0.0]])
            )
    finally:
        get_settings.cache_clear()
    for one, two in zip(results[1], results[2], strict=True):
        assert (one.extra["ranks"], two.extra["ranks"]) == (1, 2)  # as result.json says
        assert two.turbine_powers == pytest.approx(one.turbine_powers, rel=1e-5)
