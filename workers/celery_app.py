"""The Celery app of the service, configured from ``service.settings``.

Start workers with ``celery -A workers.celery_app worker -Q floris`` (or ``-Q les``,
``-Q scheduler``, or several); add ``-B`` to one of them to run the periodic reconcile and LES
harvest passes. Messages only wake workers: every task reads and writes state through the
database's idempotent path, so a message delivered twice, or lost and re-sent by reconcile,
does no harm.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from celery import Celery
from celery.signals import worker_process_init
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


celery_app = create_celery_app()
app = celery_app  # `celery -A workers.celery_app` looks for `app` or `celery`
