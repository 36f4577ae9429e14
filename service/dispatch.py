"""Waking the workers: the broker connection, the queues, and what is sent where.

The service produces messages and the workers (``workers/``) consume them; everything both
sides must agree on lives here, so that ``workers`` imports ``service`` and never the
reverse. Messages only wake workers: the database holds the state, and whatever a broker
loses the reconcile pass re-sends.

Where an evaluation goes is its evaluator's route (``service.evaluators.route``): a
``Runs.BATCH`` evaluator gets one :attr:`Task.EVALUATE_BATCH` per study and fidelity on its
queue (the worker claims every queued row of it and evaluates them in one call), a
``Runs.LAUNCH`` evaluator one :attr:`Task.EVALUATE_LAUNCH` per evaluation, and an external
one nothing (external evaluators claim through the REST API). Tasks are sent by name, so the
API process never imports FLORIS or the LES code. Send only *after* the transaction that
created the rows has committed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from enum import StrEnum
from functools import cache
from pathlib import Path
from typing import Any, NamedTuple

from celery import Celery
from sqlalchemy import select
from sqlalchemy.engine import make_url

from service.evaluators import Runs, route, routes
from service.settings import Settings, get_settings

#: the queue of scheduling steps (model fits) and the periodic passes
SCHEDULER_QUEUE = "scheduler"


class Task(StrEnum):
    """Task names, ``domain.verb``."""

    EVALUATE_BATCH = "evaluate.batch"
    EVALUATE_LAUNCH = "evaluate.launch"
    EVALUATE_HARVEST = "evaluate.harvest"
    STUDY_ADVANCE = "study.advance"
    STUDY_RECONCILE = "study.reconcile"


def queues() -> list[str]:
    """Every queue a worker may consume: the scheduler's and each evaluator's."""
    return [SCHEDULER_QUEUE, *sorted({r.queue for r in routes() if r.queue is not None})]


def _broker_conf(
    broker_url: str, key_prefix: str = "", visibility_timeout_s: float | None = None
) -> dict[str, Any]:
    if not broker_url.startswith("sqla+"):
        options: dict[str, Any] = {"global_keyprefix": key_prefix} if key_prefix else {}
        if visibility_timeout_s is not None and broker_url.startswith("redis"):
            options["visibility_timeout"] = visibility_timeout_s
        return {"broker_url": broker_url, "broker_transport_options": options}
    url = broker_url.removeprefix("sqla+")
    options = {}
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        if parsed.database and parsed.database != ":memory:":
            Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
        options["connect_args"] = {"timeout": 30}  # wait for the file lock, do not fail
    return {
        "broker_url": url,
        "broker_transport": "service.broker:EmbeddedTransport",
        "broker_transport_options": options,
    }


def create_celery_app(settings: Settings | None = None, include: Sequence[str] = ()) -> Celery:
    """A Celery app for ``settings`` (default: the process's settings).

    Reliability settings: late acks and rejection on worker loss (a message is redelivered if
    its worker dies), prefetch 1 (a long task never sits on messages others could take), hard
    and soft time limits, no result backend (results live in the database).

    Args:
        include: task modules to import (a worker's; a sender needs none).
    """
    settings = settings or get_settings()
    app = Celery("mfbo", include=list(include))
    app.conf.update(
        **_broker_conf(
            settings.broker_url,
            settings.broker_key_prefix,
            settings.broker_visibility_timeout_s,
        ),
        task_routes={
            Task.STUDY_ADVANCE.value: {"queue": SCHEDULER_QUEUE},
            Task.STUDY_RECONCILE.value: {"queue": SCHEDULER_QUEUE},
        },
        task_default_queue=SCHEDULER_QUEUE,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_time_limit=settings.task_time_limit_s,
        task_soft_time_limit=0.9 * settings.task_time_limit_s,
        task_ignore_result=True,
        task_serializer="json",
        accept_content=["json"],
        broker_connection_retry_on_startup=True,
        worker_hijack_root_logger=False,
        # A periodic pass that waited longer than its period is stale: the next one will come
        # (no backlog piles up where, e.g., no LES worker runs).
        beat_schedule={
            "reconcile": {
                "task": Task.STUDY_RECONCILE.value,
                "schedule": settings.reconcile_interval_s,
                "options": {"expires": settings.reconcile_interval_s},
            },
            **{
                f"harvest-{r.queue}": {
                    "task": Task.EVALUATE_HARVEST.value,
                    "schedule": settings.harvest_interval_s,
                    "options": {"expires": settings.harvest_interval_s, "queue": r.queue},
                }
                for r in routes()
                if r.runs == Runs.LAUNCH
            },
        },
        beat_schedule_filename=str(settings.beat_schedule_path),
    )
    return app


@cache
def default_app() -> Celery:
    """The process's Celery app (its settings'): the sender's, and the workers' own."""
    return create_celery_app()


class Queued(NamedTuple):
    """What sending an evaluation needs to know of it (a row of the evaluations table)."""

    id: int
    study_id: int
    fidelity: str
    evaluator: str


Row = Queued | Any  # or a result row with these four columns


def _send(app: Celery | None, task: Task, *args: Any, queue: str | None = None) -> None:
    options = {"queue": queue} if queue is not None else {}
    (app or default_app()).send_task(task.value, args=list(args), **options)


def _send_batches(app: Celery | None, queue: str, rows: Sequence[Row]) -> None:
    for study_id, fidelity in sorted({(r.study_id, r.fidelity) for r in rows}):
        _send(app, Task.EVALUATE_BATCH, study_id, fidelity, queue=queue)


def _send_launches(app: Celery | None, queue: str, rows: Sequence[Row]) -> None:
    for row in rows:
        _send(app, Task.EVALUATE_LAUNCH, row.id, queue=queue)


#: how each kind of evaluator's evaluations are sent (external ones: not at all)
SENDERS: dict[Runs, Callable[[Celery | None, str, Sequence[Row]], None]] = {
    Runs.BATCH: _send_batches,
    Runs.LAUNCH: _send_launches,
}


def send_rows(rows: Sequence[Row], app: Celery | None = None) -> None:
    """Wake the workers of these (committed) evaluations, described by the caller (who
    created them and knows where they go: no read of the database).

    Raises:
        EvaluatorUnavailable: an evaluation's evaluator is not registered.
    """
    by_kind: dict[str, list[Row]] = {}
    for row in rows:
        by_kind.setdefault(row.evaluator, []).append(row)
    for kind, group in by_kind.items():
        target = route(kind)
        sender = SENDERS.get(target.runs)
        if sender is not None and target.queue is not None:
            sender(app, target.queue, group)


def send_evaluations(
    evaluation_ids: Sequence[int], url: str | None = None, app: Celery | None = None
) -> None:
    """Wake the workers of these (committed) evaluations, read from the database.

    Args:
        evaluation_ids: ids returned by the scheduler, after their transaction committed.
        url: database URL (default: the settings').
        app: Celery app to send with (default: one for the process's settings).
    """
    if not evaluation_ids:
        return
    from service.db import session_scope
    from service.models import Evaluation

    with session_scope(url, read_only=True) as session:
        rows = session.execute(
            select(Evaluation.id, Evaluation.study_id, Evaluation.fidelity, Evaluation.evaluator)
            .where(Evaluation.id.in_(list(evaluation_ids)))
            .order_by(Evaluation.id)
        ).all()
    send_rows(rows, app)


def send_advance(study_id: int, app: Celery | None = None) -> None:
    """Ask the scheduler queue for one ``advance`` step of a study."""
    _send(app, Task.STUDY_ADVANCE, study_id)
