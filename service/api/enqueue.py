"""Wake the workers once a request's rows are committed (called through ``after_commit``).

The broker only wakes workers; the database holds the state. If sending fails, the
scheduler's reconcile pass re-sends what is still queued. Messages go through
``service.dispatch`` and its Celery app, which is configured from the environment
(``MFBO_BROKER_URL`` / ``BROKER_URL``).
"""

from __future__ import annotations

from collections.abc import Sequence


def enqueue_advance(study_id: int) -> None:
    """Send ``study.advance(study_id)`` to the scheduler queue."""
    from service.dispatch import send_advance

    send_advance(study_id)


def enqueue_evaluations(evaluation_ids: Sequence[int], database_url: str) -> None:
    """Send new or re-queued evaluations to the queues of their fidelities.

    Args:
        evaluation_ids: committed evaluations (the API's own database at ``database_url``).
        database_url: the database the rows are in (dispatch reads their fidelity and kind).
    """
    if not evaluation_ids:
        return
    from service.dispatch import send_evaluations

    send_evaluations(list(evaluation_ids), url=database_url)
