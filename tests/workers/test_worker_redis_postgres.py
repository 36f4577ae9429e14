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


def test_study_completes_with_the_in_process_trajectory(
    request, kit, pg_schema_url, redis_url, start_worker, local_run
):
    # queues of its own (key prefix), so that no other test's worker takes these messages
    prefix = f"test-{uuid.uuid4().hex[:8]}:"
    request.addfinalizer(lambda: _delete_keys(redis_url, prefix))
    sessions = kit.migrated(pg_schema_url)
    app = kit.app(redis_url, prefix)
    worker = start_worker(pg_schema_url, redis_url, "floris,scheduler", broker_key_prefix=prefix)
    with sessions.begin() as session:
        study = scheduler.create_study(session, kit.tiny_spec())
        ids = scheduler.start_study(session, study)
        study_id = study.id
    send_evaluations(ids, url=pg_schema_url, app=app)  # after the commit

    (study,) = kit.wait(sessions, [study_id], [worker], timeout=240).values()
    assert study.status == StudyStatus.COMPLETED, (study.error, worker.tail())
    with sessions() as session:
        rows = session.scalars(
            select(Evaluation).where(Evaluation.study_id == study_id).order_by(Evaluation.id)
        ).all()
        assert all(r.worker and r.worker.count(":") == 1 for r in rows)
        kit.assert_same_trajectory(rows, local_run["history"])
    assert study.best_yaw == pytest.approx(local_run["best_yaw_deg"], abs=1e-3)
    assert study.best_efficiency == pytest.approx(local_run["best_efficiency"])
