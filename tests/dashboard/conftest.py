"""Fixtures of the dashboard tests: an in-process app on a migrated SQLite file, a study
driven step by step through the real scheduler and FLORIS evaluator (no workers), and for
the browser tests a real stack (``mfbo up``'s server and workers) with headless Chromium."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from fastapi.testclient import TestClient
from sqlalchemy import select

from service import scheduler
from service.app import create_app
from service.auth import create_key
from service.db import dispose_engines, session_scope, upgrade_database
from service.evaluations import claim, record_result
from service.evaluators import get_evaluator
from service.models import Evaluation, EvaluationStatus, Study
from service.settings import Settings
from service.spec import load_spec, parsed_spec

ROOT = Path(__file__).resolve().parents[2]


def case(name: str, **optimizer: Any) -> dict[str, Any]:
    """A shipped case as a mapping, with optimizer settings overridden."""
    spec = yaml.safe_load((ROOT / "cases" / name).read_text())
    spec["optimizer"] = {**spec.get("optimizer", {}), **optimizer}
    return spec


class Driver:
    """Runs a study in this process, one scheduler step at a time: every queued evaluation
    is claimed, evaluated by the FLORIS evaluator in one batch per fidelity and recorded,
    then the study is advanced (what the workers do, without the broker)."""

    def __init__(self, url: str, study_id: int) -> None:
        self.url = url
        self.study_id = study_id

    def run_queued(self) -> int:
        with session_scope(self.url) as session:
            study = session.get(Study, self.study_id)
            spec = parsed_spec(study.spec)
            rows = list(
                session.scalars(
                    select(Evaluation).where(
                        Evaluation.study_id == self.study_id,
                        Evaluation.status == EvaluationStatus.QUEUED,
                    )
                )
            )
            for fidelity in spec.fidelities:
                mine = [r for r in rows if r.fidelity == fidelity.name]
                if not mine:
                    continue
                for r in mine:
                    claim(session, r.id, "test-worker")
                results = get_evaluator("floris").evaluate(
                    spec, fidelity, np.array([r.yaw for r in mine])
                )
                for r, res in zip(mine, results, strict=True):
                    record_result(
                        session, r.id, "test-worker", res.turbine_powers, res.wall_time, 1.0
                    )
        return len(rows)

    def step(self) -> list[int]:
        self.run_queued()
        with session_scope(self.url) as session:
            return scheduler.advance(session, self.study_id)

    def until(self, evaluations: int) -> None:
        """Steps until the study has at least this many evaluations (or stopped)."""
        while True:
            with session_scope(self.url) as session:
                n = len(session.get(Study, self.study_id).evaluations)
            if n >= evaluations or not self.step():
                return


@pytest.fixture
def app_env(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """``{"url", "client", "app", "les_run_dir"}``: a TestClient with an admin key on an app
    over a migrated SQLite file."""
    url = f"sqlite:///{tmp_path / 'mfbo.sqlite3'}"
    upgrade_database(url)
    settings = Settings(
        database_url=url,
        broker_url=f"sqla+sqlite:///{tmp_path / 'b.db'}",
        les_run_dir=tmp_path / "les_runs",
    )
    app = create_app(settings)
    admin = make_key(url, "admin", "ops")
    with TestClient(app, headers={"Authorization": f"Bearer {admin}"}) as client:
        yield {"url": url, "client": client, "app": app, "les_run_dir": settings.les_run_dir}
    dispose_engines()


def make_key(url: str, scope: str, owner: str) -> str:
    """A new API key, made straight in the database."""
    with session_scope(url) as session:
        return create_key(session, scope=scope, owner=owner)[1]


def new_study(url: str, spec: dict[str, Any], owner: str | None = None) -> Driver:
    """Create and start a study from a spec mapping (its initial design queued)."""
    with session_scope(url) as session:
        study = scheduler.create_study(session, load_spec(spec), owner=owner)
        scheduler.start_study(session, study)
        study_id = study.id
    return Driver(url, study_id)


def chromium_or_skip() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip(
            "headless Chromium is not installed: apt-get install -y chromium "
            "(the browser tests drive Debian's chromium through Playwright)"
        )
    return path
