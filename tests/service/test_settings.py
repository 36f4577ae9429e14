"""Settings: defaults, environment names, and refusal of nonsense values."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from service.settings import Settings, get_settings

pytestmark = pytest.mark.unit


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch):
    for name in ("DATABASE_URL", "BROKER_URL", "MFBO_DATABASE_URL", "MFBO_BROKER_URL"):
        monkeypatch.delenv(name, raising=False)
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def test_embedded_defaults():
    settings = Settings()
    assert settings.database_url == "sqlite:///var/mfbo.sqlite3"
    assert settings.broker_url == "sqla+sqlite:///var/broker.sqlite3"
    assert settings.is_sqlite
    assert "{ranks}" in settings.les_command


def test_plain_and_prefixed_names(monkeypatch):
    monkeypatch.setenv("DATABASE_URL", "postgresql://u@db:5432/mfbo")
    monkeypatch.setenv("MFBO_BROKER_URL", "redis://redis:6379/0")
    monkeypatch.setenv("MFBO_LEASE_S", "300")
    settings = get_settings()
    assert settings.database_url == "postgresql+psycopg://u@db:5432/mfbo"  # psycopg 3 driver
    assert settings.broker_url == "redis://redis:6379/0"
    assert settings.lease_s == 300.0
    assert get_settings() is settings


@pytest.mark.parametrize(
    ("env", "match"),
    [
        ({"MFBO_DATABASE_URL": "mysql://x/y"}, "not a supported database URL"),
        ({"BROKER_URL": "localhost:6379"}, "not a supported broker URL"),
        ({"MFBO_LEASE_S": "-1"}, "greater than 0"),
        ({"MFBO_MAX_ATTEMPTS": "0"}, "greater than or equal to 1"),
        ({"MFBO_HEARTBEAT_S": "500"}, "must be shorter than the leases"),
        ({"MFBO_LES_COMMAND": "mpirun {python} -m les_solver run {case}"}, "missing placeholders"),
        ({"MFBO_LES_COMMAND": "srun {case} {yaw} {out} {nodes}"}, "unknown placeholders"),
    ],
)
def test_nonsense_is_refused_with_the_setting_named(monkeypatch, env, match):
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    with pytest.raises(ValidationError, match=match):
        Settings()
