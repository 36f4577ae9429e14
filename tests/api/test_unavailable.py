"""The database unreachable for a few seconds: 503 with Retry-After, then recovery.

The server reaches PostgreSQL through a TCP relay of the test's own, which is cut (every
connection closed, new ones refused) and restored, as a database restart or a network cut
would do. While it is cut, requests answer 503 (not 500) and change nothing; the client
retries by itself and gets its answer once the database is back.
"""

from __future__ import annotations

import socket
import threading
import time
import uuid
from collections.abc import Iterator

import httpx
import pytest
from sqlalchemy import create_engine, text

from service.client import MfboClient
from service.supervisor import Cluster, free_port

pytestmark = pytest.mark.integration


class Relay:
    """Forwards 127.0.0.1:port to PostgreSQL's 5432 until cut; restore() listens again."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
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
def server_behind_relay(tmp_path, postgres_url, redis_url, new_key) -> Iterator[dict]:
    schema = f"u_{uuid.uuid4().hex[:10]}"
    admin = create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    relay = Relay(("127.0.0.1", 5432))
    direct = f"{postgres_url}?options=-csearch_path%3D{schema}"
    relayed = direct.replace("127.0.0.1:5432", f"127.0.0.1:{relay.port}")
    env = {
        "MFBO_DATABASE_URL": relayed,
        "MFBO_BROKER_URL": redis_url,
        "MFBO_BROKER_KEY_PREFIX": f"{schema}:",
    }
    cluster = Cluster("127.0.0.1", free_port("127.0.0.1"), env=env, log_dir=tmp_path, queues=())
    try:
        with cluster:
            yield {"url": cluster.url, "relay": relay, "key": new_key(direct, "admin", "ops")}
    finally:
        relay.cut()
        with admin.connect() as connection:
            connection.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


def test_503_while_the_database_is_away_then_recovery(server_behind_relay) -> None:
    url, relay, key = (server_behind_relay[k] for k in ("url", "relay", "key"))
    headers = {"Authorization": f"Bearer {key}"}
    assert httpx.get(f"{url}/api/v1/studies", headers=headers, timeout=30).status_code == 200
    relay.cut()
    for path in ("/api/v1/studies", "/api/v1/healthz"):
        response = httpx.get(url + path, headers=headers, timeout=30)
        assert response.status_code == 503, (path, response.text)
    assert response.json()["status"] == "unavailable"  # healthz
    refused = httpx.get(f"{url}/api/v1/studies", headers=headers, timeout=30)
    assert refused.json()["error"] == "unavailable" and refused.headers["retry-after"] == "2"
    # The client retries on 503: the database comes back 3 s later and it gets its answer.
    threading.Timer(3.0, relay.restore).start()
    started = time.monotonic()
    with MfboClient(url, api_key=key, timeout=30, retries=6) as client:
        assert client.list() == []
    assert time.monotonic() - started >= 2.5
