"""``study.advance`` (one scheduling step) and ``study.reconcile`` (the repair pass)."""

from __future__ import annotations

import logging

from sqlalchemy.orm.exc import StaleDataError

from service import scheduler
from service.db import session_scope
from workers.base import TRANSIENT_ERRORS
from workers.celery_app import celery_app
from workers.dispatch import send_advance, send_evaluations
from workers.queues import Task

log = logging.getLogger(__name__)


@celery_app.task(
    name=Task.STUDY_ADVANCE.value,
    autoretry_for=TRANSIENT_ERRORS,
    retry_backoff=True,
    retry_backoff_max=30,
    max_retries=5,
)
def advance(study_id: int) -> list[int]:
    """One ``scheduler.advance`` step; its new evaluations are sent after the commit.

    Returns:
        The new evaluation ids.
    """
    try:
        with session_scope() as session:
            ids = scheduler.advance(session, study_id)
    except scheduler.StudyNotFound:
        log.info("study %s no longer exists; nothing to advance", study_id)
        return []
    except StaleDataError:
        # Another process advanced the same study first (version check): its step stands.
        log.info("study %s was advanced concurrently; this step is dropped", study_id)
        return []
    send_evaluations(ids)
    return ids


@celery_app.task(
    name=Task.STUDY_RECONCILE.value,
    autoretry_for=TRANSIENT_ERRORS,
    retry_backoff=True,
    max_retries=3,
)
def reconcile() -> dict[str, list[int]]:
    """Re-send lost or expired evaluations and advance studies whose step message was lost.

    Returns:
        ``{"resent": evaluation ids, "advanced": study ids}``.
    """
    with session_scope() as session:
        ids = scheduler.reconcile(session)
        stalled = scheduler.stalled_studies(session)
    send_evaluations(ids)
    for study_id in stalled:
        send_advance(study_id)
    if ids or stalled:
        log.info("reconcile: re-sent evaluations %s, advanced studies %s", ids, stalled)
    return {"resent": ids, "advanced": stalled}
