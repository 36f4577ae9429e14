"""The workers' Celery app: the service's (``service.dispatch``) plus the task modules.

Start workers with ``mfbo worker --queue floris`` (or ``les``, ``scheduler``, any
evaluator's queue); add ``--beat`` to one of them to run the periodic reconcile and harvest
passes. Messages only wake workers: every task reads and writes state through the
database's idempotent path, so a message delivered twice, or lost and re-sent by reconcile,
does no harm.
"""

from __future__ import annotations

import signal
import threading
from typing import Any

from celery.exceptions import SoftTimeLimitExceeded
from celery.signals import task_postrun, task_prerun, worker_process_init

from service.dispatch import default_app

TASK_MODULES = ["workers.evaluate.batch", "workers.evaluate.launch", "workers.scheduler.tasks"]


@worker_process_init.connect
def _fresh_connections(**_: Any) -> None:
    # A forked pool process must not share the parent's pooled database connections.
    from service.db import dispose_engines

    dispose_engines()


def limit_tasks_by_alarm() -> None:
    """Enforce the soft time limit in a pool that runs tasks in the worker's main thread.

    Celery enforces time limits only in its prefork pool (its parent kills a child that runs
    too long). One-process scheduler and FLORIS workers run their tasks in the main process
    (``solo``: no hand-off through the pool's pipes; ``workers.__main__.default_pool``), so a stuck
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


celery_app = default_app()  # the one the tasks' own sends go through, too
celery_app.conf.include = TASK_MODULES
app = celery_app  # `celery -A workers.celery_app` looks for `app` or `celery`
