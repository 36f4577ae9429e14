"""Queues and the one routing table: which task runs on which queue.

FLORIS work and LES launches go to their own queues so that each pool of workers can be sized
for its fidelity (many cheap FLORIS workers, a few LES launchers next to the MPI cluster);
scheduling steps (model fitting) go to a third.
"""

from __future__ import annotations

from enum import StrEnum


class Queue(StrEnum):
    """The Celery queues of the service."""

    FLORIS = "floris"
    LES = "les"
    SCHEDULER = "scheduler"


class Task(StrEnum):
    """Task names, ``domain.verb``."""

    FLORIS_EVALUATE = "floris.evaluate"
    LES_LAUNCH = "les.launch"
    LES_HARVEST = "les.harvest"
    STUDY_ADVANCE = "study.advance"
    STUDY_RECONCILE = "study.reconcile"


_QUEUE_OF_TASK: dict[Task, Queue] = {
    Task.FLORIS_EVALUATE: Queue.FLORIS,
    Task.LES_LAUNCH: Queue.LES,
    Task.LES_HARVEST: Queue.LES,
    Task.STUDY_ADVANCE: Queue.SCHEDULER,
    Task.STUDY_RECONCILE: Queue.SCHEDULER,
}
#: Celery's ``task_routes`` (plain strings, as they travel in messages)
TASK_ROUTES: dict[str, dict[str, str]] = {
    task.value: {"queue": queue.value} for task, queue in _QUEUE_OF_TASK.items()
}
