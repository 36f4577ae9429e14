"""A study's lifecycle: create, start (queue the initial design), pause, resume, cancel.

None of these fits a surrogate (they run inside API requests): starting asks the loop for the
initial design only, and resuming leaves the next step to a ``study.advance`` the caller
sends after the commit.
"""

from __future__ import annotations

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from service import loop
from service.models import Evaluation, EvaluationStatus, Study, StudyMode, StudyStatus, utcnow
from service.spec import StudySpec, parsed_spec

from .errors import StudyNotFound, StudyStateError
from .persistence import insert_evaluations


def create_study(
    session: Session, spec: StudySpec, owner: str | None = None, seed: int | None = None
) -> Study:
    """Add a new study (status ``created``) for a validated spec; call :func:`start_study` next.

    Args:
        spec: the validated study spec; stored as JSON.
        owner: who submitted it.
        seed: overrides ``spec.seed``.
    """
    study = Study(
        name=spec.name,
        spec=spec.model_dump(mode="json"),
        seed=spec.seed if seed is None else int(seed),
        mode=StudyMode(spec.optimizer.mode),
        owner=owner,
        status=StudyStatus.CREATED,
    )
    session.add(study)
    session.flush()
    return study


def start_study(session: Session, study: Study) -> list[int]:
    """Queue the initial design (LHS per fidelity + zero-yaw baseline at the highest fidelity).

    Returns:
        The new evaluation ids, in creation order, to send after the commit.

    Raises:
        StudyStateError: the study was already started.
    """
    if study.status != StudyStatus.CREATED:
        raise StudyStateError(f"study {study.id} is {study.status}; only a created study starts")
    session.flush()
    spec = parsed_spec(study.spec)
    ids = insert_evaluations(
        session, study.id, spec, loop.initial_design(spec, seed=study.seed), utcnow()
    )
    study.status = StudyStatus.RUNNING
    session.flush()
    return ids


def lock_study(session: Session, study_id: int) -> Study:
    """The study's row, locked until the commit (``SELECT ... FOR UPDATE`` on PostgreSQL)."""
    study = session.scalars(
        select(Study)
        .where(Study.id == study_id)
        .with_for_update()
        .execution_options(populate_existing=True)
    ).first()
    if study is None:
        raise StudyNotFound(study_id)
    return study


def pause_study(session: Session, study_id: int) -> Study:
    """Stop proposing and claiming for a running study; what is running may still report."""
    study = lock_study(session, study_id)
    if study.status != StudyStatus.RUNNING:
        raise StudyStateError(f"study {study_id} is {study.status}; only a running study pauses")
    study.status = StudyStatus.PAUSED
    session.flush()
    return study


def resume_study(session: Session, study_id: int) -> list[int]:
    """Resume a paused study where it stopped; nothing was lost while it was paused.

    The caller sends the returned evaluations *and* a ``study.advance`` after the commit; the
    reconcile pass would also advance a study left with nothing in flight.

    Returns:
        The ids of its queued evaluations, to send again after the commit.
    """
    study = lock_study(session, study_id)
    if study.status != StudyStatus.PAUSED:
        raise StudyStateError(f"study {study_id} is {study.status}; only a paused study resumes")
    study.status = StudyStatus.RUNNING
    session.flush()
    queued = session.scalars(
        update(Evaluation)
        .where(Evaluation.study_id == study_id, Evaluation.status == EvaluationStatus.QUEUED)
        .values(queued_at=utcnow())
        .returning(Evaluation.id)
        .execution_options(synchronize_session=False)
    ).all()
    return sorted(queued)


def cancel_study(session: Session, study_id: int) -> Study:
    """Cancel a study: nothing more is proposed and its queued evaluations fail as cancelled.

    Running evaluations may still report their results (they are kept).
    """
    study = lock_study(session, study_id)
    if study.status.is_final:
        raise StudyStateError(f"study {study_id} is already {study.status}")
    study.status = StudyStatus.CANCELLED
    study.stop_reason = "cancelled"
    session.execute(
        update(Evaluation)
        .where(Evaluation.study_id == study_id, Evaluation.status == EvaluationStatus.QUEUED)
        .values(status=EvaluationStatus.FAILED, error="study cancelled", finished_at=utcnow())
        .execution_options(synchronize_session=False)
    )
    session.flush()
    return study
