"""The scheduler on real databases with real FLORIS, driven in-process (no broker)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from service import evaluations as ev
from service import scheduler
from service.db import get_sessionmaker, upgrade_database
from service.evaluators import get_evaluator
from service.models import Evaluation, EvaluationStatus, Study, StudyStatus, SurrogateSnapshot
from service.settings import get_settings
from service.spec import load_spec, parsed_spec

pytestmark = pytest.mark.integration

CASE = Path(__file__).resolve().parents[2] / "cases" / "two_turbines_mf.yaml"


def tiny_spec(**optimizer):
    data = load_spec(CASE).model_dump()
    data["optimizer"]["max_evaluations"] = {"gauss": 8, "gch": 5}
    data["optimizer"].update(optimizer)
    return load_spec(data)


def evaluate_queued(sessions, study_id: int) -> int:
    """Act as a FLORIS worker: one batched call per fidelity for every claimable row."""
    done = 0
    with sessions.begin() as session:
        spec = parsed_spec(session.get(Study, study_id).spec)
    for fidelity in spec.fidelities:
        with sessions.begin() as session:
            rows, _ = ev.claim_batch(session, study_id, fidelity.name, "test-worker")
            ids, yaws = [r.id for r in rows], np.array([r.yaw for r in rows])
        if not ids:
            continue
        results = get_evaluator("floris").evaluate(spec, fidelity, yaws)
        with sessions.begin() as session:
            for eid, result in zip(ids, results, strict=True):
                ev.record_result(session, eid, "test-worker", result.turbine_powers)
        done += len(ids)
    return done


def test_async_mode_fills_free_slots_with_pending_points(pg_schema_url):
    # one backend only: each proposal fits the surrogate (seconds on a busy machine)
    upgrade_database(pg_schema_url)
    sessions = get_sessionmaker(pg_schema_url)
    spec = tiny_spec(mode="async")
    data = spec.model_dump()
    data["fidelities"][0]["max_in_flight"] = 2  # gauss: two at once; gch: one
    spec = load_spec(data)
    with sessions.begin() as session:
        study = scheduler.create_study(session, spec)
        scheduler.start_study(session, study)
        study_id = study.id
    with sessions.begin() as session:  # nothing before the initial design is in
        assert scheduler.advance(session, study_id) == []
    evaluate_queued(sessions, study_id)
    with sessions.begin() as session:
        first = scheduler.advance(session, study_id)
        assert 1 <= len(first) <= 3
    with sessions.begin() as session:  # every proposal is pending: no slot is free twice
        rows = [session.get(Evaluation, i) for i in first]
        in_flight = {f.name: sum(r.fidelity == f.name for r in rows) for f in spec.fidelities}
        assert in_flight["gauss"] <= 2 and in_flight["gch"] <= 1
        again = scheduler.advance(session, study_id)
        assert len(first) + len(again) <= 3
        xs = [tuple(r.x) for r in rows] + [tuple(session.get(Evaluation, i).x) for i in again]
        assert len(set(xs)) == len(xs)  # pending points are not proposed again
        snapshots = session.scalars(
            select(SurrogateSnapshot).where(SurrogateSnapshot.study_id == study_id)
        ).all()
        assert snapshots[0].iteration == 1 and snapshots[0].counts == {"gauss": 6, "gch": 4}
        assert snapshots[0].state["model"] is not None  # the engine's warm-start state


def test_one_proposal_per_event_under_concurrent_advance(sessions):
    with sessions.begin() as session:
        study = scheduler.create_study(session, tiny_spec())
        scheduler.start_study(session, study)
        study_id = study.id
    evaluate_queued(sessions, study_id)
    barrier = threading.Barrier(3)
    proposed: list[list[int]] = []
    errors: list[BaseException] = []

    def step() -> None:
        try:
            barrier.wait(timeout=10)
            with sessions.begin() as session:
                proposed.append(scheduler.advance(session, study_id))
        except BaseException as exc:  # losing the race to the study's version, nothing else
            errors.append(exc)

    threads = [threading.Thread(target=step) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert all(isinstance(e, scheduler.StepOutdated) for e in errors), errors
    assert sorted(len(p) for p in proposed)[-1] == 1
    assert sum(len(p) for p in proposed) == 1
    with sessions.begin() as session:
        pending = session.scalars(
            select(Evaluation).where(
                Evaluation.study_id == study_id, Evaluation.status == EvaluationStatus.QUEUED
            )
        ).all()
        assert len(pending) == 1


def test_pause_resume_loses_nothing_and_cancel_stops(sessions):
    with sessions.begin() as session:
        study = scheduler.create_study(session, tiny_spec())
        initial = scheduler.start_study(session, study)
        study_id = study.id
    with sessions.begin() as session:
        scheduler.pause_study(session, study_id)
    assert evaluate_queued(sessions, study_id) == 0  # paused: nothing is handed out
    with sessions.begin() as session:
        assert scheduler.advance(session, study_id) == []
        with pytest.raises(scheduler.StudyStateError, match="only a running study pauses"):
            scheduler.pause_study(session, study_id)
    with sessions.begin() as session:
        assert scheduler.resume_study(session, study_id) == initial  # all re-sent
        claimed = ev.claim(session, initial[0], "w", lease_s=60)
    with sessions.begin() as session:
        scheduler.cancel_study(session, study_id)
    with sessions.begin() as session:  # what was running may still report, and is kept
        ev.record_result(session, claimed.id, "w", [1.0e6, 1.0e6])
    with sessions.begin() as session:
        statuses = [session.get(Evaluation, i).status for i in initial]
        assert statuses == [EvaluationStatus.SUCCEEDED] + [EvaluationStatus.FAILED] * (
            len(initial) - 1
        )
        assert session.get(Evaluation, initial[1]).error == "study cancelled"
        assert scheduler.advance(session, study_id) == []
        with pytest.raises(scheduler.StudyStateError):
            scheduler.resume_study(session, study_id)
    with sessions.begin() as session, pytest.raises(scheduler.StudyNotFound):
        scheduler.advance(session, 99_999)


def test_reconcile_resends_old_messages_and_expired_leases(sessions, monkeypatch):
    monkeypatch.setenv("MFBO_REQUEUE_AFTER_S", "2")
    get_settings.cache_clear()
    try:
        with sessions.begin() as session:
            study = scheduler.create_study(session, tiny_spec())
            ids = scheduler.start_study(session, study)
        with sessions.begin() as session:
            assert scheduler.reconcile(session) == []  # messages are fresh
            ev.claim(session, ids[0], "lost-worker", lease_s=0.5)
        time.sleep(2.1)
        with sessions.begin() as session:
            assert scheduler.reconcile(session) == ids  # one expired lease + old messages
        with sessions.begin() as session:
            assert scheduler.reconcile(session) == []  # queued_at was reset
            assert session.get(Evaluation, ids[0]).status == EvaluationStatus.QUEUED
            assert scheduler.stalled_studies(session) == []
    finally:
        get_settings.cache_clear()


def test_a_failed_evaluation_is_left_out_and_a_failed_baseline_fails_the_study(sessions):
    with sessions.begin() as session:
        study = scheduler.create_study(session, tiny_spec())
        ids = scheduler.start_study(session, study)
        study_id = study.id
        sources = [str(session.get(Evaluation, i).source) for i in ids]
    first, baseline = ids[0], ids[sources.index("baseline")]
    with sessions.begin() as session:
        ev.claim(session, first, "w", lease_s=60)
        ev.record_failure(session, first, "w", "FLORIS exploded", retry=False)
    with sessions.begin() as session:
        scheduler.advance(session, study_id)
        assert session.get(Study, study_id).status == StudyStatus.RUNNING  # goes on
    with sessions.begin() as session:
        ev.claim(session, baseline, "w", lease_s=60)
        ev.record_failure(session, baseline, "w", "LES diverged", retry=False)
    with sessions.begin() as session:
        scheduler.advance(session, study_id)
        study = session.get(Study, study_id)
        assert study.status == StudyStatus.FAILED
        assert "LES diverged" in study.error and "zero-yaw baseline" in study.error


def test_two_steps_planned_on_one_state_are_written_once(sessions):
    """Two steps planned from the same state (two events, two scheduler processes): the
    first written wins, the second is refused and writes nothing, and planned again it waits
    for the first one's evaluation (sequential): one event, one proposal."""
    read_only = get_sessionmaker(str(sessions.kw["bind"].url), read_only=True)
    study_id = _external_study_at_its_budget(sessions, budget=6)
    with read_only() as session:
        first = scheduler.plan_step(session, study_id)
        second = scheduler.plan_step(session, study_id)
    assert len(first.rows) == len(second.rows) == 1
    with sessions.begin() as session:
        (new_id,) = scheduler.apply_step(session, first)
    with sessions.begin() as session, pytest.raises(scheduler.StepOutdated):
        scheduler.apply_step(session, second)
    with sessions.begin() as session:
        count = session.scalar(
            select(func.count()).select_from(Evaluation).where(Evaluation.study_id == study_id)
        )
        assert count == 5, "the refused step wrote nothing"
    with read_only() as session:
        assert scheduler.plan_step(session, study_id).empty


def _external_study_at_its_budget(sessions, budget: int = 4) -> int:
    """A study of one external fidelity whose 4 design evaluations (3 + the baseline) have
    their results: at its budget with the default ``budget``, one step short of it with 5."""
    spec = tiny_spec().model_dump()
    spec["fidelities"] = [{"name": "ext", "evaluator": "external", "initial_points": 3}]
    spec["optimizer"] = {"max_evaluations": {"ext": budget}, "mode": "sequential"}
    with sessions.begin() as session:
        study = scheduler.create_study(session, load_spec(spec))
        ids = scheduler.start_study(session, study)
        study_id = study.id
    for evaluation_id in ids:
        with sessions.begin() as session:
            ev.claim(session, evaluation_id, "w", lease_s=60)
            ev.record_result(session, evaluation_id, "w", [1e6, 1e6])
    return study_id


def test_a_completion_is_one_conditional_update_refused_after_any_change(sessions):
    """A completing step is applied by the study's version alone: applied when nothing
    changed, refused when the study changed after it was planned (here: paused and resumed,
    so that it is running again, with a new version)."""
    url = str(sessions.kw["bind"].url)
    read_only = get_sessionmaker(url, read_only=True)
    study_id = _external_study_at_its_budget(sessions)
    with read_only() as session:
        step = scheduler.plan_step(session, study_id)
    assert step.status == StudyStatus.COMPLETED and not step.rows
    with sessions.begin() as session:  # events between planning and applying
        scheduler.pause_study(session, study_id)
    with sessions.begin() as session, pytest.raises(scheduler.StepOutdated):
        scheduler.apply_step(session, step)  # paused
    with sessions.begin() as session:
        scheduler.resume_study(session, study_id)
    with sessions.begin() as session, pytest.raises(scheduler.StepOutdated):
        scheduler.apply_step(session, step)  # running again, but not the planned version
    with read_only() as session:
        step = scheduler.plan_step(session, study_id)
    with sessions.begin() as session:
        before = session.get(Study, study_id).version
        assert scheduler.apply_step(session, step) == []
        study = session.get(Study, study_id)  # the session's copy is refreshed too
        assert study.status == StudyStatus.COMPLETED and study.version == before + 1
        assert study.stop_reason == step.stop_reason and study.best_yaw == step.best["best_yaw"]
    with sessions.begin() as session, pytest.raises(scheduler.StepOutdated):
        scheduler.apply_step(session, step)  # applied once only


def test_a_step_is_written_by_the_study_version_alone(sessions):
    """A step is one version-guarded UPDATE, then its evaluation and snapshot: refused when
    the study changed since (a pause and a resume), applied once only."""
    read_only = get_sessionmaker(str(sessions.kw["bind"].url), read_only=True)
    study_id = _external_study_at_its_budget(sessions, budget=5)
    with read_only() as session:
        step = scheduler.plan_step(session, study_id)
    assert len(step.rows) == 1 and step.targets == [("ext", "external")]
    with sessions.begin() as session:
        scheduler.pause_study(session, study_id)
    with sessions.begin() as session:
        scheduler.resume_study(session, study_id)
    with sessions.begin() as session, pytest.raises(scheduler.StepOutdated):
        scheduler.apply_step(session, step)  # running again, at another version
    with sessions.begin() as session:
        assert (
            session.scalar(
                select(func.count()).select_from(Evaluation).where(Evaluation.study_id == study_id)
            )
            == 4
        ), "a refused step wrote nothing"
    with read_only() as session:
        step = scheduler.plan_step(session, study_id)
    with sessions.begin() as session:
        before = session.get(Study, study_id).version
        (new_id,) = scheduler.apply_step(session, step)
    with sessions.begin() as session, pytest.raises(scheduler.StepOutdated):
        scheduler.apply_step(session, step)  # applied once only
    with sessions.begin() as session:
        study = session.get(Study, study_id)
        row = session.get(Evaluation, new_id)
        snapshots = session.scalars(
            select(SurrogateSnapshot).where(SurrogateSnapshot.study_id == study_id)
        ).all()
        assert study.version == before + 1 and study.best_yaw == step.best["best_yaw"]
        assert row.status == EvaluationStatus.QUEUED and row.queued_at is not None
        assert (row.fidelity, row.evaluator, row.source) == ("ext", "external", "acquisition")
        assert row.x == pytest.approx(step.rows[0]["x"])
        assert [s.iteration for s in snapshots] == [1] and snapshots[0].state
        # Nothing is pending but the new row: the next plan waits (sequential).
        again = scheduler.plan_step(session, study_id)
        assert again.empty
