"""Shared fixtures: real PostgreSQL and Redis on 127.0.0.1 (started by .ci/run), SQLite files."""

from __future__ import annotations

import os
import socket
import threading

import pytest

POSTGRES_URL = os.environ.get(
    "MFBO_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
REDIS_URL = os.environ.get("MFBO_TEST_REDIS_URL", "redis://127.0.0.1:6379/0")


class Relay:
    """Forwards 127.0.0.1:port to ``target`` until cut (every connection closed, new ones
    refused, as a database restart or a network cut would do); restore() listens again."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        from service.supervisor import free_port

        self.port = free_port("127.0.0.1")
        self._sockets: list[socket.socket] = []
        self._lock = threading.Lock()
        self.restore()

    def restore(self) -> None:
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(64)
        self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def cut(self) -> None:
        try:  # wakes the thread blocked in accept() (close() alone would not, on Linux)
            self._listener.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._listener.close()
        with self._lock:
            for sock in self._sockets:
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                sock.close()
            self._sockets.clear()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return  # cut
            upstream = socket.create_connection(self.target)
            with self._lock:
                self._sockets += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    @staticmethod
    def _pipe(source: socket.socket, sink: socket.socket) -> None:
        try:
            while data := source.recv(65536):
                sink.sendall(data)
        except OSError:
            pass
        finally:
            for sock in (source, sink):
                try:
                    sock.close()
                except OSError:
                    pass


@pytest.fixture
def tcp_relay():
    """``tcp_relay((host, port))``: a :class:`Relay` to that address, cut at teardown."""
    made: list[Relay] = []

    def make(target: tuple[str, int]) -> Relay:
        made.append(Relay(target))
        return made[-1]

    yield make
    for relay in made:
        relay.cut()


@pytest.fixture(scope="session")
def postgres_url() -> str:
    return POSTGRES_URL


@pytest.fixture(scope="session")
def redis_url() -> str:
    return REDIS_URL


def make_key(database_url: str, scope: str = "admin", owner: str = "tester") -> str:
    """A new API key of ``scope`` for ``owner``, made straight in the database."""
    from service.auth import create_key
    from service.db import session_scope

    with session_scope(database_url) as session:
        _, key = create_key(session, scope=scope, owner=owner)
    return key


@pytest.fixture(scope="session")
def new_key():
    """:func:`make_key`, for test modules (importlib mode cannot import conftest)."""
    return make_key


@pytest.fixture
def scratch_stack(postgres_url: str, redis_url: str):
    """``{"database_url", "broker_url", "prefix", "env"}``: a PostgreSQL schema and a Redis
    key prefix of the test's own (the ``MFBO_*`` variables that select them in ``env``),
    both dropped afterwards."""
    import uuid

    import redis
    from sqlalchemy import create_engine, text

    schema = f"s_{uuid.uuid4().hex[:10]}"
    admin = create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    database_url = f"{postgres_url}?options=-csearch_path%3D{schema}"
    env = {
        "MFBO_DATABASE_URL": database_url,
        "MFBO_BROKER_URL": redis_url,
        "MFBO_BROKER_KEY_PREFIX": f"{schema}:",
    }
    try:
        yield {
            "database_url": database_url,
            "broker_url": redis_url,
            "prefix": f"{schema}:",
            "env": env,
        }
    finally:
        with admin.connect() as connection:
            connection.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()
        broker = redis.Redis.from_url(redis_url)
        for key in broker.scan_iter(match=f"{schema}:*"):
            broker.delete(key)
        broker.close()


@pytest.fixture
def sqlite_url(tmp_path) -> str:
    return f"sqlite:///{tmp_path / 'mfbo.sqlite3'}"


def pytest_collection_modifyitems(config, items):
    try:
        import torch

        has_cuda = torch.cuda.is_available()
    except ImportError:  # pragma: no cover - torch is a hard dependency
        has_cuda = False
    if has_cuda:
        return
    skip_gpu = pytest.mark.skip(reason="needs a CUDA device")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip_gpu)
