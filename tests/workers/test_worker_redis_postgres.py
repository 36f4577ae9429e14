"""A real Celery worker on Redis + PostgreSQL runs a study to the same result as run_local."""

from __future__ import annotations

import uuid

import pytest
import redis
from sqlalchemy import select

from service import scheduler
from service.dispatch import send_evaluations
from service.models import Evaluation, StudyStatus

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _delete_keys(redis_url: str, prefix: str) -> None:
    client = redis.Redis.from_url(redis_url)
    for key in client.scan_iter(f"{prefix}*"):
        client.delete(key)
    client.close()


def _run_on_a_worker(request, kit, pg_schema_url, redis_url, start_worker, spec):
    """Run ``spec`` to its end on a real FLORIS + scheduler worker: (sessions, the study's
    final row, the worker)."""
    # queues of its own (key prefix), so that no other test's worker takes these messages
    prefix = f"test-{uuid.uuid4().hex[:8]}:"
    request.addfinalizer(lambda: _delete_keys(redis_url, prefix))
    sessions = kit.migrated(pg_schema_url)
    app = kit.app(redis_url, prefix)
    worker = start_worker(pg_schema_url, redis_url, "floris,scheduler", broker_key_prefix=prefix)
    with sessions.begin() as session:
        study = scheduler.create_study(session, spec)
        ids = scheduler.start_study(session, study)
        study_id = study.id
    send_evaluations(ids, url=pg_schema_url, app=app)  # after the commit
    (study,) = kit.wait(sessions, [study_id], [worker], timeout=240).values()
    return sessions, study, worker


def test_study_completes_with_the_in_process_trajectory(
    request, kit, pg_schema_url, redis_url, start_worker, local_run
):
    sessions, study, worker = _run_on_a_worker(
        request, kit, pg_schema_url, redis_url, start_worker, kit.tiny_spec()
    )
    assert study.status == StudyStatus.COMPLETED, (study.error, worker.tail())
    with sessions() as session:
        rows = session.scalars(
            select(Evaluation).where(Evaluation.study_id == study.id).order_by(Evaluation.id)
        ).all()
        assert all(r.worker and r.worker.count(":") == 1 for r in rows)
        kit.assert_same_trajectory(rows, local_run["history"])
    assert study.best_yaw == pytest.approx(local_run["best_yaw_deg"], abs=1e-3)
    assert study.best_efficiency == pytest.approx(local_run["best_efficiency"])


def test_repeats_are_taken_without_a_run_and_the_study_goes_on(
    request, kit, pg_schema_url, redis_url, start_worker
):
    """A step whose proposal repeats an evaluated point (``service.loop.repeat_of``; here
    FLORIS with a 1 deg tolerance) writes it succeeded, sends it to no queue, and sends the
    study's next ``study.advance`` itself: no result will come back to do so."""
    import torch

    from service.runner import run_local
    from service.spec import load_spec

    data = load_spec(kit.CASE.parent / "two_turbines.yaml").model_dump()
    data["fidelities"][0]["repeat_tolerance_deg"] = 1.0
    spec = load_spec(data)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        local = run_local(spec)
    finally:
        torch.set_num_threads(threads)
    assert sum(h.get("repeat_of") is not None for h in local["history"]) >= 3

    sessions, study, worker = _run_on_a_worker(
        request, kit, pg_schema_url, redis_url, start_worker, spec
    )
    assert study.status == StudyStatus.COMPLETED, (study.error, worker.tail())
    with sessions() as session:
        rows = session.scalars(
            select(Evaluation).where(Evaluation.study_id == study.id).order_by(Evaluation.id)
        ).all()
        kit.assert_same_trajectory(rows, local["history"])
        by_id = {r.id: r for r in rows}
        repeats = [r for r in rows if r.extra and "repeat_of" in r.extra]
        assert len(repeats) == sum(h.get("repeat_of") is not None for h in local["history"])
        for r in rows:
            if r in repeats:
                assert r.worker is None and r.attempts == 0
                assert r.farm_power == by_id[r.extra["repeat_of"]].farm_power
            else:
                assert r.worker and r.attempts == 1
