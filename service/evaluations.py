"""The one idempotent path by which an evaluation changes state.

Celery workers and external evaluators (the REST ask/tell endpoints) both go through these
functions. Every state change is a conditional UPDATE on the evaluation row, so that two
claimants racing for the same row cannot both win and a result cannot be stored twice:

    queued --claim--> running --record_result--> succeeded
                        |  \\--record_failure--> queued (attempts left) | failed
                        \\--lease expires--> claimable again (taken over by the next claim)

Only evaluations of a *running* study can be claimed: a paused study keeps its queued rows
queued (nothing is lost), and what is already running may still report. The functions only
flush; the caller owns the transaction.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from datetime import datetime, timedelta
from functools import cache
from typing import Any

from sqlalchemy import ColumnElement, and_, bindparam, func, or_, select, update
from sqlalchemy.orm import Session

from service.evaluators import EvaluationResult, farm_power
from service.models import Evaluation, EvaluationStatus, Study, StudyStatus, utcnow
from service.settings import get_settings

MAX_ERROR_CHARS = 10_000


class EvaluationError(Exception):
    """Base of the errors of this module; ``http_status`` is what the API answers."""

    http_status = 409

    def __init__(self, evaluation_id: int, message: str) -> None:
        super().__init__(f"evaluation {evaluation_id}: {message}")
        self.evaluation_id = evaluation_id


class EvaluationNotFound(EvaluationError):
    """No evaluation has this id."""

    http_status = 404


class EvaluationNotRunning(EvaluationError):
    """The evaluation is queued or failed: nobody holds it, so it takes no heartbeat/result."""


class ResultAlreadyRecorded(EvaluationError):
    """The evaluation already succeeded; a second result is refused, the first one stays."""


class LeaseNotHeld(EvaluationError):
    """The evaluation is running for another worker (its lease expired and was taken over)."""


class InvalidResult(EvaluationError):
    """The reported numbers are unusable (non-finite, negative, wrong number of turbines)."""

    http_status = 422


def _claimable(now: Any) -> ColumnElement[bool]:
    running_studies = select(Study.id).where(Study.status == StudyStatus.RUNNING)
    return and_(
        Evaluation.study_id.in_(running_studies.scalar_subquery()),
        or_(
            Evaluation.status == EvaluationStatus.QUEUED,
            and_(
                Evaluation.status == EvaluationStatus.RUNNING,
                Evaluation.lease_expires_at < now,
            ),
        ),
    )


def _claim_set() -> dict[str, Any]:
    """What every claim sets, as bound parameters (values from :func:`_claim_params`)."""
    now = _timestamp("p_now")
    return {
        "status": EvaluationStatus.RUNNING,
        "worker": bindparam("p_worker"),
        "external": bindparam("p_external"),
        "attempts": Evaluation.attempts + 1,
        "lease_expires_at": _timestamp("p_lease_expires_at"),
        "heartbeat_at": now,
        "started_at": now,
        "handle": None,
    }


def _check_lease(lease_s: float | None) -> float:
    lease_s = get_settings().lease_s if lease_s is None else lease_s
    if not (math.isfinite(lease_s) and lease_s > 0):
        raise ValueError(f"lease_s must be a positive number of seconds, got {lease_s!r}")
    return float(lease_s)


def _claim_ids(
    session: Session,
    ids: Sequence[int],
    worker: str,
    lease_s: float | None,
    external: bool,
    now: datetime | None = None,
) -> list[Evaluation]:
    if not ids:
        return []
    statement = (
        update(Evaluation)
        .where(Evaluation.id.in_(list(ids)), _claimable(_timestamp("p_now")))
        .values(**_claim_set())
    )
    params = _claim_params(worker, lease_s, external, now)
    return sorted(_returning_rows(session, statement, params), key=lambda row: row.id)


def _returning_rows(
    session: Session, statement: Any, params: dict[str, Any] | None = None
) -> list[Evaluation]:
    """Run a conditional UPDATE and return the rows it changed, as they are now.

    The rows come back through ``RETURNING`` (one round trip, no re-read); objects already
    in the session are refreshed with the returned values.
    """
    returning = statement.returning(Evaluation).execution_options(
        synchronize_session=False, populate_existing=True
    )
    return list(session.scalars(returning, params).all())


def claim(
    session: Session,
    evaluation_id: int,
    worker: str,
    lease_s: float | None = None,
    *,
    external: bool = False,
    max_running: int | None = None,
    now: datetime | None = None,
) -> Evaluation | None:
    """Lease one evaluation for ``worker``.

    Args:
        session: the caller's session (flushed, not committed).
        evaluation_id: the evaluation to claim.
        worker: who claims it (a Celery worker's hostname, an external evaluator's name).
        lease_s: lease length [s]; default ``Settings.lease_s``.
        external: whether the claimant is an external evaluator (REST ask/tell).
        max_running: the fidelity's concurrency (``max_in_flight``): refuse the claim while
            this many evaluations of the same study and fidelity run. The study row is locked
            while counting, so concurrent claimants cannot both pass.
        now: the time of the claim (default: the clock's); leases are measured from it.

    Returns:
        The evaluation, now running for ``worker``, or None when it is not claimable: it does
        not exist, is running under a live lease, is finished, its study is not running, or
        its fidelity is at ``max_running``.
    """
    if max_running is not None and _at_capacity(session, evaluation_id, max_running):
        return None
    rows = _claim_ids(session, [evaluation_id], worker, lease_s, external, now)
    return rows[0] if rows else None


def _at_capacity(session: Session, evaluation_id: int, max_running: int) -> bool:
    target = session.execute(
        select(Evaluation.study_id, Evaluation.fidelity).where(Evaluation.id == evaluation_id)
    ).first()
    if target is None:
        return True
    session.execute(select(Study.id).where(Study.id == target.study_id).with_for_update())
    running = session.scalar(
        select(func.count())
        .select_from(Evaluation)
        .where(
            Evaluation.study_id == target.study_id,
            Evaluation.fidelity == target.fidelity,
            Evaluation.status == EvaluationStatus.RUNNING,
            Evaluation.id != evaluation_id,
            Evaluation.lease_expires_at >= utcnow(),
        )
    )
    return (running or 0) >= max_running


def claim_next(
    session: Session,
    study_id: int,
    fidelity: str,
    worker: str,
    lease_s: float | None = None,
    *,
    external: bool = False,
) -> Evaluation | None:
    """Lease the oldest claimable evaluation of a study at one fidelity (by name).

    One statement: ``UPDATE ... WHERE id = (SELECT the oldest claimable id) RETURNING``. On
    PostgreSQL the inner SELECT locks the row it picks (``FOR UPDATE SKIP LOCKED``): concurrent
    claimants take different rows, none waits for another, and a row that changed before it
    was locked is re-checked against the conditions. On SQLite the transaction already holds
    the write lock (``BEGIN IMMEDIATE``, see ``service.db``), so nobody else writes between
    the SELECT and the UPDATE. The outer UPDATE repeats the conditions either way.

    Returns:
        The evaluation, now running for ``worker``, or None when nothing of this fidelity is
        claimable (or every claimable row is being taken by concurrent claimants right now).
    """
    params = _claim_params(worker, lease_s, external, study_id=study_id, fidelity=fidelity)
    rows = session.scalars(_claim_statement(), params).all()
    return rows[0] if rows else None


def _claim_params(
    worker: str,
    lease_s: float | None,
    external: bool,
    now: datetime | None = None,
    **where: Any,
) -> dict[str, Any]:
    """The values of :func:`_claim_set` (and ``p_<name>`` for each keyword of ``where``)."""
    now = now or utcnow()
    return {
        **{f"p_{name}": value for name, value in where.items()},
        "p_now": now,
        "p_worker": worker,
        "p_external": external,
        "p_lease_expires_at": now + timedelta(seconds=_check_lease(lease_s)),
    }


def _timestamp(name: str) -> Any:
    """A bound timestamp (named ``p_...``: the columns' names are reserved)."""
    return bindparam(name, type_=Evaluation.lease_expires_at.type)


@cache
def _claim_statement(batch: bool = False) -> Any:
    """The claim of :func:`claim_next` (the oldest claimable row) or, with ``batch``, of
    :func:`claim_batch` (the ``p_limit`` oldest, returned as plain rows with the study's
    spec), built once (building and hashing a statement of this size costs more CPU than
    running it); its values are bound per call."""
    now = _timestamp("p_now")
    of_fidelity = and_(
        Evaluation.study_id == bindparam("p_study_id"),
        Evaluation.fidelity == bindparam("p_fidelity"),
    )
    oldest = (
        select(Evaluation.id)
        .where(of_fidelity, _claimable(now))
        .order_by(Evaluation.id)
        .limit(bindparam("p_limit") if batch else 1)
        .with_for_update(skip_locked=True, of=Evaluation)
    )
    if batch:
        # A CTE, computed once: under ``id IN (SELECT ... LIMIT n FOR UPDATE SKIP LOCKED)``
        # PostgreSQL may run the subquery again for later rows (each run skipping the rows
        # the earlier ones locked) and so claim more than n rows. The one-row claim's scalar
        # subquery is an init plan, run once.
        chosen = oldest.cte("chosen").prefix_with("MATERIALIZED", dialect="postgresql")
        picked = Evaluation.id.in_(select(chosen.c.id))
    else:
        picked = Evaluation.id == oldest.scalar_subquery()
    returned: list[Any] = [Evaluation]
    if batch:  # plain columns (nothing to hydrate), and the spec
        spec = select(Study.spec).where(Study.id == Evaluation.study_id).scalar_subquery()
        returned = [Evaluation.id, Evaluation.yaw, spec.label("spec")]
    return (
        update(Evaluation)
        .where(picked, of_fidelity, _claimable(now))
        .values(**_claim_set())
        .returning(*returned)
        .execution_options(synchronize_session=False, populate_existing=True)
    )


def claim_batch(
    session: Session,
    study_id: int,
    fidelity: str,
    worker: str,
    limit: int = 1000,
    lease_s: float | None = None,
) -> tuple[list[Any], dict[str, Any] | None]:
    """Lease up to ``limit`` claimable evaluations of a study at one fidelity, in id order,
    for a worker that evaluates them in one call.

    One statement takes them all, as :func:`claim_next` takes one (``UPDATE ... WHERE id IN
    (SELECT the oldest claimable ids ... FOR UPDATE SKIP LOCKED) RETURNING``): rows that a
    concurrent claimant is taking are simply not in the result. Being one statement, it is
    safe in an ``autocommit`` session (``service.db``).

    Returns:
        The claimed rows as plain rows with ``id`` and ``yaw`` (no ORM objects to build), and
        the study's spec (its JSON) from the same statement: what an evaluator needs, in one
        round trip. The spec is None when nothing was claimed.
    """
    if limit < 1:
        raise ValueError(f"claim_batch: limit must be >= 1, got {limit}")
    params = _claim_params(worker, lease_s, False, study_id=study_id, fidelity=fidelity)
    found = session.execute(_claim_statement(batch=True), {**params, "p_limit": limit}).all()
    rows = sorted(found, key=lambda row: row.id)
    return rows, (found[0].spec if found else None)


def _explain(session: Session, evaluation_id: int, worker: str) -> EvaluationError:
    """Why a conditional UPDATE on a held evaluation matched no row."""
    row = session.get(Evaluation, evaluation_id, populate_existing=True)
    if row is None:
        return EvaluationNotFound(evaluation_id, "no such evaluation")
    if row.status == EvaluationStatus.SUCCEEDED:
        return ResultAlreadyRecorded(
            evaluation_id, "already succeeded; its first result is kept and this one refused"
        )
    if row.status != EvaluationStatus.RUNNING:
        return EvaluationNotRunning(evaluation_id, f"is {row.status}, not running: claim it first")
    taken_over = (
        f"; it is on attempt {row.attempts}: an earlier lease expired and was taken over"
        if (row.attempts or 0) > 1
        else ""
    )
    return LeaseNotHeld(
        evaluation_id,
        f"is held by {row.worker!r}, not {worker!r}: only the holder of its lease (the key and "
        f"worker that claimed it) may renew it or report for it{taken_over}",
    )


def _held_update(evaluation_id: int, worker: str) -> Any:
    return (
        update(Evaluation)
        .where(
            Evaluation.id == evaluation_id,
            Evaluation.status == EvaluationStatus.RUNNING,
            Evaluation.worker == worker,
        )
        .execution_options(synchronize_session=False)
    )


def _apply(session: Session, statement: Any, evaluation_id: int, worker: str) -> Evaluation:
    rows = _returning_rows(session, statement)
    if not rows:
        raise _explain(session, evaluation_id, worker)
    return rows[0]


def heartbeat(
    session: Session,
    evaluation_id: int,
    worker: str,
    lease_s: float | None = None,
    handle: dict[str, Any] | None = None,
    progress: dict[str, Any] | None = None,
) -> Evaluation:
    """Renew ``worker``'s lease on a running evaluation (and optionally store its run handle
    and what it reports of its progress, ``Evaluation.progress``).

    Raises:
        EvaluationNotFound, EvaluationNotRunning, ResultAlreadyRecorded, LeaseNotHeld.
    """
    now = utcnow()
    values: dict[str, Any] = {
        "heartbeat_at": now,
        "lease_expires_at": now + timedelta(seconds=_check_lease(lease_s)),
    }
    if handle is not None:
        values["handle"] = handle
    if progress is not None:
        values["progress"] = progress
    return _apply(
        session, _held_update(evaluation_id, worker).values(**values), evaluation_id, worker
    )


def _check_number(evaluation_id: int, name: str, value: float | None) -> float | None:
    if value is None:
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InvalidResult(evaluation_id, f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number) or number < 0:
        raise InvalidResult(evaluation_id, f"{name} must be finite and >= 0 [s], got {value!r}")
    return number


def record_result(
    session: Session,
    evaluation_id: int,
    worker: str,
    turbine_powers: Sequence[float],
    wall_time: float | None = None,
    core_seconds: float | None = None,
    extra: dict[str, Any] | None = None,
    n_turbines: int | None = None,
    load: bool = True,
) -> Evaluation | None:
    """Store the result of a running evaluation held by ``worker``; exactly once.

    Args:
        turbine_powers: power of every turbine [W], (n_turbines,), finite; the farm power is
            their sum.
        wall_time: wall-clock time of the run [s].
        core_seconds: cores x seconds it used [core s] (the measured cost).
        extra: evaluator-specific details kept with the row (JSON-serialisable).
        n_turbines: how many turbines the evaluation has, when the caller knows it (a worker
            that claimed the row): the result is then one statement, without reading the
            row first.
        load: return the stored evaluation (False: return None, without loading the row
            back, for a worker that only writes).

    Raises:
        InvalidResult: non-finite or wrong-length powers, negative times (nothing stored).
        ResultAlreadyRecorded: a result was already stored (the first one is kept).
        EvaluationNotRunning, LeaseNotHeld, EvaluationNotFound.
    """
    if n_turbines is None:
        row = session.get(Evaluation, evaluation_id)
        if row is None:
            raise EvaluationNotFound(evaluation_id, "no such evaluation")
        n_turbines = len(row.yaw)
    try:
        powers = [float(p) for p in turbine_powers]
    except (TypeError, ValueError):
        raise InvalidResult(
            evaluation_id, f"turbine_powers must be a list of numbers [W], got {turbine_powers!r}"
        ) from None
    if len(powers) != n_turbines:
        raise InvalidResult(
            evaluation_id,
            f"turbine_powers has {len(powers)} values, expected one per turbine ({n_turbines})",
        )
    bad = [i for i, p in enumerate(powers) if not (math.isfinite(p) and p >= 0.0)]
    if bad:
        raise InvalidResult(
            evaluation_id,
            "turbine_powers must be finite and non-negative [W]; turbines "
            f"{bad} are {[powers[i] for i in bad]}",
        )
    params = {
        "p_id": evaluation_id,
        "p_worker": worker,
        "p_turbine_powers": powers,
        "p_farm_power": farm_power(powers),
        "p_wall_time": _check_number(evaluation_id, "wall_time", wall_time),
        "p_core_seconds": _check_number(evaluation_id, "core_seconds", core_seconds),
        "p_extra": extra,
        "p_finished_at": utcnow(),
    }
    rows = session.execute(_result_statement(load), params).all()
    if not rows:
        raise _explain(session, evaluation_id, worker)
    return rows[0][0] if load else None


def record_evaluator_result(
    session: Session,
    evaluation_id: int,
    worker: str,
    result: EvaluationResult,
    *,
    n_turbines: int | None = None,
    load: bool = True,
) -> Evaluation | None:
    """:func:`record_result` of an evaluator's :class:`EvaluationResult` (what workers
    report: powers, times, cost and the evaluator's extra details)."""
    return record_result(
        session,
        evaluation_id,
        worker,
        result.turbine_powers,
        wall_time=result.wall_time,
        core_seconds=result.core_seconds,
        extra=result.extra,
        n_turbines=n_turbines,
        load=load,
    )


def _bound(name: str, column: Any) -> Any:
    """A parameter of ``column``'s type (named ``p_...``: the columns' names are reserved)."""
    return bindparam(name, type_=column.type)


@cache
def _result_statement(load: bool = True) -> Any:
    """:func:`record_result`'s conditional UPDATE ... RETURNING (the row, or with ``load``
    False only its id), built once."""
    return (
        update(Evaluation)
        .where(
            Evaluation.id == bindparam("p_id"),
            Evaluation.status == EvaluationStatus.RUNNING,
            Evaluation.worker == bindparam("p_worker"),
        )
        .values(
            status=EvaluationStatus.SUCCEEDED,
            turbine_powers=_bound("p_turbine_powers", Evaluation.turbine_powers),
            farm_power=_bound("p_farm_power", Evaluation.farm_power),
            wall_time=_bound("p_wall_time", Evaluation.wall_time),
            core_seconds=_bound("p_core_seconds", Evaluation.core_seconds),
            extra=_bound("p_extra", Evaluation.extra),
            error=None,
            lease_expires_at=None,
            finished_at=_bound("p_finished_at", Evaluation.finished_at),
        )
        .returning(Evaluation if load else Evaluation.id)
        .execution_options(synchronize_session=False, populate_existing=True)
    )


def record_failure(
    session: Session,
    evaluation_id: int,
    worker: str,
    error: str,
    *,
    retry: bool = True,
    max_attempts: int | None = None,
) -> Evaluation:
    """Report that ``worker``'s run of an evaluation failed.

    The evaluation goes back to queued while it has attempts left (and ``retry`` is true),
    else it is marked failed. Either way the error text is kept.

    Args:
        error: what went wrong (stored, truncated to 10 000 characters).
        retry: False for errors that would fail again (e.g. a bad case file).
        max_attempts: claims allowed in all; default ``Settings.max_attempts``.

    Returns:
        The evaluation, queued (check ``status``) or failed.
    """
    max_attempts = get_settings().max_attempts if max_attempts is None else max_attempts
    row = session.get(Evaluation, evaluation_id, populate_existing=True)
    if row is None:
        raise EvaluationNotFound(evaluation_id, "no such evaluation")
    now = utcnow()
    values: dict[str, Any] = {"error": str(error)[:MAX_ERROR_CHARS], "lease_expires_at": None}
    if retry and row.attempts < max_attempts:
        values.update(status=EvaluationStatus.QUEUED, worker=None, queued_at=now)
    else:
        values.update(status=EvaluationStatus.FAILED, finished_at=now)
    return _apply(
        session, _held_update(evaluation_id, worker).values(**values), evaluation_id, worker
    )


def release_expired(session: Session, max_attempts: int | None = None) -> list[Evaluation]:
    """Put every running evaluation whose lease has expired back in the queue.

    Those that used all their attempts are marked failed instead. Used by the reconcile pass;
    a claim would also take an expired row over directly.

    Returns:
        The evaluations that were re-queued (not those marked failed), in id order.
    """
    max_attempts = get_settings().max_attempts if max_attempts is None else max_attempts
    now = utcnow()
    expired = and_(Evaluation.status == EvaluationStatus.RUNNING, Evaluation.lease_expires_at < now)
    session.execute(
        update(Evaluation)
        .where(expired, Evaluation.attempts >= max_attempts)
        .values(
            status=EvaluationStatus.FAILED,
            finished_at=now,
            lease_expires_at=None,
            error=f"lease expired after {max_attempts} attempts (worker lost)",
        )
        .execution_options(synchronize_session=False)
    )
    ids = session.scalars(
        update(Evaluation)
        .where(expired)
        .values(
            status=EvaluationStatus.QUEUED,
            worker=None,
            lease_expires_at=None,
            queued_at=now,
            error="lease expired (worker lost); re-queued",
        )
        .returning(Evaluation.id)
        .execution_options(synchronize_session=False)
    ).all()
    return list(
        session.scalars(
            select(Evaluation)
            .where(Evaluation.id.in_(ids))
            .order_by(Evaluation.id)
            .execution_options(populate_existing=True)
        ).all()
    )
