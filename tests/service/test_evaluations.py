"""The idempotent evaluation path on real SQLite and PostgreSQL databases."""

from __future__ import annotations

import math
import threading
import time
from datetime import timedelta

import pytest
from sqlalchemy import update

from service import evaluations as ev
from service.db import get_sessionmaker
from service.models import Evaluation, EvaluationStatus, Study, StudyStatus, utcnow

pytestmark = pytest.mark.integration


def _queued(sessions, add_study, add_evaluation, n: int = 1, **study_values) -> list[int]:
    with sessions.begin() as session:
        study = add_study(session, **study_values)
        return [add_evaluation(session, study).id for _ in range(n)]


def test_claim_is_exclusive_and_counts_attempts(sessions, add_study, add_evaluation):
    (eid,) = _queued(sessions, add_study, add_evaluation)
    with sessions.begin() as session:
        row = ev.claim(session, eid, "w1", lease_s=60)
        assert row is not None
        assert (row.status, row.worker, row.attempts) == (EvaluationStatus.RUNNING, "w1", 1)
        assert row.lease_expires_at > row.heartbeat_at
    with sessions.begin() as session:
        assert ev.claim(session, eid, "w2", lease_s=60) is None
        assert ev.claim(session, 10_000, "w2", lease_s=60) is None


def test_concurrent_claims_have_exactly_one_winner(sessions, add_study, add_evaluation):
    (eid,) = _queued(sessions, add_study, add_evaluation)
    n = 6
    barrier = threading.Barrier(n)
    winners: list[str] = []
    errors: list[BaseException] = []

    def race(name: str) -> None:
        try:
            barrier.wait(timeout=10)
            with sessions.begin() as session:
                if ev.claim(session, eid, name, lease_s=60) is not None:
                    winners.append(name)
        except BaseException as exc:  # surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=race, args=(f"w{i}",)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert not errors, errors
    assert len(winners) == 1
    with sessions.begin() as session:
        row = session.get(Evaluation, eid)
        assert (row.worker, row.attempts) == (winners[0], 1)


def test_expired_lease_is_taken_over_and_old_holder_refused(sessions, add_study, add_evaluation):
    (eid,) = _queued(sessions, add_study, add_evaluation)
    an_hour_ago = utcnow() - timedelta(hours=1)
    with sessions.begin() as session:  # a 30-minute lease taken an hour ago
        assert ev.claim(session, eid, "slow", lease_s=1800, now=an_hour_ago) is not None
    with sessions.begin() as session:  # another minute-long one, 59 minutes ago: still live
        later = an_hour_ago + timedelta(minutes=1)
        assert ev.claim(session, eid, "fast", lease_s=60, now=later) is None
    with sessions.begin() as session:
        row = ev.claim(session, eid, "fast", lease_s=60)
        assert row is not None and row.attempts == 2
    with sessions.begin() as session, pytest.raises(ev.LeaseNotHeld, match="'fast'"):
        ev.record_result(session, eid, "slow", [1.0, 2.0])
    with sessions.begin() as session:
        assert ev.record_result(session, eid, "fast", [1.0, 2.0]).farm_power == 3.0


def test_result_is_recorded_once(sessions, add_study, add_evaluation):
    (eid,) = _queued(sessions, add_study, add_evaluation)
    with sessions.begin() as session:
        ev.claim(session, eid, "w", lease_s=60)
    with sessions.begin() as session:
        row = ev.record_result(session, eid, "w", [2.0e6, 1.5e6], wall_time=0.5, core_seconds=0.5)
        assert row.status == EvaluationStatus.SUCCEEDED and row.farm_power == 3.5e6
    with sessions.begin() as session, pytest.raises(ev.ResultAlreadyRecorded) as info:
        ev.record_result(session, eid, "w", [9.0, 9.0])
    assert info.value.http_status == 409
    with sessions.begin() as session:
        row = session.get(Evaluation, eid)
        assert row.turbine_powers == [2.0e6, 1.5e6] and row.wall_time == 0.5


@pytest.mark.parametrize(
    ("powers", "match"),
    [
        ([math.nan, 1.0], "finite"),
        ([math.inf, 1.0], "finite"),
        ([-5.0e5, 1.0e6], "non-negative"),
        ([1.0], "one per turbine"),
        (["a", 1.0], "list of numbers"),
    ],
)
def test_unusable_results_are_refused_and_nothing_stored(
    sessions, add_study, add_evaluation, powers, match
):
    (eid,) = _queued(sessions, add_study, add_evaluation)
    with sessions.begin() as session:
        ev.claim(session, eid, "w", lease_s=60)
    with sessions.begin() as session, pytest.raises(ev.InvalidResult, match=match) as info:
        ev.record_result(session, eid, "w", powers)
    assert info.value.http_status == 422
    with sessions.begin() as session:
        row = session.get(Evaluation, eid)
        assert row.status == EvaluationStatus.RUNNING and row.turbine_powers is None


def test_result_or_heartbeat_without_claim_is_refused(sessions, add_study, add_evaluation):
    (eid,) = _queued(sessions, add_study, add_evaluation)
    with sessions.begin() as session, pytest.raises(ev.EvaluationNotRunning, match="queued"):
        ev.record_result(session, eid, "w", [1.0, 1.0])
    with sessions.begin() as session, pytest.raises(ev.EvaluationNotRunning):
        ev.heartbeat(session, eid, "w")
    with sessions.begin() as session, pytest.raises(ev.EvaluationNotFound) as info:
        ev.record_result(session, eid + 999, "w", [1.0, 1.0])
    assert info.value.http_status == 404


def test_heartbeat_extends_the_lease(sessions, add_study, add_evaluation):
    (eid,) = _queued(sessions, add_study, add_evaluation)
    with sessions.begin() as session:
        first = ev.claim(session, eid, "w", lease_s=0.2).lease_expires_at
    with sessions.begin() as session:
        row = ev.heartbeat(session, eid, "w", lease_s=60, handle={"pid": 1})
        assert row.lease_expires_at > first and row.handle == {"pid": 1}
    time.sleep(0.3)
    with sessions.begin() as session:
        assert ev.claim(session, eid, "other", lease_s=60) is None


def test_failure_requeues_until_attempts_run_out(sessions, add_study, add_evaluation):
    (eid,) = _queued(sessions, add_study, add_evaluation)
    for attempt in (1, 2):
        with sessions.begin() as session:
            assert ev.claim(session, eid, "w", lease_s=60).attempts == attempt
        with sessions.begin() as session:
            row = ev.record_failure(session, eid, "w", "boom", max_attempts=2)
    assert row.status == EvaluationStatus.FAILED and row.error == "boom"
    with sessions.begin() as session:
        assert ev.claim(session, eid, "w", lease_s=60) is None


def test_failure_after_first_attempt_goes_back_to_the_queue(sessions, add_study, add_evaluation):
    (eid,) = _queued(sessions, add_study, add_evaluation)
    with sessions.begin() as session:
        ev.claim(session, eid, "w", lease_s=60)
    with sessions.begin() as session:
        row = ev.record_failure(session, eid, "w", "transient", max_attempts=3)
        assert (row.status, row.worker) == (EvaluationStatus.QUEUED, None)
    with sessions.begin() as session:
        ev.claim(session, eid, "w", lease_s=60)
    with sessions.begin() as session:
        row = ev.record_failure(session, eid, "w", "bad case", retry=False)
        assert row.status == EvaluationStatus.FAILED


def test_paused_study_keeps_its_queue(sessions, add_study, add_evaluation):
    (eid,) = _queued(sessions, add_study, add_evaluation, status=StudyStatus.PAUSED)
    with sessions.begin() as session:
        assert ev.claim(session, eid, "w", lease_s=60) is None
        assert session.get(Evaluation, eid).status == EvaluationStatus.QUEUED


def test_claim_batch_and_claim_next_take_one_fidelity_in_id_order(
    sessions, add_study, add_evaluation
):
    with sessions.begin() as session:
        study = add_study(session)
        gch = [add_evaluation(session, study, "gch").id for _ in range(3)]
        les = [add_evaluation(session, study, "les").id for _ in range(2)]
        sid = study.id
    with sessions.begin() as session:
        rows, _ = ev.claim_batch(session, sid, "gch", "w", limit=2, lease_s=60)
        assert [r.id for r in rows] == gch[:2]
        rows, _ = ev.claim_batch(session, sid, "gch", "w", lease_s=60)
        assert [r.id for r in rows] == gch[2:]
    with sessions.begin() as session:
        assert ev.claim_batch(session, sid, "gch", "w", lease_s=60) == ([], None)
    with sessions.begin() as session:  # the claim brings the study's spec along
        session.execute(
            update(Evaluation).where(Evaluation.id == gch[0]).values(status="queued", worker=None)
        )
    with sessions.begin() as session:
        rows, spec = ev.claim_batch(session, sid, "gch", "w", lease_s=60)
        assert [r.id for r in rows] == gch[:1] and spec == session.get(Study, sid).spec
    with sessions.begin() as session:
        assert ev.claim_next(session, sid, "les", "x", lease_s=60).id == les[0]
        assert ev.claim_next(session, sid, "les", "x", lease_s=60).id == les[1]
        assert ev.claim_next(session, sid, "les", "x", lease_s=60) is None


@pytest.mark.parametrize("how", ["next", "batch"])
def test_concurrent_claims_hand_out_every_evaluation_exactly_once(
    sessions, add_study, add_evaluation, how
):
    """The single-statement claims (FOR UPDATE SKIP LOCKED on PostgreSQL, BEGIN IMMEDIATE on
    SQLite): racing claimants never share a row, none is left behind, and a batch claim
    never takes more than its limit (``batch`` runs in the FLORIS worker's ``autocommit``
    sessions, where on PostgreSQL the statement is its own transaction)."""
    ids = _queued(sessions, add_study, add_evaluation, n=12)
    if how == "batch":
        claim_sessions = get_sessionmaker(str(sessions.kw["bind"].url), autocommit=True)

        def take(session, study_id, name):
            rows, _ = ev.claim_batch(session, study_id, "gch", name, limit=3, lease_s=60)
            assert len(rows) <= 3 and [r.id for r in rows] == sorted(r.id for r in rows)
            return rows
    else:
        claim_sessions = sessions

        def take(session, study_id, name):
            row = ev.claim_next(session, study_id, "gch", name, lease_s=60)
            return [] if row is None else [row]

    with sessions.begin() as session:
        study_id = session.get(Evaluation, ids[0]).study_id
        other = add_study(session)
        add_evaluation(session, other)  # another study's row is never handed out here
    n = 4
    barrier = threading.Barrier(n)
    claimed: dict[str, list[int]] = {f"w{i}": [] for i in range(n)}
    errors: list[BaseException] = []

    def claimant(name: str) -> None:
        try:
            barrier.wait(timeout=10)
            while True:
                with claim_sessions.begin() as session:
                    rows = take(session, study_id, name)
                    if not rows:
                        return
                    claimed[name].extend(row.id for row in rows)  # checked in the database below
        except BaseException as exc:  # surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=claimant, args=(name,)) for name in claimed]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors, errors
    everything = sorted(i for rows in claimed.values() for i in rows)
    assert everything == ids  # each exactly once
    with sessions.begin() as session:
        for name, rows in claimed.items():
            for eid in rows:
                row = session.get(Evaluation, eid)
                assert (row.status, row.worker, row.attempts) == (EvaluationStatus.RUNNING, name, 1)
        assert ev.claim_next(session, study_id, "gch", "late", lease_s=60) is None


def test_claim_next_takes_over_an_expired_lease_and_respects_the_study_status(
    sessions, add_study, add_evaluation
):
    a, b = _queued(sessions, add_study, add_evaluation, n=2)
    with sessions.begin() as session:
        study = session.get(Evaluation, a).study
        study_id = study.id
        # a lease that ran out long ago, and one that is live
        assert ev.claim(session, b, "alive", lease_s=60) is not None
        assert ev.claim(session, a, "lost", lease_s=60, now=utcnow() - timedelta(hours=1))
    with sessions.begin() as session:
        row = ev.claim_next(session, study_id, "gch", "new", lease_s=60)
        assert (row.id, row.worker, row.attempts) == (a, "new", 2)
        assert ev.claim_next(session, study_id, "gch", "new", lease_s=60) is None
    with sessions.begin() as session, pytest.raises(ev.LeaseNotHeld):
        ev.record_result(session, a, "lost", [1.0, 2.0])
    (c,) = _queued(sessions, add_study, add_evaluation, status=StudyStatus.PAUSED)
    with sessions.begin() as session:
        paused_id = session.get(Evaluation, c).study_id
        assert ev.claim_next(session, paused_id, "gch", "w", lease_s=60) is None
        assert ev.claim_next(session, paused_id, "les", "w", lease_s=60) is None
        assert session.get(Evaluation, c).status == EvaluationStatus.QUEUED


def test_release_expired_requeues_then_fails(sessions, add_study, add_evaluation):
    a, b = _queued(sessions, add_study, add_evaluation, n=2)
    an_hour_ago = utcnow() - timedelta(hours=1)
    with sessions.begin() as session:
        ev.claim(session, a, "lost", lease_s=60, now=an_hour_ago)
        ev.claim(session, b, "alive", lease_s=60)
    with sessions.begin() as session:
        assert [r.id for r in ev.release_expired(session, max_attempts=2)] == [a]
        assert session.get(Evaluation, b).status == EvaluationStatus.RUNNING
    with sessions.begin() as session:
        ev.claim(session, a, "lost", lease_s=60, now=an_hour_ago)
    with sessions.begin() as session:
        assert ev.release_expired(session, max_attempts=2) == []
        row = session.get(Evaluation, a)
        assert row.status == EvaluationStatus.FAILED and "2 attempts" in row.error


def test_max_running_caps_a_fidelity_even_under_concurrent_claims(
    sessions, add_study, add_evaluation
):
    ids = _queued(sessions, add_study, add_evaluation, n=4)
    barrier = threading.Barrier(len(ids))
    winners: list[int] = []

    def race(eid: int) -> None:
        barrier.wait(timeout=10)
        with sessions.begin() as session:
            if ev.claim(session, eid, f"w{eid}", lease_s=60, max_running=1) is not None:
                winners.append(eid)

    threads = [threading.Thread(target=race, args=(eid,)) for eid in ids]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert len(winners) == 1
    (first,) = winners
    with sessions.begin() as session:
        ev.record_result(session, first, f"w{first}", [1.0, 1.0])
    with sessions.begin() as session:  # the slot is free again
        other = next(i for i in ids if i != first)
        assert ev.claim(session, other, "w", lease_s=60, max_running=1) is not None
