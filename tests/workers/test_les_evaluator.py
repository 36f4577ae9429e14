"""The LES evaluator's launcher path (command template, detached run, harvest), in-process."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from service.evaluators import get_evaluator, les
from service.settings import get_settings

pytestmark = pytest.mark.integration

HERE = Path(__file__).resolve().parent
STAND_IN = HERE / "stand_in_les.py"


@pytest.fixture
def les_env(monkeypatch, tmp_path):
    monkeypatch.setenv("MFBO_LES_RUN_DIR", str(tmp_path / "runs"))
    monkeypatch.setenv("MFBO_LES_CASE_DIR", str(HERE))  # the stand-in's cases are the registry
    monkeypatch.setenv(
        "MFBO_LES_COMMAND", f"{{python}} {STAND_IN} run {{case}} {{yaws}} --out {{out}}"
    )
    get_settings.cache_clear()
    yield tmp_path
    get_settings.cache_clear()


def spec_with_case(kit, case: str, **options):
    data = kit.tiny_spec().model_dump()
    data["fidelities"][1] = {
        "name": "les",
        "evaluator": "les",
        "case": Path(case).stem,
        "initial_points": 3,
        "options": options,
    }
    data["optimizer"]["max_evaluations"] = {"gauss": 8, "les": 5}
    spec = type(kit.tiny_spec()).model_validate(data)
    return spec, spec.fidelity("les")


def wait_for(run_dir: str, timeout: float = 30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        result = les.harvest(run_dir)
        if result is not None:
            return result
        time.sleep(0.05)
    raise AssertionError(f"no result in {run_dir} after {timeout} s")


def test_registered_and_blocking_evaluate_matches_the_stand_in(kit, les_env):
    spec, fidelity = spec_with_case(kit, "stand_in_case.yaml")
    evaluator = get_evaluator("les")
    assert isinstance(evaluator, les.LESEvaluator)
    yaw_sets = np.array([[-25.0, 0.0], [10.0, 0.0]])  # a negative first angle on purpose
    results = evaluator.evaluate(spec, fidelity, yaw_sets)
    import importlib.util

    module_spec = importlib.util.spec_from_file_location("stand_in_les", STAND_IN)
    stand_in = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(stand_in)
    for result, yaw in zip(results, yaw_sets, strict=True):
        assert result.turbine_powers == pytest.approx(stand_in.powers(list(yaw)), rel=1e-12)
        assert result.farm_power == pytest.approx(sum(result.turbine_powers))
        assert Path(result.extra["run_dir"], "case.yaml").is_file()


def test_launch_returns_at_once_and_harvest_waits(kit, les_env):
    spec, fidelity = spec_with_case(kit, "stand_in_case.yaml")  # sleeps 0.2 s
    handle = les.launch(spec, fidelity, [[20.0, 0.0]], les_env / "runs" / "one")
    # a launch that waited for its run would find the result here (no clock involved)
    assert les.harvest(handle["run_dir"]) is None and les.is_alive(handle) is True
    assert wait_for(handle["run_dir"]).farm_power > 0
    assert "--yaw=20.0,0.0" in handle["command"]
    with pytest.raises(les.LESRunFailed, match="already exists"):
        les.launch(spec, fidelity, [[20.0, 0.0]], handle["run_dir"])


def test_a_failed_run_reports_its_exit_code_and_stderr(kit, les_env):
    spec, fidelity = spec_with_case(kit, "stand_in_failing_case.yaml")
    handle = les.launch(spec, fidelity, [[5.0, 0.0]], les_env / "runs" / "bad")
    deadline = time.monotonic() + 30
    while les.is_alive(handle) and time.monotonic() < deadline:
        time.sleep(0.05)
    with pytest.raises(les.LESRunFailed, match=r"exited with code 3(.|\n)*CFL exceeded"):
        les.harvest(handle["run_dir"])


def test_a_killed_run_is_seen_dead(kit, les_env, monkeypatch):
    monkeypatch.setenv("MFBO_LES_COMMAND", "sleep 30 # {python} {case} {yaw} {out}")
    get_settings.cache_clear()
    spec, fidelity = spec_with_case(kit, "stand_in_case.yaml")
    handle = les.launch(spec, fidelity, [[5.0, 0.0]], les_env / "runs" / "killed")
    assert les.is_alive(handle) is True
    os.killpg(handle["pid"], signal.SIGKILL)  # the run's whole session, shell included
    deadline = time.monotonic() + 10
    while les.is_alive(handle) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert les.is_alive(handle) is False
    assert les.harvest(handle["run_dir"]) is None  # no result, no exit code: the task fails it
    assert les.is_alive({**handle, "host": "another-host"}) is None


def test_one_run_evaluates_a_batch_of_yaw_sets(kit, les_env, monkeypatch):
    """``options.batch``: one run takes several yaw sets; each evaluation reads its own set
    of ``result.json``, with its paired gain and its share of the run's cost."""
    import importlib.util

    module_spec = importlib.util.spec_from_file_location("stand_in_les", STAND_IN)
    stand_in = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(stand_in)
    spec, fidelity = spec_with_case(kit, "stand_in_case.yaml", batch=2)
    yaw_sets = np.array([[-25.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    results = get_evaluator("les").evaluate(spec, fidelity, yaw_sets)
    assert len(results) == 3
    assert [r.extra["batch"] for r in results] == [2, 2, 1]  # two runs: 2 sets, then 1
    assert results[0].extra["run_dir"] == results[1].extra["run_dir"] != results[2].extra["run_dir"]
    reference = sum(stand_in.powers([0.0, 0.0]))
    for result, yaw in zip(results, yaw_sets, strict=True):
        assert result.turbine_powers == pytest.approx(stand_in.powers(list(yaw)), rel=1e-12)
        assert result.extra["gain"] == pytest.approx(result.farm_power - reference, rel=1e-9)
    assert results[0].core_seconds == pytest.approx(0.01)  # a 2-set run's 0.02, shared
    handle = les.launch(spec, fidelity, [[5.0, 0.0], [15.0, 0.0]], les_env / "runs" / "pair")
    assert handle["sets"] == 2 and "--yaw=5.0,0.0 --yaw=15.0,0.0" in handle["command"]
    assert wait_for(handle["run_dir"]).turbine_powers == pytest.approx(stand_in.powers([5.0, 0.0]))
    assert les.harvest(handle["run_dir"], 1).turbine_powers == pytest.approx(
        stand_in.powers([15.0, 0.0])
    )


def test_spec_problems_are_reported_per_field(kit, les_env):
    evaluator = get_evaluator("les")
    spec, fidelity = spec_with_case(kit, "stand_in_case.yaml", ranks=4)
    assert evaluator.check_fidelity(spec, fidelity) == []
    bad = fidelity.model_copy(
        update={"case": None, "options": {"ranks": 0, "nodes": 2, "batch": 65, "threads": 0}}
    )
    problems = dict(evaluator.check_fidelity(spec, bad))
    assert set(problems) == {
        "case",
        "options.ranks",
        "options.nodes",
        "options.batch",
        "options.threads",
    }
    assert "integer from 1 to 64" in problems["options.batch"]
    assert "integer from 1 to 1024" in problems["options.ranks"]
    assert "integer from 1 to 256" in problems["options.threads"]


def test_a_run_gets_its_threads_per_rank_in_the_template_and_the_environment(
    kit, les_env, monkeypatch
):
    monkeypatch.setenv("OMP_NUM_THREADS", "7")  # the worker's own: not what a run gets
    monkeypatch.setenv(
        "MFBO_LES_COMMAND",
        "echo $OMP_NUM_THREADS {threads} > threads-seen; "
        f"{{python}} {STAND_IN} run {{case}} {{yaws}} --out {{out}}",
    )
    get_settings.cache_clear()
    for options, expected in (({}, "1 1"), ({"threads": 3}, "3 3")):
        spec, fidelity = spec_with_case(kit, "stand_in_case.yaml", **options)
        handle = les.launch(spec, fidelity, [[5.0, 0.0]], les_env / "runs" / f"t{expected[0]}")
        assert wait_for(handle["run_dir"]).farm_power > 0
        assert (Path(handle["run_dir"]) / "threads-seen").read_text().strip() == expected


def test_runs_of_a_case_share_one_precursor_cache(tmp_path, monkeypatch):
    """Each run works in its own folder: a relative precursor cache (the case files' default)
    is made absolute in the run's copy, so every run of the case reuses one precursor."""
    import yaml

    monkeypatch.setenv("MFBO_LES_PRECURSOR_DIR", str(tmp_path / "shared"))
    get_settings.cache_clear()
    try:
        root = Path(__file__).resolve().parents[2]
        case = root / "les_solver" / "examples" / "two_turbines_coarse.yaml"
        copies = [tmp_path / f"run{i}.yaml" for i in range(2)]
        for copy in copies:
            les._copy_case(case, copy)
        caches = [yaml.safe_load(c.read_text())["inflow"]["precursor"]["cache_dir"] for c in copies]
        assert caches == [str(tmp_path / "shared")] * 2
        original = yaml.safe_load(case.read_text())
        copied = yaml.safe_load(copies[0].read_text())
        copied["inflow"]["precursor"].pop("cache_dir")
        original["inflow"].setdefault("precursor", {}).pop("cache_dir", None)
        assert copied == original  # nothing else changed
        uniform = root / "les_solver" / "examples" / "disc_uniform.yaml"
        les._copy_case(uniform, tmp_path / "disc.yaml")  # no precursor: copied as it is
        assert (tmp_path / "disc.yaml").read_text() == uniform.read_text()
    finally:
        get_settings.cache_clear()


def test_the_launch_task_runs_queued_evaluations_as_one_batch(kit, les_env, monkeypatch):
    """``evaluate.launch`` of one evaluation takes the study's other queued LES evaluations
    with it (up to ``options.batch`` and ``max_in_flight``); the harvest gives each its set."""
    import importlib.util

    from service import scheduler
    from service.db import session_scope, upgrade_database
    from service.dispatch import default_app
    from service.models import Evaluation, EvaluationStatus

    database = f"sqlite:///{les_env / 'mfbo.sqlite3'}"
    monkeypatch.setenv("MFBO_DATABASE_URL", database)
    monkeypatch.setenv("MFBO_BROKER_URL", f"sqla+sqlite:///{les_env / 'broker.sqlite3'}")
    get_settings.cache_clear()
    default_app.cache_clear()  # messages of this test go to its own broker file
    try:
        from workers.evaluate import launch as tasks

        upgrade_database(database)
        spec, _ = spec_with_case(kit, "stand_in_case.yaml", batch=3)
        data = spec.model_dump()
        data["fidelities"][1]["max_in_flight"] = 3
        with session_scope(database) as session:
            study = scheduler.create_study(session, type(spec).model_validate(data))
            ids = scheduler.start_study(session, study)
            les_ids = [e.id for e in study.evaluations if e.fidelity == "les" and e.id in ids]
        assert len(les_ids) == 4  # 3 initial + the baseline
        handle = tasks.launch(les_ids[0])
        assert handle["evaluations"] == les_ids[:3] and handle["sets"] == 3
        with session_scope(database) as session:
            rows = [session.get(Evaluation, i) for i in les_ids]
            assert [r.status for r in rows] == ["running"] * 3 + ["queued"]  # max_in_flight 3
            assert [r.handle["index"] for r in rows[:3]] == [0, 1, 2]
            assert len({r.handle["run_dir"] for r in rows[:3]}) == 1
            yaws = [list(r.yaw) for r in rows[:3]]
        wait_for(handle["run_dir"])
        outcome = tasks.harvest()
        assert [outcome[str(i)] for i in les_ids[:3]] == ["succeeded"] * 3
        module_spec = importlib.util.spec_from_file_location("stand_in_les", STAND_IN)
        stand_in = importlib.util.module_from_spec(module_spec)
        module_spec.loader.exec_module(stand_in)
        with session_scope(database) as session:
            for evaluation_id, yaw in zip(les_ids[:3], yaws, strict=True):
                row = session.get(Evaluation, evaluation_id)
                assert row.status == EvaluationStatus.SUCCEEDED
                assert row.turbine_powers == pytest.approx(stand_in.powers(yaw), rel=1e-12)
                assert row.extra["batch"] == 3 and "gain_se" in row.extra
    finally:
        get_settings.cache_clear()
        default_app.cache_clear()


def test_the_harvest_pass_keeps_a_running_runs_progress(kit, les_env, monkeypatch):
    """While a run goes on, every harvest pass stores what its ``status.json`` says as the
    evaluation's progress (the documented keys only), with the heartbeat."""
    from service import scheduler
    from service.db import session_scope, upgrade_database
    from service.dispatch import default_app
    from service.models import Evaluation

    database = f"sqlite:///{les_env / 'mfbo.sqlite3'}"
    monkeypatch.setenv("MFBO_DATABASE_URL", database)
    monkeypatch.setenv("MFBO_BROKER_URL", f"sqla+sqlite:///{les_env / 'broker.sqlite3'}")
    get_settings.cache_clear()
    default_app.cache_clear()
    try:
        from workers.evaluate import launch as tasks

        upgrade_database(database)
        spec, _ = spec_with_case(kit, "stand_in_status_case.yaml")
        with session_scope(database) as session:
            study = scheduler.create_study(session, spec)
            ids = scheduler.start_study(session, study)
            les_id = next(e.id for e in study.evaluations if e.fidelity == "les" and e.id in ids)
        handle = tasks.launch(les_id)
        if handle is None:
            with session_scope(database) as session:
                row = session.get(Evaluation, les_id)
                raise AssertionError(f"not launched: {row.status} {row.error}")
        deadline = time.monotonic() + 10.0
        while not (Path(handle["run_dir"]) / "status.json").is_file():
            assert time.monotonic() < deadline, "the stand-in wrote no status.json"
            time.sleep(0.05)
        assert tasks.harvest()[str(les_id)] == "running"
        with session_scope(database) as session:
            progress = session.get(Evaluation, les_id).progress
        assert progress["phase"] == "averaging" and progress["eta_s"] == 1200.0
        assert progress["worst_gain_se_relative"] == 0.004 and "ignored" not in progress
        wait_for(handle["run_dir"])
        assert tasks.harvest()[str(les_id)] == "succeeded"
    finally:
        get_settings.cache_clear()
        default_app.cache_clear()


def test_the_template_may_launch_with_srun(kit, les_env, monkeypatch, tmp_path):
    """A Slurm site sets ``MFBO_LES_COMMAND='srun --ntasks={ranks} ...'``. Here ``srun`` is a
    stand-in on PATH (no Slurm in CI) that records its arguments and starts the ranks with
    ``mpirun``: the launcher runs whatever launcher the template names, with the ranks."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    srun = bin_dir / "srun"
    srun.write_text(
        '#!/bin/sh\necho "$@" > srun-args\nn="${1#--ntasks=}"; shift\nexec mpirun -n "$n" "$@"\n'
    )
    srun.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT", "1")
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    monkeypatch.setenv(
        "MFBO_LES_COMMAND",
        f"srun --ntasks={{ranks}} {{python}} {STAND_IN} run {{case}} {{yaws}} --out {{out}}",
    )
    get_settings.cache_clear()
    spec, fidelity = spec_with_case(kit, "stand_in_case.yaml", ranks=2)
    handle = les.launch(spec, fidelity, [[5.0, 0.0]], les_env / "runs" / "slurm")
    assert handle["command"].startswith("srun --ntasks=2 ")
    assert wait_for(handle["run_dir"]).farm_power > 0
    assert (Path(handle["run_dir"]) / "srun-args").read_text().startswith("--ntasks=2 ")


def test_a_run_past_its_time_limit_is_stopped(kit, les_env):
    spec, fidelity = spec_with_case(kit, "stand_in_slow_case.yaml", time_limit_s=3600)
    handle = les.launch(spec, fidelity, [[5.0, 0.0]], les_env / "runs" / "slow")
    assert handle["time_limit_s"] == 3600
    assert les.stop_if_overdue(handle, now=handle["started"] + 3599) is False
    assert les.is_alive(handle) is True
    assert les.stop_if_overdue(handle, now=handle["started"] + 3601) is True
    assert les.is_alive(handle) is False
    with pytest.raises(les.LESRunFailed, match="exceeded its time limit of 3600 s"):
        les.harvest(handle["run_dir"])
