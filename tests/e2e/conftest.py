"""A real stack for end-to-end tests: the API and Celery workers as subprocesses.

The stack runs on PostgreSQL (a schema of its own) and Redis (a database of its own), so it
never sees other tests' rows or messages. Study specs are the shipped two-turbine case with
tiny budgets, so that each study takes seconds.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import redis
import yaml
from sqlalchemy import create_engine, text

from service.cli import Cluster, free_port
from service.client import MfboClient

ROOT = Path(__file__).resolve().parents[2]


def _tiny_spec(seed: int = 3, name: str = "tiny-mf") -> dict[str, Any]:
    """Two turbines, Gauss -> GCH, 4 + 2 initial points, stops on the GCH budget (5)."""
    spec = yaml.safe_load((ROOT / "cases" / "two_turbines_mf.yaml").read_text())
    spec["name"] = name
    spec["seed"] = seed
    spec["fidelities"][0]["initial_points"] = 4
    spec["fidelities"][1]["initial_points"] = 2
    spec["optimizer"]["max_evaluations"] = {"gauss": 9, "gch": 5}
    spec["optimizer"]["mode"] = "sequential"
    return spec


@pytest.fixture
def tiny_spec() -> Any:
    """``tiny_spec(seed=3, name="tiny-mf") -> dict``: a study that finishes in seconds."""
    return _tiny_spec


@pytest.fixture(scope="module")
def pg_redis_stack(
    tmp_path_factory: pytest.TempPathFactory, postgres_url: str, redis_url: str, new_key: Any
) -> Iterator[dict[str, str]]:
    """API + scheduler and FLORIS workers on PostgreSQL + Redis.

    Yields:
        ``{"url": API root, "database_url": ..., "broker_url": ..., "admin_key": ...}``.
    """
    schema = f"e2e_{uuid.uuid4().hex[:10]}"
    admin = create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    sep = "&" if "?" in postgres_url else "?"
    database_url = f"{postgres_url}{sep}options=-csearch_path%3D{schema}"
    # Redis is shared with other tests: every key of this stack carries its own prefix.
    broker_url = redis_url
    key_prefix = f"{schema}:"
    state = tmp_path_factory.mktemp("stack")
    env = {
        "MFBO_DATABASE_URL": database_url,
        "MFBO_BROKER_URL": broker_url,
        "MFBO_BROKER_KEY_PREFIX": key_prefix,
        "MFBO_BEAT_SCHEDULE_PATH": str(state / "celerybeat-schedule"),
        "MFBO_LES_RUN_DIR": str(state / "les_runs"),
        "OMP_NUM_THREADS": "1",
    }
    cluster = Cluster(
        "127.0.0.1",
        free_port("127.0.0.1"),
        env=env,
        log_dir=state / "logs",
        queues=("floris", "scheduler"),
    )
    try:
        cluster.start(timeout_s=120)
        yield {
            "url": cluster.url,
            "database_url": database_url,
            "broker_url": broker_url,
            "admin_key": new_key(database_url, "admin", "ops"),
        }
    finally:
        cluster.stop()
        for log in sorted((state / "logs").glob("*.log")):
            tail = log.read_text()[-3000:]
            if "Traceback" in tail:
                print(f"--- {log.name} (tail) ---\n{tail}")
        with admin.connect() as connection:
            connection.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()
        broker = redis.Redis.from_url(broker_url)
        for key in broker.scan_iter(match=f"{key_prefix}*"):
            broker.delete(key)
        broker.close()


@pytest.fixture
def client(pg_redis_stack: dict[str, str]) -> Iterator[MfboClient]:
    """A client of the stack."""
    with MfboClient(pg_redis_stack["url"], timeout=60, api_key=pg_redis_stack["admin_key"]) as c:
        yield c
