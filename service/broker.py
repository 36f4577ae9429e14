"""The embedded broker: kombu's SQLAlchemy transport on SQLite, made fit for a service.

Two things make kombu's transport slow as it comes, both measured with
``bench/orchestration_overhead.py`` (the embedded ask/tell overhead per evaluation):

* It opens SQLite in rollback-journal mode with ``synchronous=FULL``: every publish and every
  delivery (a message is marked invisible) is a commit with several fsyncs, about 20 ms here.
  The broker file gets the same settings as the service's database (``service.db``): WAL and
  ``synchronous=NORMAL``, which survive the crash of any process (only a power cut may lose
  the last commits) and cost well under a millisecond.
* Its virtual transport polls an empty queue once a second (20 ms in the old subclass here),
  and each poll is an ORM query in a ``BEGIN IMMEDIATE`` transaction (the broker's write
  lock), about 2 ms of CPU: 100 ms of CPU per second and worker, and 10 ms of latency per hop
  on average. Here a poll first asks SQLite's ``PRAGMA data_version`` (no lock, tens of
  microseconds) whether anyone committed to the broker file since every consumed queue was
  last found empty; only then does it run kombu's query (and at least every ``FULL_POLL_S``
  anyway). So it polls every 2 ms while the broker is busy (a commit in the last
  ``ACTIVE_S``), and every 20 ms once it has been quiet: about 1 ms of latency per hop during
  a study, and under 10 ms of CPU per second for an idle worker.

The polling interval cannot be passed as a transport option to this transport (every option
goes to ``create_engine``), hence this subclass, selected by ``service.dispatch`` for
``sqla+...`` broker URLs.
"""

from __future__ import annotations

import fcntl
import json
import sqlite3
import time
from datetime import datetime
from queue import Empty
from typing import Any

from kombu.transport.sqlalchemy import Channel as SQLAlchemyChannel
from kombu.transport.sqlalchemy import Transport as SQLAlchemyTransport
from kombu.transport.sqlalchemy.models import metadata as kombu_metadata
from sqlalchemy import Engine, and_, event, select, update
from sqlalchemy.exc import IntegrityError

#: polling interval while the broker is busy (someone committed in the last ACTIVE_S) [s]
POLLING_INTERVAL_S = 0.002
#: polling interval of a broker that has been quiet for ACTIVE_S [s]
IDLE_POLLING_INTERVAL_S = 0.02
ACTIVE_S = 2.0
#: an empty queue is queried for real at least this often, whatever data_version says [s]
FULL_POLL_S = 1.0
BUSY_TIMEOUT_MS = 30_000


def _prepare_sqlite(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        cursor = dbapi_connection.cursor()
        cursor.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
        cursor.execute("PRAGMA journal_mode = WAL")
        cursor.execute("PRAGMA synchronous = NORMAL")
        cursor.close()


def _initialise_once(engine: Engine) -> None:
    """Create kombu's tables (and switch a new file to WAL) while holding an exclusive lock on
    ``FILE.init-lock``, so that processes starting together on a brand-new broker file take
    turns. Unserialised, one process's first connect or ``CREATE TABLE`` could fail with
    "database is locked" while another initialised the file; kombu then retried the publish on
    a channel it had just closed (``'NoneType' object has no attribute 'client'``), and the
    message was lost until the reconcile pass re-sent it a minute later."""
    database = engine.url.database
    if not database or database == ":memory:":
        return
    with open(f"{database}.init-lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            kombu_metadata.create_all(engine)  # no-op once the tables exist
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


class EmbeddedChannel(SQLAlchemyChannel):
    """kombu's SQLAlchemy channel with WAL and a cheap empty-queue check."""

    def __init__(self, connection: Any, **kwargs: Any) -> None:
        super().__init__(connection, **kwargs)
        self._watch: sqlite3.Connection | None = None
        self._watch_path: str | None = None
        self._empty_at: dict[str, tuple[int, float]] = {}
        self._version: int | None = None
        self._queue_ids: dict[str, int] = {}  # a queue's row never changes once created
        self.changed_at = time.monotonic()  # when data_version last changed

    def _queue_id(self, queue: str) -> int:
        queue_id = self._queue_ids.get(queue)
        if queue_id is None:
            queue_id = self._queue_ids[queue] = self._get_or_create(queue).id
            self.session.commit()  # end the read transaction the lookup began
        return queue_id

    def _get_or_create(self, queue: str) -> Any:
        """kombu's, safe across processes: kombu serialises the INSERT of a queue's row with a
        lock of its own process only, so two processes declaring a new queue at once made one
        fail on the row's UNIQUE name (and kombu then retried on a closed channel). Here the
        loser rolls back and reads the winner's row."""
        try:
            return super()._get_or_create(queue)
        except IntegrityError:
            self.session.rollback()
            return self.session.query(self.queue_cls).filter(self.queue_cls.name == queue).one()

    def _take(self, queue: str) -> Any:
        """kombu's ``_get`` in Core statements: the oldest visible message of the queue, marked
        invisible in the same write transaction (``BEGIN IMMEDIATE`` on SQLite, as kombu)."""
        queue_id = self._queue_id(queue)
        engine, _ = self._open()
        table = self.message_cls.__table__
        visible = and_(table.c.queue_id == queue_id, table.c.visible != False)  # noqa: E712
        if engine.dialect.name == "sqlite":
            # Every worker polls the same file: a worker whose queue is empty must not take
            # the write lock (the others would wait for it). A read, in WAL mode, takes none.
            with engine.connect() as connection:
                waiting = connection.execute(select(table.c.id).where(visible).limit(1)).first()
            if waiting is None:
                raise Empty()
        with engine.begin() as connection:
            if engine.dialect.name == "sqlite":
                connection.exec_driver_sql("BEGIN IMMEDIATE")
            row = connection.execute(
                select(table.c.id, table.c.payload)
                .where(visible)
                .order_by(table.c.timestamp, table.c.id)
                .limit(1)
                .with_for_update()
            ).first()
            if row is None:
                raise Empty()
            connection.execute(
                update(table)
                .where(table.c.id == row.id)
                .values(visible=False, timestamp=datetime.now(), version=table.c.version + 1)
            )
        return json.loads(row.payload)

    def _put(self, queue: str, payload: Any, **kwargs: Any) -> None:
        """kombu's publish as one Core INSERT (kombu's own is an ORM query for the queue row,
        a unit-of-work flush and a commit: several times the CPU of the INSERT itself)."""
        queue_id = self._queue_id(queue)
        engine, _ = self._open()
        table = self.message_cls.__table__
        with engine.begin() as connection:
            connection.execute(
                table.insert(),
                {
                    "visible": True,
                    "payload": json.dumps(payload),
                    "version": 1,
                    "queue_id": queue_id,
                },
            )

    def _engine_from_config(self) -> Engine:
        engine = super()._engine_from_config()  # once per broker URL and process
        if engine.dialect.name == "sqlite":
            _prepare_sqlite(engine)
            _initialise_once(engine)
        return engine

    def _data_version(self) -> int | None:
        """SQLite's count of commits to the broker file by other connections (None: not
        SQLite). Its own connection, in autocommit mode: reading it takes no lock."""
        if self._watch is None:
            if self._watch_path is None:
                engine, _ = self._open()
                database = engine.url.database if engine.dialect.name == "sqlite" else None
                self._watch_path = database if database and database != ":memory:" else ""
            if not self._watch_path:
                return None
            self._watch = sqlite3.connect(
                self._watch_path, isolation_level=None, check_same_thread=False
            )
        version = self._watch.execute("PRAGMA data_version").fetchone()[0]
        if version != self._version:
            self._version, self.changed_at = version, time.monotonic()
        return version

    def _get(self, queue: str) -> Any:
        version = self._data_version()
        now = time.monotonic()
        if version is not None:
            seen = self._empty_at.get(queue)
            if seen is not None and seen[0] == version and now - seen[1] < FULL_POLL_S:
                raise Empty()  # nobody committed since this queue was last found empty
        try:
            message = self._take(queue)
        except Empty:
            if version is not None:
                # The version read *before* the query: a commit after it is seen next time.
                self._empty_at[queue] = (version, now)
            raise
        self._empty_at.pop(queue, None)
        return message

    def nothing_new(self) -> bool:
        """Whether every queue this channel consumes was found empty since the last commit
        to the broker file (so a poll now would find nothing): no query, no lock."""
        if not self._active_queues:
            return False
        version = self._data_version()
        if version is None:
            return False
        now = time.monotonic()
        for queue in self._active_queues:
            seen = self._empty_at.get(queue)
            if seen is None or seen[0] != version or now - seen[1] >= FULL_POLL_S:
                return False
        return True

    def _purge(self, queue: str) -> int:
        self._empty_at.pop(queue, None)
        return super()._purge(queue)

    def close(self) -> None:
        if self._watch is not None:
            self._watch.close()
            self._watch = None
        super().close()


class EmbeddedTransport(SQLAlchemyTransport):
    """kombu's SQLAlchemy transport, WAL on SQLite, polling every 2 ms (cheaply)."""

    Channel = EmbeddedChannel
    polling_interval = POLLING_INTERVAL_S

    def drain_events(self, connection: Any, timeout: float | None = None) -> None:
        """kombu's loop (poll every channel, sleep ``polling_interval`` while all are empty),
        except that while no channel has anything new it only sleeps: the idle worker's
        cost is one ``PRAGMA data_version`` per channel and interval."""
        start = time.monotonic()
        while True:
            if self.channels and all(channel.nothing_new() for channel in self.channels):
                if timeout is not None and time.monotonic() - start >= timeout:
                    raise TimeoutError()
                time.sleep(self._interval())
                continue
            try:
                self.cycle.get(self._deliver, timeout=timeout)
            except Empty:
                if timeout is not None and time.monotonic() - start >= timeout:
                    raise TimeoutError() from None
                time.sleep(self._interval())
            else:
                return

    def _interval(self) -> float:
        """``polling_interval`` while anyone committed to the broker in the last ``ACTIVE_S``
        (a study in progress), else ``IDLE_POLLING_INTERVAL_S`` (an idle worker costs less)."""
        now = time.monotonic()
        if any(now - channel.changed_at < ACTIVE_S for channel in self.channels):
            return self.polling_interval
        return max(self.polling_interval, IDLE_POLLING_INTERVAL_S)
