"""``python -m workers --queue Q``: one Celery worker process (what ``mfbo worker`` becomes).

The queue is the scheduler's or an evaluator's (``service.dispatch.queues()``); the pool
defaults by what the queue's tasks are (:func:`default_pool`).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from service.dispatch import SCHEDULER_QUEUE, queues
from service.evaluators import Runs, routes


def solo_queues() -> set[str]:
    """Queues whose tasks are short (database work plus an engine fit or one batched
    evaluator call) and taken one at a time: the scheduler's and every batch evaluator's."""
    return {SCHEDULER_QUEUE, *(r.queue for r in routes() if r.runs == Runs.BATCH and r.queue)}


def default_pool(queue: str, concurrency: int) -> str:
    """The Celery pool when ``--pool`` is not given.

    ``solo`` for a one-process scheduler or batch (FLORIS) worker: prefork with one child
    runs the same one task at a time, plus a hand-off through pipes per message (about a
    millisecond on each BO step; bench/orchestration_overhead.py). ``prefork`` when more
    processes are asked for, and for launch queues (the LES), where its hard time limit kills
    a stuck child. Under ``solo`` the time limit is a SIGALRM
    (``workers.celery_app.limit_tasks_by_alarm``).
    """
    return "solo" if queue in solo_queues() and concurrency == 1 else "prefork"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mfbo worker", description=__doc__)
    parser.add_argument("--queue", required=True)
    parser.add_argument("--concurrency", type=int, default=1)
    parser.add_argument("--pool", default=None)
    parser.add_argument("--beat", action="store_true")
    parser.add_argument("--log-level", default="info")
    args = parser.parse_args(argv)
    known = queues()
    if args.queue not in known:
        parser.error(f"--queue {args.queue!r}: expected one of {', '.join(known)}")
    if args.concurrency < 1:
        parser.error(f"--concurrency must be at least 1, got {args.concurrency}")

    from service.settings import get_settings
    from workers.celery_app import celery_app, limit_tasks_by_alarm

    celery_argv = [
        "worker",
        "--queues",
        args.queue,
        "--concurrency",
        str(args.concurrency),
        "--hostname",
        f"{args.queue}-{os.getpid()}@%h",
        "--loglevel",
        args.log_level.upper(),
        "--without-gossip",
        "--without-mingle",
    ]
    pool = args.pool or default_pool(args.queue, args.concurrency)
    celery_argv += ["--pool", pool]
    if pool == "solo":  # Celery enforces time limits only in prefork
        limit_tasks_by_alarm()
    if args.beat:
        # Beat's state file (MFBO_BEAT_SCHEDULE_PATH): without its folder beat would log an
        # error and run on without any periodic pass, so no reconcile would ever happen.
        get_settings().beat_schedule_path.parent.mkdir(parents=True, exist_ok=True)
        celery_argv.append("--beat")
    celery_app.worker_main(celery_argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
