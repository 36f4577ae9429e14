"""The embedded default: a real worker on SQLite + kombu's SQLAlchemy broker on SQLite.

One worker (FLORIS, LES and scheduler queues, with beat) runs two studies at once:
a FLORIS study whose first messages are lost (purged) and recovered by the reconcile pass, and
a Gauss -> LES study whose LES runs go through the real launcher (``mpirun`` and the command
template) with a stand-in solver, harvested by the periodic pass.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import select

from service import scheduler
from service.dispatch import send_evaluations
from service.models import Evaluation, EvaluationStatus, StudyStatus
from service.settings import get_settings

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.mpi]


def les_spec(kit):
    data = kit.tiny_spec().model_dump()
    data["name"] = "two-turbines-gauss-les"
    data["fidelities"][1] = {
        "name": "les",
        "evaluator": "les",
        "case": "stand_in_case",  # of the stand-in registry (MFBO_LES_CASE_DIR)
        "initial_points": 3,
        "cost": 10.0,
        "options": {"ranks": 1},
    }
    data["optimizer"]["max_evaluations"] = {"gauss": 8, "les": 5}
    return type(kit.tiny_spec()).model_validate(data)


def _rows(sessions, study_id):
    with sessions() as session:
        return session.scalars(
            select(Evaluation).where(Evaluation.study_id == study_id).order_by(Evaluation.id)
        ).all()


@pytest.fixture
def stand_in_registry(kit, monkeypatch):
    """The stand-in's case files as the LES case registry of this process, as the workers
    have it (``start_worker``), for the test's own spec validation."""
    monkeypatch.setenv("MFBO_LES_CASE_DIR", str(kit.stand_in_dir))
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()  # before monkeypatch restores the environment


def test_two_studies_lost_messages_and_les_launcher(
    kit, tmp_path, start_worker, local_run, stand_in_registry
):
    database = f"sqlite:///{tmp_path / 'mfbo.sqlite3'}"
    broker = f"sqla+sqlite:///{tmp_path / 'broker.sqlite3'}"
    sessions = kit.migrated(database)
    app = kit.app(broker)
    with sessions.begin() as session:
        floris_study = scheduler.create_study(session, kit.tiny_spec())
        lost = scheduler.start_study(session, floris_study)
        les_study = scheduler.create_study(session, les_spec(kit))
        les_ids = scheduler.start_study(session, les_study)
        floris_id, les_id = floris_study.id, les_study.id
    send_evaluations(lost, url=database, app=app)
    assert kit.purge(app) >= 1  # the FLORIS study's messages are lost before any worker runs
    send_evaluations(les_ids, url=database, app=app)

    worker = start_worker(
        database,
        broker,
        "floris,les,scheduler",
        beat=True,
        reconcile_interval_s="1",
        requeue_after_s="3",
        harvest_interval_s="0.5",
    )
    studies = kit.wait(sessions, [floris_id, les_id], [worker], timeout=300)
    assert studies[floris_id].status == StudyStatus.COMPLETED, studies[floris_id].error
    assert studies[les_id].status == StudyStatus.COMPLETED, (studies[les_id].error, worker.tail())

    # the recovered study followed exactly the in-process trajectory
    kit.assert_same_trajectory(_rows(sessions, floris_id), local_run["history"])
    assert studies[floris_id].best_efficiency == pytest.approx(local_run["best_efficiency"])
    assert "re-sent evaluations" in worker.tail(200_000)

    # every LES evaluation ran through the launcher, in its own run folder, and was harvested
    les_rows = [r for r in _rows(sessions, les_id) if r.evaluator == "les"]
    assert len(les_rows) >= 4  # 3 initial + baseline (+ acquisitions)
    for row in les_rows:
        assert row.status == EvaluationStatus.SUCCEEDED
        run_dir = Path(row.handle["run_dir"])
        assert row.handle["command"].startswith("mpirun -n 1 ")
        assert (run_dir / "result.json").is_file() and (run_dir / "exit_code").read_text() == "0\n"
        assert row.extra["run_dir"] == str(run_dir) and row.farm_power > 0
    # max_in_flight = 1: the runs never overlapped (launch time -> result written)
    spans = sorted(
        (row.handle["started"], (Path(row.handle["run_dir"]) / "result.json").stat().st_mtime)
        for row in les_rows
    )
    assert all(
        end <= next_start for (_, end), (next_start, _) in zip(spans, spans[1:], strict=False)
    )
    assert studies[les_id].baseline_power == pytest.approx(
        next(r.farm_power for r in les_rows if str(r.source) == "baseline")
    )
