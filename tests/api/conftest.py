"""A real API server (``mfbo serve`` in a subprocess), with no workers, on each backend: a
SQLite file with the embedded broker, and a PostgreSQL schema of its own with Redis.

Without workers nothing gets evaluated unless a test claims it through the REST ask/tell
endpoints, so every state an evaluation goes through is the test's doing.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import redis
import yaml
from sqlalchemy import Engine, create_engine, text

from service.cli import Cluster, free_port
from service.client import MfboClient

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def server(
    request: pytest.FixtureRequest,
    tmp_path_factory: pytest.TempPathFactory,
    postgres_url: str,
    redis_url: str,
    new_key: Any,
) -> Iterator[dict[str, str]]:
    """``{"url", "database_url", "admin_key", "alice_key", "bob_key", "worker_key"}`` of a
    fresh server (module scope), per backend; ``alice`` and ``bob`` are user keys of two
    users, ``worker`` a worker key of alice's."""
    state = tmp_path_factory.mktemp("api")
    schema = None
    env = {
        "MFBO_BEAT_SCHEDULE_PATH": str(state / "celerybeat-schedule"),
        "MFBO_LOCAL_KEY_PATH": str(state / "api-key"),
    }
    if request.param == "sqlite":
        database_url = f"sqlite:///{state / 'mfbo.sqlite3'}"
        env["MFBO_BROKER_URL"] = f"sqla+sqlite:///{state / 'broker.sqlite3'}"
    else:
        schema = f"api_{uuid.uuid4().hex[:12]}"
        admin = create_engine(postgres_url, isolation_level="AUTOCOMMIT")
        with admin.connect() as connection:
            connection.execute(text(f'CREATE SCHEMA "{schema}"'))
        sep = "&" if "?" in postgres_url else "?"
        database_url = f"{postgres_url}{sep}options=-csearch_path%3D{schema}"
        env["MFBO_BROKER_URL"] = redis_url
        env["MFBO_BROKER_KEY_PREFIX"] = f"{schema}:"
    env["MFBO_DATABASE_URL"] = database_url
    cluster = Cluster("127.0.0.1", free_port("127.0.0.1"), env=env, log_dir=state, queues=())
    try:
        with cluster:
            yield {
                "url": cluster.url,
                "database_url": database_url,
                "admin_key": new_key(database_url, "admin", "ops"),
                "alice_key": new_key(database_url, "user", "alice"),
                "bob_key": new_key(database_url, "user", "bob"),
                "worker_key": new_key(database_url, "worker", "alice"),
            }
    finally:
        if schema is not None:
            with admin.connect() as connection:
                connection.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
            admin.dispose()
            broker = redis.Redis.from_url(redis_url)
            for key in broker.scan_iter(match=f"{schema}:*"):
                broker.delete(key)
            broker.close()


@pytest.fixture
def client(server: dict[str, str]) -> Iterator[MfboClient]:
    """A client with the admin key (every endpoint; the scope tests use the others)."""
    with MfboClient(server["url"], timeout=60, api_key=server["admin_key"]) as c:
        yield c


@pytest.fixture(scope="module")
def db(server: dict[str, str]) -> Iterator[Engine]:
    """A direct connection to the server's database, to check what is (not) stored."""
    engine = create_engine(server["database_url"])
    yield engine
    engine.dispose()


@pytest.fixture
def spec() -> dict[str, Any]:
    """The shipped two-turbine Gauss -> GCH spec as a mapping."""
    return yaml.safe_load((ROOT / "cases" / "two_turbines_mf.yaml").read_text())
