"""Shared fixtures: real PostgreSQL and Redis on 127.0.0.1 (started by .ci/run), SQLite files."""

from __future__ import annotations

import os

import pytest

POSTGRES_URL = os.environ.get(
    "MFBO_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
REDIS_URL = os.environ.get("MFBO_TEST_REDIS_URL", "redis://127.0.0.1:6379/0")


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
