"""The scheduler queue's worker runs tasks in its main process (``solo``), where Celery
enforces no time limits: ``limit_tasks_by_alarm`` stops a task that runs too long."""

from __future__ import annotations

import signal
import time

import pytest
from celery import Celery
from celery.exceptions import SoftTimeLimitExceeded

from workers.celery_app import limit_tasks_by_alarm


@pytest.fixture
def eager_app() -> Celery:
    app = Celery("alarm-test")
    app.conf.update(task_always_eager=True, task_eager_propagates=True, task_soft_time_limit=5)
    limit_tasks_by_alarm()
    yield app
    signal.setitimer(signal.ITIMER_REAL, 0)
    signal.signal(signal.SIGALRM, signal.SIG_DFL)


def test_a_task_past_its_soft_limit_is_stopped(eager_app: Celery) -> None:
    @eager_app.task(soft_time_limit=0.2)
    def stuck() -> str:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # returns to the interpreter: interruptible
            time.sleep(0.01)
        return "finished"

    started = time.monotonic()
    with pytest.raises(SoftTimeLimitExceeded):
        stuck.apply().get()
    assert time.monotonic() - started < 2.0


def test_a_task_within_its_limit_finishes_and_the_alarm_is_disarmed(eager_app: Celery) -> None:
    @eager_app.task(soft_time_limit=0.3)
    def quick() -> str:
        return "done"

    assert quick.apply().get() == "done"
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)  # no alarm left for later code
    time.sleep(0.4)  # an alarm left armed would raise here


def test_the_app_limit_applies_when_the_task_has_none(eager_app: Celery) -> None:
    eager_app.conf.task_soft_time_limit = 0.2

    @eager_app.task
    def stuck() -> None:
        time.sleep(5)

    with pytest.raises(SoftTimeLimitExceeded):
        stuck.apply().get()
