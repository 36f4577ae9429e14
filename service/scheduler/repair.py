"""The repair pass: re-send what a lost message or a lost worker left behind.

The broker only wakes workers. Whatever it loses, the database still says what is queued,
running past its lease, or waiting for a step, and this pass (``study.reconcile``, run by
Celery beat) turns that back into messages.
"""

from __future__ import annotations

from datetime import timedelta

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from service.evaluations import release_expired
from service.models import Evaluation, EvaluationStatus, Study, StudyStatus, utcnow
from service.settings import get_settings

PENDING = (EvaluationStatus.QUEUED, EvaluationStatus.RUNNING)


def reconcile(session: Session) -> list[int]:
    """Release expired leases and find queued evaluations whose message is overdue.

    Running evaluations whose lease expired go back to the queue (or fail after their last
    attempt), and queued evaluations of running studies whose message is older than
    ``Settings.requeue_after_s`` are re-sent (their ``queued_at`` is reset). External
    evaluations are re-queued but not sent: external evaluators poll for them.

    Returns:
        Evaluation ids to send (again) after the commit.
    """
    released = {row.id for row in release_expired(session)}
    cutoff = utcnow() - timedelta(seconds=get_settings().requeue_after_s)
    running_studies = select(Study.id).where(Study.status == StudyStatus.RUNNING)
    stale = set(
        session.scalars(
            update(Evaluation)
            .where(
                Evaluation.status == EvaluationStatus.QUEUED,
                Evaluation.queued_at < cutoff,
                Evaluation.study_id.in_(running_studies.scalar_subquery()),
            )
            .values(queued_at=utcnow())
            .returning(Evaluation.id)
            .execution_options(synchronize_session=False)
        ).all()
    )
    ids = sorted(released | stale)
    if not ids:
        return []
    return list(
        session.scalars(
            select(Evaluation.id)
            .where(Evaluation.id.in_(ids), Evaluation.evaluator != "external")
            .order_by(Evaluation.id)
        ).all()
    )


def stalled_studies(session: Session) -> list[int]:
    """Running studies with nothing queued or running: their ``study.advance`` was lost (or
    never sent), so the reconcile task advances them."""
    busy = select(Evaluation.study_id).where(Evaluation.status.in_(PENDING))
    return list(
        session.scalars(
            select(Study.id)
            .where(Study.status == StudyStatus.RUNNING, Study.id.not_in(busy))
            .order_by(Study.id)
        ).all()
    )
