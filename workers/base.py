"""What every task shares: its worker name, and which errors are worth a retry."""

from __future__ import annotations

import os
import socket

import kombu.exceptions
import redis.exceptions
import sqlalchemy.exc

#: Errors that may pass (a database or broker restarting, SQLite busy): the task is retried.
#: Anything else is a bug or a bad input and is recorded, not retried.
TRANSIENT_ERRORS: tuple[type[BaseException], ...] = (
    sqlalchemy.exc.OperationalError,
    sqlalchemy.exc.InterfaceError,
    kombu.exceptions.OperationalError,
    redis.exceptions.ConnectionError,
    redis.exceptions.TimeoutError,
    ConnectionError,
)


#: How every task that touches the database or the broker retries: only on TRANSIENT_ERRORS,
#: with exponential back-off (capped at 30 s), five times.
RETRY_POLICY: dict[str, object] = {
    "autoretry_for": TRANSIENT_ERRORS,
    "retry_backoff": True,
    "retry_backoff_max": 30,
    "max_retries": 5,
}


def worker_name() -> str:
    """This process as a lease holder: ``host:pid`` (unique among running workers)."""
    return f"{socket.gethostname()}:{os.getpid()}"
