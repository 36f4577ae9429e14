"""Send work to the queues *after* the transaction that created it has committed.

``send_evaluations`` turns evaluation ids into messages: one ``floris.evaluate`` per study and
FLORIS fidelity (the worker batches every queued row of it into one FLORIS call), one
``les.launch`` per LES evaluation, and nothing for ``external`` fidelities (external
evaluators claim through the REST API). Tasks are sent by name, so the API process never
imports FLORIS or the LES code.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

from celery import Celery
from sqlalchemy import select

from service.db import session_scope
from service.models import Evaluation
from workers.queues import Task


class Queued(NamedTuple):
    """What sending an evaluation needs to know of it (a row of the evaluations table)."""

    id: int
    study_id: int
    fidelity: str
    evaluator: str


Row = Queued | Any  # or a result row with these four columns


def _send(app: Celery | None, task: Task, *args: Any) -> None:
    if app is None:
        from workers.celery_app import celery_app as app
    app.send_task(task.value, args=list(args))


def _send_floris(app: Celery | None, rows: Sequence[Row]) -> None:
    for study_id, fidelity in sorted({(r.study_id, r.fidelity) for r in rows}):
        _send(app, Task.FLORIS_EVALUATE, study_id, fidelity)


def _send_les(app: Celery | None, rows: Sequence[Row]) -> None:
    for row in rows:
        _send(app, Task.LES_LAUNCH, row.id)


def _send_nothing(app: Celery | None, rows: Sequence[Row]) -> None:
    """External evaluators poll ``POST /studies/{id}/claims``; nothing to wake."""


#: evaluator kind -> how its evaluations are sent (a registry, not an if/else chain)
SENDERS: dict[str, Callable[[Celery | None, Sequence[Row]], None]] = {
    "floris": _send_floris,
    "les": _send_les,
    "external": _send_nothing,
}


def send_evaluations(
    evaluation_ids: Sequence[int], url: str | None = None, app: Celery | None = None
) -> None:
    """Wake the workers of these (committed) evaluations.

    Args:
        evaluation_ids: ids returned by the scheduler, after their transaction committed.
        url: database URL (default: the settings').
        app: Celery app to send with (default: ``workers.celery_app.celery_app``).

    Raises:
        KeyError: an evaluation's evaluator has no sender (a new evaluator kind needs one).
    """
    if not evaluation_ids:
        return
    with session_scope(url, read_only=True) as session:
        rows = session.execute(
            select(Evaluation.id, Evaluation.study_id, Evaluation.fidelity, Evaluation.evaluator)
            .where(Evaluation.id.in_(list(evaluation_ids)))
            .order_by(Evaluation.id)
        ).all()
    send_rows(rows, app)


def send_rows(rows: Sequence[Row], app: Celery | None = None) -> None:
    """Wake the workers of these (committed) evaluations, described by the caller (who
    created them and knows where they go: no read of the database).

    Raises:
        KeyError: an evaluation's evaluator has no sender.
    """
    by_kind: dict[str, list[Row]] = {}
    for row in rows:
        by_kind.setdefault(row.evaluator, []).append(row)
    for kind, group in by_kind.items():
        if kind not in SENDERS:
            raise KeyError(
                f"no queue for evaluator {kind!r} (evaluations {[r.id for r in group]}); "
                f"known: {sorted(SENDERS)}"
            )
        SENDERS[kind](app, group)


def send_advance(study_id: int, app: Celery | None = None) -> None:
    """Ask the scheduler queue for one ``advance`` step of a study."""
    _send(app, Task.STUDY_ADVANCE, study_id)
