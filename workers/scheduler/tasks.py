"""``study.advance`` (one scheduling step) and ``study.reconcile`` (the repair pass)."""

from __future__ import annotations

import logging

from service import scheduler
from service.db import session_scope
from service.dispatch import Queued, Task, send_advance, send_evaluations, send_rows
from workers.base import RETRY_POLICY, TRANSIENT_ERRORS
from workers.celery_app import celery_app

log = logging.getLogger(__name__)

#: plans of one ``study.advance`` before it leaves the study to the next event
MAX_PLANS = 5


@celery_app.task(
    name=Task.STUDY_ADVANCE.value,
    **RETRY_POLICY,
)
def advance(study_id: int) -> list[int]:
    """One scheduling step; its new evaluations are sent after the commit.

    The step is planned (the surrogate fitted) in a read-only transaction, so that a fit that
    takes seconds blocks no request and no worker, then applied in a short second one,
    guarded by the study's version; if the study changed in between, it is planned again. A step that writes nothing (the study
    waits for evaluations in flight) is not applied: no write transaction, no lock taken
    from the requests (see ``Step.empty``).

    Returns:
        The new evaluation ids.
    """
    for _ in range(MAX_PLANS):
        try:
            with session_scope(read_only=True) as session:
                step = scheduler.plan_step(session, study_id)
            if step.empty:
                return []
            # On PostgreSQL the write is one statement (service.scheduler.persistence):
            # autocommit spares its BEGIN and COMMIT round trips. On SQLite it changes nothing.
            with session_scope(autocommit=True) as session:
                ids = scheduler.apply_step(session, step)
            break
        except scheduler.StudyNotFound:
            log.info("study %s no longer exists; nothing to advance", study_id)
            return []
        except scheduler.StepOutdated as exc:
            log.info("%s; planning again", exc)
    else:
        # Results keep arriving faster than a step is planned: the next event steps again.
        log.warning("study %s: no step applied after %d plans", study_id, MAX_PLANS)
        return []
    # The step says where its evaluations go: sent without reading them back.
    send_rows(
        [
            Queued(evaluation_id, study_id, fidelity, evaluator)
            for evaluation_id, (fidelity, evaluator) in zip(ids, step.targets, strict=True)
        ]
    )
    if step.repeated:  # repeats took an earlier result: nothing will report, so step again
        send_advance(study_id)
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
