"""Fixtures of the service's data-layer tests: a migrated database on SQLite or PostgreSQL.

PostgreSQL tests each get a fresh schema (selected through the URL's ``search_path``), so
parallel runs never collide; the schema is dropped afterwards.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from typing import Any

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.orm import Session, sessionmaker

from service.db import dispose_engines, get_sessionmaker, upgrade_database
from service.models import Evaluation, EvaluationSource, EvaluationStatus, Study, StudyStatus


@pytest.fixture
def pg_schema_url(postgres_url: str) -> Iterator[str]:
    """URL of an empty PostgreSQL schema of its own (dropped after the test)."""
    schema = f"t_{uuid.uuid4().hex[:12]}"
    admin = create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as connection:
            connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    except Exception as exc:  # pragma: no cover - PostgreSQL must be running for the suite
        admin.dispose()
        pytest.fail(f"PostgreSQL at {postgres_url} is not reachable: {exc}")
    sep = "&" if "?" in postgres_url else "?"
    try:
        yield f"{postgres_url}{sep}options=-csearch_path%3D{schema}"
    finally:
        dispose_engines()
        with admin.connect() as connection:
            connection.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Any) -> Iterator[str]:
    """An empty database of either backend."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'mfbo.sqlite3'}"
        dispose_engines()
    else:
        yield request.getfixturevalue("pg_schema_url")


@pytest.fixture
def sessions(db_url: str) -> sessionmaker[Session]:
    """A session factory on a database migrated to head."""
    upgrade_database(db_url)
    return get_sessionmaker(db_url)


def _add_study(session: Session, **values: Any) -> Study:
    """A running study row with a minimal spec (enough for the evaluation path)."""
    study = Study(
        name=values.pop("name", "test"),
        spec=values.pop("spec", {"name": "test"}),
        status=values.pop("status", StudyStatus.RUNNING),
        **values,
    )
    session.add(study)
    session.flush()
    return study


def _add_evaluation(
    session: Session, study: Study, fidelity: str = "gch", **values: Any
) -> Evaluation:
    """A queued evaluation of ``study`` with two turbines."""
    row = Evaluation(
        study_id=study.id,
        fidelity=fidelity,
        fidelity_index=values.pop("fidelity_index", 0),
        evaluator=values.pop("evaluator", "floris"),
        x=values.pop("x", [10.0]),
        yaw=values.pop("yaw", [10.0, 0.0]),
        source=values.pop("source", EvaluationSource.INITIAL),
        status=values.pop("status", EvaluationStatus.QUEUED),
        **values,
    )
    session.add(row)
    session.flush()
    return row


@pytest.fixture
def add_study() -> Any:
    """``add_study(session, **columns) -> Study``: a running study with a minimal spec."""
    return _add_study


@pytest.fixture
def add_evaluation() -> Any:
    """``add_evaluation(session, study, fidelity="gch", **columns)``: a queued evaluation."""
    return _add_evaluation
