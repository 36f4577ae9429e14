"""LES runs that fail, under a real worker: the study goes on, and no run starts twice.

The LES is the stand-in solver (``stand_in_les.py``) started through the real launcher
(``mpirun`` and the command template), which appends every run it starts to a log file.

* On Redis + PostgreSQL, with a broker visibility timeout of 1 s (messages are delivered
  again while their tasks still run) and reconcile passes every second (queued evaluations
  are re-sent): a Gauss -> LES study whose LES diverges beyond 15 deg of yaw completes with
  run-local's trajectory; every failed evaluation was retried as configured and says why;
  the runs started are exactly the attempts made.
* On the embedded default: an LES run past its time limit is stopped (its process group
  killed) and its evaluation fails with that reason.
"""

from __future__ import annotations

import time
import uuid
from pathlib import Path

import pytest
import redis
from sqlalchemy import select

from service import scheduler
from service.dispatch import send_evaluations
from service.evaluators import les
from service.models import Evaluation, EvaluationStatus, StudyStatus
from service.runner import run_local
from service.settings import get_settings

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.mpi]


def les_spec(kit, case: str, **options):
    data = kit.tiny_spec().model_dump()
    data["name"] = f"gauss-les-{case}"
    data["fidelities"][1] = {
        "name": "les",
        "evaluator": "les",
        "case": case,
        "initial_points": 3,
        "cost": 10.0,
        "options": {"ranks": 1, **options},
    }
    data["optimizer"]["max_evaluations"] = {"gauss": 8, "les": 6}
    data["optimizer"]["max_failed"] = 10
    return type(kit.tiny_spec()).model_validate(data)


@pytest.fixture
def stand_in_registry(kit, monkeypatch, tmp_path):
    """The stand-in's cases as this process's LES registry, and a log of every run start."""
    starts = tmp_path / "starts.log"
    monkeypatch.setenv("MFBO_LES_CASE_DIR", str(kit.stand_in_dir))
    monkeypatch.setenv("STAND_IN_START_LOG", str(starts))  # the workers inherit it
    get_settings.cache_clear()
    yield starts
    get_settings.cache_clear()


def _rows(sessions, study_id):
    with sessions() as session:
        return session.scalars(
            select(Evaluation).where(Evaluation.study_id == study_id).order_by(Evaluation.id)
        ).all()


def _local_reference(kit, monkeypatch, tmp_path, spec):
    """run-local of the same study, with the same stand-in LES."""
    monkeypatch.setenv("MFBO_LES_RUN_DIR", str(tmp_path / "local_runs"))
    monkeypatch.setenv("MFBO_LES_COMMAND", kit.stand_in_command)
    monkeypatch.delenv("STAND_IN_START_LOG")
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT", "1")  # as the workers have it
    monkeypatch.setenv("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    get_settings.cache_clear()
    try:
        return run_local(spec)
    finally:
        get_settings.cache_clear()


def test_diverging_les_runs_fail_alone_and_none_starts_twice(
    request, kit, pg_schema_url, redis_url, start_worker, stand_in_registry, monkeypatch, tmp_path
):
    prefix = f"les-faults-{uuid.uuid4().hex[:8]}:"
    request.addfinalizer(lambda: _delete_keys(redis_url, prefix))
    spec = les_spec(kit, "stand_in_diverging_case")  # runs 1.5 s; |yaw| > 15 deg diverges
    sessions = kit.migrated(pg_schema_url)
    with sessions.begin() as session:
        study = scheduler.create_study(session, spec)
        ids = scheduler.start_study(session, study)
        study_id = study.id
    send_evaluations(ids, url=pg_schema_url, app=kit.app(redis_url, prefix))
    worker = start_worker(
        pg_schema_url,
        redis_url,
        "floris,les,scheduler",
        beat=True,
        broker_key_prefix=prefix,
        broker_visibility_timeout_s="1",
        max_attempts="2",
        reconcile_interval_s="1",
        requeue_after_s="1",
        harvest_interval_s="0.5",
    )
    (final,) = kit.wait(sessions, [study_id], [worker], timeout=400).values()
    assert final.status == StudyStatus.COMPLETED, (final.error, worker.tail())

    rows = [r for r in _rows(sessions, study_id) if r.evaluator == "les"]
    failed = [r for r in rows if r.status == EvaluationStatus.FAILED]
    assert failed, "the case must make some LES runs diverge"
    for row in failed:
        assert max(abs(v) for v in row.yaw) > 15.0
        assert "exited with code 3" in row.error and "CFL exceeded" in row.error
        assert row.attempts == 2  # retried as configured (MFBO_MAX_ATTEMPTS)
    for row in rows:
        if row.status == EvaluationStatus.SUCCEEDED:
            # a repeat of an evaluated point takes its result without a run (attempts 0)
            repeat = bool(row.extra and "repeat_of" in row.extra)
            assert row.attempts == (0 if repeat else 1) and max(abs(v) for v in row.yaw) <= 15.0
    # no run started twice: one start per attempt, each in a folder of its own
    started = stand_in_registry.read_text().split()
    print(
        f"LES evaluations {len(rows)}, failed {len(failed)}, attempts "
        f"{sum(r.attempts for r in rows)}, runs started {len(started)}"
    )
    assert len(started) == len(set(started)) == sum(r.attempts for r in rows)
    assert "re-sent evaluations" in worker.tail(500_000)  # reconcile did send duplicates

    reference = _local_reference(kit, monkeypatch, tmp_path, spec)
    kit.assert_same_trajectory(_rows(sessions, study_id), reference["history"])
    assert [str(r.status) for r in _rows(sessions, study_id)] == [
        h["status"] for h in reference["history"]
    ]
    assert final.best_yaw == pytest.approx(reference["best_yaw_deg"], abs=1e-3)


def test_an_les_run_past_its_time_limit_is_stopped_and_fails(
    kit, tmp_path, start_worker, stand_in_registry
):
    database = f"sqlite:///{tmp_path / 'mfbo.sqlite3'}"
    broker = f"sqla+sqlite:///{tmp_path / 'broker.sqlite3'}"
    sessions = kit.migrated(database)
    spec = les_spec(kit, "stand_in_slow_case", time_limit_s=2)  # the run would take 60 s
    with sessions.begin() as session:
        study = scheduler.create_study(session, spec)
        ids = scheduler.start_study(session, study)
        study_id = study.id
    send_evaluations(ids, url=database, app=kit.app(broker))
    started = time.monotonic()
    worker = start_worker(
        database, broker, "floris,les,scheduler", beat=True, max_attempts="1",
        harvest_interval_s="0.5",
    )  # fmt: skip
    (final,) = kit.wait(sessions, [study_id], [worker], timeout=120).values()
    assert time.monotonic() - started < 55, "the 60 s run was not stopped"
    # every LES run is slow: the zero-yaw baseline fails, and with it the study
    assert final.status == StudyStatus.FAILED, worker.tail()
    assert "zero-yaw baseline" in final.error and "time limit of 2 s" in final.error
    stopped = [
        r for r in _rows(sessions, study_id)
        if r.evaluator == "les" and r.status == EvaluationStatus.FAILED
    ]  # fmt: skip
    assert stopped and all("exceeded its time limit of 2 s" in r.error for r in stopped)
    for row in stopped:
        assert les.is_alive(row.handle) is False  # its process group was killed
        assert (Path(row.handle["run_dir"]) / les.STOPPED_FILE).is_file()


def _delete_keys(redis_url: str, prefix: str) -> None:
    client = redis.Redis.from_url(redis_url)
    for key in client.scan_iter(f"{prefix}*"):
        client.delete(key)
    client.close()
