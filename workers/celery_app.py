"""The Celery app of the service, configured from ``service.settings``.

Start workers with ``celery -A workers.celery_app worker -Q floris`` (or ``-Q les``,
``-Q scheduler``, or several); add ``-B`` to one of them to run the periodic reconcile and LES
harvest passes. Messages only wake workers: every task reads and writes state through the
database's idempotent path, so a message delivered twice, or lost and re-sent by reconcile,
does no harm.
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Any

from celery import Celery
from celery.exceptions import SoftTimeLimitExceeded
from celery.signals import task_postrun, task_prerun, worker_process_init
from sqlalchemy.engine import make_url

from service.settings import Settings, get_settings
from workers.queues import TASK_ROUTES, Queue, Task

TASK_MODULES = ["workers.floris.tasks", "workers.les.tasks", "workers.scheduler.tasks"]


def _broker_conf(broker_url: str, key_prefix: str = "") -> dict[str, Any]:
    if not broker_url.startswith("sqla+"):
        options = {"global_keyprefix": key_prefix} if key_prefix else {}
        return {"broker_url": broker_url, "broker_transport_options": options}
    url = broker_url.removeprefix("sqla+")
    options: dict[str, Any] = {}
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        if parsed.database and parsed.database != ":memory:":
            Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
        options["connect_args"] = {"timeout": 30}  # wait for the file lock, do not fail
    return {
        "broker_url": url,
        "broker_transport": "workers.broker:EmbeddedTransport",
        "broker_transport_options": options,
    }


def create_celery_app(settings: Settings | None = None) -> Celery:
    """A Celery app for ``settings`` (default: the process's settings).

    Reliability settings: late acks and rejection on worker loss (a message is redelivered if
    its worker dies), prefetch 1 (a long task never sits on messages others could take), hard
    and soft time limits, no result backend (results live in the database).
    """
    settings = settings or get_settings()
    app = Celery("mfbo", include=TASK_MODULES)
    app.conf.update(
        **_broker_conf(settings.broker_url, settings.broker_key_prefix),
        task_routes=TASK_ROUTES,
        task_default_queue=Queue.SCHEDULER.value,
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
            "harvest-les": {
                "task": Task.LES_HARVEST.value,
                "schedule": settings.harvest_interval_s,
                "options": {"expires": settings.harvest_interval_s},
            },
        },
        beat_schedule_filename=str(settings.beat_schedule_path),
    )
    return app


@worker_process_init.connect
def _fresh_connections(**_: Any) -> None:
    # A forked pool process must not share the parent's pooled database connections.
    from service.db import dispose_engines

    dispose_engines()


def limit_tasks_by_alarm() -> None:
    """Enforce the soft time limit in a pool that runs tasks in the worker's main thread.

    Celery enforces time limits only in its prefork pool (its parent kills a child that runs
    too long). One-process scheduler and FLORIS workers run their tasks in the main process
    (``solo``: no hand-off through the pool's pipes; ``service.cli.default_pool``), so a stuck
    task is stopped here instead: ``SIGALRM`` after the task's (or the app's) soft time limit raises
    :class:`SoftTimeLimitExceeded` in the task, which fails; nothing is half-written (the
    task's transaction rolls back), and the reconcile pass advances the study again, since it
    is left with nothing in flight. Code that never returns to the interpreter (a blocked C
    call) is not interrupted: the worker is then stuck until it is restarted, where prefork
    would have killed and replaced the child.
    """
    task_prerun.connect(_arm_alarm, weak=False)
    task_postrun.connect(_disarm_alarm, weak=False)


def _on_alarm(_signum: int, _frame: Any) -> None:
    raise SoftTimeLimitExceeded("the task ran past its soft time limit")


def _arm_alarm(task: Any = None, **_: Any) -> None:
    if threading.current_thread() is not threading.main_thread():
        return  # signals reach the main thread only (a threads pool has no alarm)
    limit = getattr(task, "soft_time_limit", None) or task.app.conf.task_soft_time_limit
    if limit:
        signal.signal(signal.SIGALRM, _on_alarm)
        signal.setitimer(signal.ITIMER_REAL, float(limit))


def _disarm_alarm(**_: Any) -> None:
    if threading.current_thread() is threading.main_thread():
        signal.setitimer(signal.ITIMER_REAL, 0)


celery_app = create_celery_app()
app = celery_app  # `celery -A workers.celery_app` looks for `app` or `celery`
