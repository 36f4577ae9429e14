"""The launcher with its default command template runs the real ``les_solver`` under mpirun."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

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
    # the engine gets the paired powers (comparable between runs), the raw ones are kept
    import json

    run = json.loads((Path(yawed.extra["run_dir"]) / "result.json").read_text())
    assert yawed.extra["paired"]
    assert yawed.farm_power == pytest.approx(run["yaw_sets"][0]["farm_power_paired"], rel=1e-12)
    assert yawed.extra["turbine_powers_raw"] == [t["power"] for t in run["yaw_sets"][0]["turbines"]]
    assert yawed.extra["threads"] == 1  # one thread per rank unless options.threads says
    # uniform inflow declares no mirror symmetry (service.loop.mirror_map): no mirror repeats
    assert "mirror_turbines" not in yawed.extra and run["mirror_turbines"] is None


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


def test_an_les_run_that_dies_goes_on_from_its_checkpoint(kit, real_les, monkeypatch, tmp_path):
    """Through the launch task and the harvest pass, with the real solver: the run is killed
    (its whole process group) after a checkpoint; the harvest fails that attempt and queues
    the evaluation again; the next launch takes the checkpoint over, and the evaluation ends
    with the powers of a run that never died, its result saying where it went on from."""
    import os
    import signal
    import time

    import yaml

    from service import scheduler
    from service.db import session_scope, upgrade_database
    from service.dispatch import default_app
    from service.models import Evaluation, EvaluationStatus
    from workers.evaluate import launch as tasks

    cases = tmp_path / "cases"
    cases.mkdir()
    tiny = Path(__file__).resolve().parents[2] / "les_solver" / "examples" / "ci_tiny.yaml"
    case = yaml.safe_load(tiny.read_text())
    case["time"] = {"dt": 2.0, "spinup": 20.0, "average": 1000.0}
    case["output"] = {"sample_every": 1, "checkpoint_every": 40.0, "progress_every": 5.0}
    (cases / "ci_long.yaml").write_text(yaml.safe_dump(case))
    database = f"sqlite:///{tmp_path / 'mfbo.sqlite3'}"
    monkeypatch.setenv("MFBO_LES_CASE_DIR", str(cases))
    monkeypatch.setenv("MFBO_DATABASE_URL", database)
    monkeypatch.setenv("MFBO_BROKER_URL", f"sqla+sqlite:///{tmp_path / 'broker.sqlite3'}")
    get_settings.cache_clear()
    default_app.cache_clear()
    try:
        upgrade_database(database)
        data = kit.tiny_spec().model_dump()
        data["fidelities"][1] = {"name": "les", "evaluator": "les", "case": "ci_long"}
        data["optimizer"]["max_evaluations"] = {"gauss": 8, "les": 5}
        spec = type(kit.tiny_spec()).model_validate(data)
        with session_scope(database) as session:
            study = scheduler.create_study(session, spec)
            scheduler.start_study(session, study)
            first = next(e for e in study.evaluations if e.fidelity == "les")
            evaluation_id, yaw = first.id, list(first.yaw)
        handle = tasks.launch(evaluation_id)
        latest = Path(handle["run_dir"]) / "checkpoint" / "latest.json"
        deadline = time.monotonic() + 120
        while not latest.is_file() and time.monotonic() < deadline:
            time.sleep(0.005)
        os.killpg(handle["pid"], signal.SIGKILL)
        assert latest.is_file(), "the run wrote no checkpoint"
        while get_evaluator("les").is_alive(handle):
            time.sleep(0.05)
        assert tasks.harvest()[str(evaluation_id)] == "failed"
        with session_scope(database) as session:
            row = session.get(Evaluation, evaluation_id)
            assert row.status == EvaluationStatus.QUEUED and row.attempts == 1
        again = tasks.launch(evaluation_id)
        assert again["resumes"] == handle["run_dir"] and again["run_dir"] != handle["run_dir"]
        deadline = time.monotonic() + 120
        while (outcome := tasks.harvest()).get(str(evaluation_id)) != "succeeded":
            assert time.monotonic() < deadline and outcome.get(str(evaluation_id)) == "running"
            time.sleep(0.1)
        with session_scope(database) as session:
            row = session.get(Evaluation, evaluation_id)
            powers, extra = list(row.turbine_powers), dict(row.extra)
        assert extra["resumed"][0]["t"] > 0  # it went on from the checkpoint, not from t = 0
        (whole,) = get_evaluator("les").evaluate(spec, spec.fidelity("les"), np.array([yaw]))
        assert "resumed" not in whole.extra
        assert powers == whole.turbine_powers  # the same floats as a run that never died
    finally:
        get_settings.cache_clear()
        default_app.cache_clear()


def test_runs_of_a_cached_reference_case_share_one_stored_reference(
    kit, real_les, monkeypatch, tmp_path
):
    """``time.reference: cached`` through the service: the first run stores the zero-yaw
    reference beside the precursor (``Settings.les_precursor_dir``), the next run of the
    case is paired with it and simulates its yaw set alone."""
    registry, cache = tmp_path / "cases", tmp_path / "precursors"
    registry.mkdir()
    (registry / "tiny_abl.yaml").write_text(
        yaml.safe_dump(
            {
                "domain": {"lx": 1000.0, "ly": 1000.0, "lz": 504.0},
                "grid": {"nx": 32, "ny": 32, "nz": 12},
                "time": {"dt": 2.0, "spinup": 10.0, "average": 20.0, "reference": "cached"},
                "inflow": {
                    "kind": "precursor",
                    "precursor": {"spinup": 40.0},
                    "members": [{"shift": 0.0}, {"shift": 0.0, "mirror": True}],
                },
                "turbines": [{"x": 300.0, "y": 500.0}, {"x": 700.0, "y": 500.0}],
            }
        )
    )
    monkeypatch.setenv("MFBO_LES_CASE_DIR", str(registry))
    monkeypatch.setenv("MFBO_LES_PRECURSOR_DIR", str(cache))
    get_settings.cache_clear()
    data = kit.tiny_spec().model_dump()
    data["fidelities"][1] = {"name": "les", "evaluator": "les", "case": "tiny_abl"}
    data["optimizer"]["max_evaluations"] = {"gauss": 8, "les": 5}
    spec = type(kit.tiny_spec()).model_validate(data)
    runs, results = [], []
    for yaw in ([20.0, 0.0], [10.0, 0.0], [-20.0, 0.0]):
        (result,) = get_evaluator("les").evaluate(spec, spec.fidelity("les"), np.array([yaw]))
        runs.append(json.loads((Path(result.extra["run_dir"]) / "result.json").read_text()))
        results.append(result)
    # mirrored members on a layout on the mirror line: the case declares its mirror symmetry,
    # and a run at -20 deg gives what the run at +20 deg gave, to float32 round-off (so the
    # study need not run it)
    assert all(r.extra["mirror_turbines"] == [0, 1] for r in results)
    # every run names the precursor's content: one realisation, the stored reference's too
    (digest,) = {r.extra["precursor_digest"] for r in results}
    assert len(digest) == 16 and all(run["precursor_digest"] == digest for run in runs)
    plus, minus = results[0], results[2]
    assert minus.farm_power == pytest.approx(plus.farm_power, rel=1e-6)
    assert minus.extra["gain_relative"] == pytest.approx(plus.extra["gain_relative"], abs=1e-6)
    assert plus.extra["gain_relative"] != pytest.approx(results[1].extra["gain_relative"])
    first, second, _ = (run["reference_run"] for run in runs)
    assert first["source"] == second["source"] == "cached"
    assert (first["built_by_this_run"], second["built_by_this_run"]) == (True, False)
    assert Path(first["directory"]).parent == cache and first["directory"] == second["directory"]
    assert [run["simulated_batch"] for run in runs] == [2, 2, 2]  # the set on its 2 members
    # both gains are over the one stored reference
    assert runs[0]["reference"]["farm_power"] == runs[1]["reference"]["farm_power"]
    assert runs[0]["core_seconds"] > runs[1]["core_seconds"]  # the first paid for the reference
