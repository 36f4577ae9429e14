"""The launcher with its default command template runs the real ``les_solver`` under mpirun."""

from __future__ import annotations

import numpy as np
import pytest

from service.evaluators import get_evaluator
from service.settings import get_settings

pytestmark = [pytest.mark.integration, pytest.mark.mpi, pytest.mark.slow]


@pytest.fixture
def real_les(monkeypatch, tmp_path):
    """The default command template (the real solver under mpirun), runs under tmp_path."""
    monkeypatch.delenv("MFBO_LES_COMMAND", raising=False)
    monkeypatch.setenv("MFBO_LES_RUN_DIR", str(tmp_path))
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT", "1")
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def evaluate_ci_tiny(kit, yaw_sets, **options):
    """Gauss -> LES on ``ci_tiny`` with these LES ``options``: the LES results of yaw_sets."""
    data = kit.tiny_spec().model_dump()
    data["fidelities"][1] = {"name": "les", "evaluator": "les", "case": "ci_tiny"}
    if options:
        data["fidelities"][1]["options"] = options
    data["optimizer"]["max_evaluations"] = {"gauss": 8, "les": 5}
    spec = type(kit.tiny_spec()).model_validate(data)
    return get_evaluator("les").evaluate(spec, spec.fidelity("les"), np.array(yaw_sets))


def test_default_template_runs_the_real_les(kit, real_les):
    assert get_settings().les_command.startswith("mpirun -n {ranks} {python} -m les_solver")
    yawed, straight = evaluate_ci_tiny(kit, [[-20.0, 0.0], [0.0, 0.0]])
    for result in (yawed, straight):
        assert len(result.turbine_powers) == 2 and all(p > 0 for p in result.turbine_powers)
        assert result.extra["cells"] == 24 * 8 * 8 and result.extra["steps"] > 0
        assert result.core_seconds > 0
    # a disc yawed by 20 deg takes less power out of the same uniform inflow
    assert yawed.turbine_powers[0] < straight.turbine_powers[0]
    assert yawed.extra["threads"] == 1  # one thread per rank unless options.threads says


def test_options_threads_sets_the_threads_of_each_rank(kit, real_les, monkeypatch):
    # the worker's own environment would say 1: the option must win, through --threads
    (result,) = evaluate_ci_tiny(kit, [[10.0, 0.0]], threads=2)
    assert result.extra["threads"] == 2


def test_an_les_fidelity_with_two_ranks_runs_them_and_agrees_with_one(kit, real_les):
    """``options.ranks: 2``: the default template starts two z-slab ranks under mpirun; their
    powers are the one-rank run's (float32, to its round-off)."""
    sets = [[-20.0, 0.0], [10.0, 0.0]]
    one = evaluate_ci_tiny(kit, sets, ranks=1, batch=2)
    two = evaluate_ci_tiny(kit, sets, ranks=2, batch=2)
    for a, b in zip(one, two, strict=True):
        assert (a.extra["ranks"], b.extra["ranks"]) == (1, 2)  # as result.json says
        assert b.turbine_powers == pytest.approx(a.turbine_powers, rel=1e-5)
