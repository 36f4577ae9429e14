"""The database unreachable for a few seconds: 503 with Retry-After, then recovery.

The server reaches PostgreSQL through a TCP relay of the test's own (``tcp_relay``), which is
cut (every connection closed, new ones refused) and restored, as a database restart or a network cut
would do. While it is cut, requests answer 503 (not 500) and change nothing; the client
retries by itself and gets its answer once the database is back.
"""

from __future__ import annotations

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


@pytest.fixture
def server_behind_relay(tmp_path, postgres_url, redis_url, new_key, tcp_relay) -> Iterator[dict]:
    schema = f"u_{uuid.uuid4().hex[:10]}"
    admin = create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    relay = tcp_relay(("127.0.0.1", 5432))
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
