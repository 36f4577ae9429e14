"""A real API server (``mfbo serve`` in a subprocess) on a SQLite file, with no workers.

Without workers nothing gets evaluated unless a test claims it through the REST ask/tell
endpoints, so every state an evaluation goes through is the test's doing.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from sqlalchemy import Engine, create_engine

from service.cli import Cluster, free_port
from service.client import MfboClient

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """``{"url": ..., "database_url": ...}`` of a fresh server (module scope)."""
    state = tmp_path_factory.mktemp("api")
    database_url = f"sqlite:///{state / 'mfbo.sqlite3'}"
    env = {
        "MFBO_DATABASE_URL": database_url,
        "MFBO_BROKER_URL": f"sqla+sqlite:///{state / 'broker.sqlite3'}",
        "MFBO_BEAT_SCHEDULE_PATH": str(state / "celerybeat-schedule"),
    }
    cluster = Cluster("127.0.0.1", free_port("127.0.0.1"), env=env, log_dir=state, queues=())
    with cluster:
        yield {"url": cluster.url, "database_url": database_url}


@pytest.fixture
def client(server: dict[str, str]) -> Iterator[MfboClient]:
    with MfboClient(server["url"], timeout=60) as c:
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
