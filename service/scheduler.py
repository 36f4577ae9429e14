"""The scheduler: turns finished evaluations into new ones by asking the engine.

Every function takes the caller's session and only flushes; the caller commits and, *after*
the commit, sends the returned evaluation ids to their queues (``workers.dispatch``). The
database is the source of truth, so a lost message only delays a study until
:func:`reconcile` re-sends it.

Concurrency (several API and worker processes): a step is planned (:func:`plan_step`, which
fits the surrogate) and applied (:func:`apply_step`) under the study's row lock
(``SELECT ... FOR UPDATE`` on PostgreSQL; on SQLite writing transactions are
``BEGIN IMMEDIATE``). Applying checks a fingerprint of what the plan was computed from (the
study's ``version`` column, every evaluation's status), so a step planned in a read-only
transaction and applied in a second one is written only if nothing changed meanwhile. So one
event yields one proposal; a second step on the same state sees the first one's new rows as
pending and proposes nothing more.
"""

from __future__ import annotations

import json
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass
from datetime import timedelta
from functools import cache, lru_cache
from typing import TYPE_CHECKING, Any

from sqlalchemy import and_, bindparam, func, insert, select, union_all, update
from sqlalchemy.orm import Session

from service.engine.records import Candidate, Observation
from service.evaluations import release_expired
from service.models import (
    Evaluation,
    EvaluationSource,
    EvaluationStatus,
    Study,
    StudyMode,
    StudyStatus,
    SurrogateSnapshot,
    utcnow,
)
from service.settings import get_settings
from service.spec import StudySpec

if TYPE_CHECKING:
    from service.engine.suggest import Engine

PENDING = (EvaluationStatus.QUEUED, EvaluationStatus.RUNNING)


class StudyNotFound(LookupError):
    """No study has this id (the API answers 404)."""

    http_status = 404

    def __init__(self, study_id: int) -> None:
        super().__init__(f"study {study_id}: no such study")
        self.study_id = study_id


class StudyStateError(ValueError):
    """The study's status does not allow the requested change (the API answers 409)."""

    http_status = 409


def create_study(
    session: Session, spec: StudySpec, owner: str | None = None, seed: int | None = None
) -> Study:
    """Add a new study (status ``created``) for a validated spec; call :func:`start_study` next.

    Args:
        spec: the validated study spec; stored as JSON.
        owner: who submitted it.
        seed: overrides ``spec.seed``.
    """
    study = Study(
        name=spec.name,
        spec=spec.model_dump(mode="json"),
        seed=spec.seed if seed is None else int(seed),
        mode=StudyMode(spec.optimizer.mode),
        owner=owner,
        status=StudyStatus.CREATED,
    )
    session.add(study)
    session.flush()
    return study


def study_spec(study: Study) -> StudySpec:
    """The study's spec as a :class:`StudySpec` (it was validated when the study was made).

    Parsed once per process and spec (validating a spec, its layout and turbine checks
    included, costs about a millisecond; every scheduling step and FLORIS batch needs it).
    Keyed by the spec's content, not the study id, which SQLite may reuse after a delete.
    """
    return parsed_spec(study.spec)


def parsed_spec(spec_json: dict[str, Any]) -> StudySpec:
    """A stored spec (a study's ``spec`` column) as a :class:`StudySpec`, cached as
    :func:`study_spec` says."""
    key = json.dumps(spec_json, sort_keys=True)
    spec = _SPECS.get(key)
    if spec is None:
        spec = StudySpec.model_validate(spec_json)  # frozen: safe to share
        _SPECS[key] = spec
        while len(_SPECS) > _SPEC_CACHE_SIZE:
            _SPECS.popitem(last=False)
    return spec


_SPEC_CACHE_SIZE = 128
_SPECS: OrderedDict[str, StudySpec] = OrderedDict()


def _engine(spec: StudySpec, study: Study) -> Engine:
    from service.engine.suggest import Engine  # fits GPs: imported only where it is needed

    return Engine(spec.to_problem(seed=study.seed))


def _evaluation_values(study_id: int, spec: StudySpec, candidate: Candidate) -> dict[str, Any]:
    """The columns of a new queued evaluation for ``candidate`` (``queued_at`` is set when it
    is written)."""
    fidelity = spec.fidelities[candidate.fidelity]
    x = [float(v) for v in candidate.x]
    return {
        "study_id": study_id,
        "fidelity": fidelity.name,
        "fidelity_index": candidate.fidelity,
        "evaluator": fidelity.evaluator,
        "x": x,
        "yaw": [float(v) for v in spec.full_yaw(x)],
        "source": EvaluationSource(candidate.source),
        "acquisition": candidate.acquisition,
        "status": EvaluationStatus.QUEUED,
    }


def _new_evaluation(study: Study, spec: StudySpec, candidate: Candidate) -> Evaluation:
    return Evaluation(**_evaluation_values(study.id, spec, candidate), queued_at=utcnow())


def _add(session: Session, rows: list[Evaluation]) -> list[int]:
    session.add_all(rows)
    session.flush()
    return [row.id for row in rows]


def start_study(session: Session, study: Study) -> list[int]:
    """Queue the initial design (LHS per fidelity + zero-yaw baseline at the highest fidelity).

    Returns:
        The new evaluation ids, in creation order, to send after the commit.

    Raises:
        StudyStateError: the study was already started.
    """
    if study.status != StudyStatus.CREATED:
        raise StudyStateError(f"study {study.id} is {study.status}; only a created study starts")
    session.flush()
    spec = study_spec(study)
    rows = [_new_evaluation(study, spec, c) for c in _engine(spec, study).initial_design()]
    study.status = StudyStatus.RUNNING
    return _add(session, rows)


def _lock(session: Session, study_id: int) -> Study:
    study = session.scalars(
        select(Study)
        .where(Study.id == study_id)
        .with_for_update()
        .execution_options(populate_existing=True)
    ).first()
    if study is None:
        raise StudyNotFound(study_id)
    return study


def _observation(row: Evaluation) -> Observation:
    assert row.farm_power is not None
    return Observation(
        x=tuple(row.x),
        fidelity=row.fidelity_index,
        y=row.farm_power,
        source=str(row.source),
        turbine_powers=tuple(row.turbine_powers) if row.turbine_powers else None,
    )


def _pending(row: Evaluation) -> Candidate:
    return Candidate(
        x=tuple(row.x), fidelity=row.fidelity_index, source=str(row.source), acquisition=None
    )


def _best(
    spec: StudySpec, engine: Engine, rows: list[Evaluation], obs: list[Observation]
) -> tuple[dict[str, Any], Observation | None]:
    """Best highest-fidelity observation so far, its yaw and eta (over the zero-yaw baseline)."""
    top = len(spec.fidelities) - 1
    baseline = next(
        (
            r.farm_power
            for r in rows
            if r.source == EvaluationSource.BASELINE
            and r.fidelity_index == top
            and r.status == EvaluationStatus.SUCCEEDED
        ),
        None,
    )
    best = engine.best(obs)
    values: dict[str, Any] = {"baseline_power": baseline, "best_yaw": None, "best_efficiency": None}
    if best is not None:
        values["best_yaw"] = [float(v) for v in spec.full_yaw(best.x)]
        values["best_efficiency"] = best.y / baseline if baseline else None
    return values, best


def _counts(spec: StudySpec, rows: list[Evaluation]) -> dict[str, int]:
    done = Counter(r.fidelity for r in rows if r.status == EvaluationStatus.SUCCEEDED)
    return {f.name: done.get(f.name, 0) for f in spec.fidelities}


def _free_slots(spec: StudySpec, pending: list[Candidate]) -> int:
    in_flight = Counter(c.fidelity for c in pending)
    return sum(max(f.max_in_flight - in_flight[m], 0) for m, f in enumerate(spec.fidelities))


class StepOutdated(RuntimeError):
    """The study changed between planning a step and applying it: plan again."""


@dataclass(frozen=True)
class Step:
    """What one scheduling step does to a study, computed from one consistent read of it.

    Attributes:
        study_id: the study.
        fingerprint: what it was computed from (study status and version, every evaluation's
            id and status, the last snapshot); :func:`apply_step` refuses a stale step.
        status: the study's new status (completed or failed), or None to keep it running.
        candidates: new evaluations to create (in this order).
        best: ``best_yaw``, ``best_efficiency``, ``baseline_power`` to store (None: keep).
        snapshot: the ``SurrogateSnapshot`` columns to store with the candidates.
        settled: nothing was queued or running when it was planned. Such a step's inputs are
            finished evaluations, which never change again, so whether it still applies is
            told by the study's ``version`` alone (:func:`apply_step` then writes it without
            a lock or a re-read).
        rows: the columns of the candidates' new evaluations (in ``candidates``' order).
    """

    study_id: int
    fingerprint: tuple[Any, ...]
    status: StudyStatus | None = None
    stop_reason: str | None = None
    converged: bool | None = None
    error: str | None = None
    candidates: tuple[Candidate, ...] = ()
    best: dict[str, Any] | None = None
    snapshot: dict[str, Any] | None = None
    settled: bool = False
    rows: tuple[dict[str, Any], ...] = ()

    @property
    def targets(self) -> list[tuple[str, str]]:
        """``(fidelity, evaluator)`` of each candidate: where its evaluation is sent."""
        return [(row["fidelity"], row["evaluator"]) for row in self.rows]

    @property
    def empty(self) -> bool:
        """Whether applying the step would write nothing (no new status, no candidates).

        An empty step need not be applied: whatever changes the study after it was planned
        (a result, a failure, a resume) sends a ``study.advance`` of its own after its commit.
        """
        return self.status is None and not self.candidates


_NOT_READ: Any = object()


def _fingerprint(
    session: Session,
    study: Study,
    rows: list[Evaluation] | None = None,
    last: int | None = _NOT_READ,
) -> tuple[Any, ...]:
    """What a step is computed from; ``rows`` (all the study's evaluations in id order) and
    ``last`` (the last snapshot's iteration) when the caller has read them already."""
    if rows is None:
        rows = session.execute(
            select(Evaluation.id, Evaluation.status)
            .where(Evaluation.study_id == study.id)
            .order_by(Evaluation.id)
        ).all()
    if last is _NOT_READ:
        last = session.scalar(
            select(func.max(SurrogateSnapshot.iteration)).where(
                SurrogateSnapshot.study_id == study.id
            )
        )
    statuses = tuple((row.id, str(row.status)) for row in rows)
    return (str(study.status), study.version, statuses, last)


@cache
def _study_with_last_snapshot() -> Any:
    # Built once (building and hashing a statement costs about as much as running it).
    last = (
        select(func.max(SurrogateSnapshot.iteration))
        .where(SurrogateSnapshot.study_id == Study.id)
        .correlate(Study)
        .scalar_subquery()
    )
    return (
        select(Study, SurrogateSnapshot)
        .outerjoin(
            SurrogateSnapshot,
            and_(SurrogateSnapshot.study_id == Study.id, SurrogateSnapshot.iteration == last),
        )
        .where(Study.id == bindparam("p_study_id"))
        .execution_options(populate_existing=True)
    )


def _read_study(
    session: Session, study_id: int, lock: bool
) -> tuple[Study, SurrogateSnapshot | None | Any]:
    """The study and its last snapshot (``_NOT_READ`` when locked).

    Unlocked: in one statement (the snapshot is the warm start of the step's fit). Locked,
    the row lock comes first and the snapshot is left to statements of their own: on
    PostgreSQL a ``SELECT ... FOR UPDATE`` that waited for the lock re-reads the locked row
    but evaluates a subquery in its original snapshot, which would pair the new version with
    the old iteration.
    """
    if lock:
        return _lock(session, study_id), _NOT_READ
    row = session.execute(_study_with_last_snapshot(), {"p_study_id": study_id}).first()
    if row is None:
        raise StudyNotFound(study_id)
    return row[0], row[1]


@cache
def _plan_rows() -> Any:
    """The study's evaluations, only the columns a step is planned from (plain rows with
    these attributes, not ORM objects: a third less time for a study's worth of rows)."""
    return (
        select(
            Evaluation.id,
            Evaluation.status,
            Evaluation.fidelity,
            Evaluation.fidelity_index,
            Evaluation.x,
            Evaluation.farm_power,
            Evaluation.source,
            Evaluation.error,
        )
        .where(Evaluation.study_id == bindparam("p_study_id"))
        .order_by(Evaluation.id)
    )


def plan_step(session: Session, study_id: int, *, lock: bool = True) -> Step:
    """Decide one scheduling step for a study, writing nothing.

    Observations are the succeeded evaluations in id (creation) order; pending are the queued
    and running ones. ``sequential`` studies wait until nothing is pending and then propose one
    candidate (the paper's loop, the same sequence as ``service.runner.run_local``); ``async``
    studies wait for the initial design, then fill each fidelity's free ``max_in_flight``
    slots with pending points passed to the engine. A permanently failed evaluation fails the
    study (its error is kept). Paused, finished or cancelled studies get an empty step.

    Args:
        lock: lock the study row first (PostgreSQL); False to plan in a read-only
            transaction (the surrogate fit then blocks nobody) and apply in a second one.

    Raises:
        StudyNotFound: no study has this id.
    """
    study, last = _read_study(session, study_id, lock)
    last_iteration = _NOT_READ if last is _NOT_READ else (last.iteration if last else None)
    rows = list(session.execute(_plan_rows(), {"p_study_id": study_id}).all())
    # From the rows the step is computed from: one read, consistent even where each
    # statement sees its own snapshot (PostgreSQL's READ COMMITTED).
    fingerprint = _fingerprint(session, study, rows, last_iteration)
    last_iteration = fingerprint[3]
    if study.status != StudyStatus.RUNNING:
        return Step(study_id, fingerprint)
    failed = [r for r in rows if r.status == EvaluationStatus.FAILED]
    if failed:
        error = f"evaluation {failed[0].id} ({failed[0].fidelity}) failed: {failed[0].error}"
        return Step(
            study_id,
            fingerprint,
            status=StudyStatus.FAILED,
            stop_reason="evaluation failed",
            error=error,
        )
    pending_rows = [r for r in rows if r.status in PENDING]
    sequential = study.mode == StudyMode.SEQUENTIAL
    initial_pending = any(r.source != EvaluationSource.ACQUISITION for r in pending_rows)
    if (sequential and pending_rows) or initial_pending:
        return Step(study_id, fingerprint)

    spec = study_spec(study)
    engine = _engine(spec, study)
    # Unlocked, the last snapshot came with the study. Locked, it is read here (no query on
    # the first step, which has none); one written since the fingerprint was read changes
    # the fingerprint, so apply_step refuses this step anyway.
    if last is _NOT_READ:
        last = _last_snapshot(session, study.id) if last_iteration is not None else None
    if last is not None:
        # Warm-start where the previous step's fit ended, as one long-lived engine would
        # (run_local): the same observations then give the same proposals.
        engine.load_state_dict(last.state)
    observations = [_observation(r) for r in rows if r.status == EvaluationStatus.SUCCEEDED]
    pending = [_pending(r) for r in pending_rows]
    engine_started = time.perf_counter()
    decision = engine.should_stop(observations, pending)
    best, best_obs = _best(spec, engine, rows, observations)
    if decision.stop:
        if pending:  # stop once what is in flight is in
            return Step(study_id, fingerprint)
        return Step(
            study_id,
            fingerprint,
            status=StudyStatus.COMPLETED,
            stop_reason=decision.reason,
            converged=decision.converged,
            best=best,
            settled=True,
        )
    k = 1 if sequential else _free_slots(spec, pending)
    candidates = tuple(engine.suggest(observations, pending, k=k)) if k > 0 else ()
    engine_seconds = time.perf_counter() - engine_started
    if not candidates:
        return Step(study_id, fingerprint)
    snapshot = {
        "iteration": (last.iteration if last is not None else 0) + 1,
        "state": engine.state_dict(),  # numpy scalars are written as numbers (db.json_dumps)
        "best_yaw": best["best_yaw"],
        "best_power": best_obs.y if best_obs is not None else None,
        "best_efficiency": best["best_efficiency"],
        "counts": _counts(spec, rows),
        "engine_seconds": engine_seconds,
    }
    return Step(
        study_id,
        fingerprint,
        candidates=candidates,
        best=best,
        snapshot=snapshot,
        settled=not pending_rows,
        rows=tuple(_evaluation_values(study_id, spec, c) for c in candidates),
    )


def apply_step(session: Session, step: Step) -> list[int]:
    """Write a planned step, under the study's row lock, if the study has not changed since.

    A settled step (``Step.settled``) needs no lock: its version-guarded UPDATE and its
    INSERTs are one statement on PostgreSQL (safe in an ``autocommit`` session) and three in
    the caller's transaction on SQLite.

    Returns:
        The new evaluation ids, to send after the commit.

    Raises:
        StepOutdated: the study changed since the step was planned (nothing written).
        StudyNotFound: the study was deleted.
    """
    if step.settled:
        return _apply_settled(session, step)
    study = _lock(session, step.study_id)
    if _fingerprint(session, study) != step.fingerprint:
        raise StepOutdated(f"study {step.study_id} changed while its next step was planned")
    if step.empty:
        return []
    for name, value in (step.best or {}).items():
        setattr(study, name, value)
    if step.status is not None:
        study.status = step.status
        study.stop_reason = step.stop_reason
        study.converged = step.converged
        study.error = step.error
    if not step.candidates:
        session.flush()
        return []
    spec = study_spec(study)
    new_ids = _add(session, [_new_evaluation(study, spec, c) for c in step.candidates])
    assert step.snapshot is not None
    session.add(SurrogateSnapshot(study_id=study.id, **step.snapshot))
    study.updated_at = utcnow()  # bumps the version: this step happened once
    session.flush()
    return new_ids


def _apply_settled(session: Session, step: Step) -> list[int]:
    """Write a settled step (see ``Step.settled``): a version-guarded UPDATE of the study,
    then its new evaluations and snapshot; no lock, no re-read.

    Everything a settled step was computed from is finished, and a finished evaluation never
    changes again; whatever else changes a study (another step's evaluations or snapshot,
    pause, resume, cancel, delete) bumps its ``version``. So "the study is still running at
    the version the step was planned at" is the whole fingerprint check. The UPDATE takes
    the study's row lock until the commit: a concurrent step planned at the same version
    waits for it, then matches nothing (PostgreSQL re-checks the condition on the new row;
    SQLite's writers are serialised) and is told :class:`StepOutdated`.
    """
    now = utcnow()
    values: dict[str, Any] = dict(step.best or {})
    if step.status is not None:
        values.update(
            status=step.status,
            stop_reason=step.stop_reason,
            converged=step.converged,
            error=step.error,
        )
    guard = (
        update(Study)
        .where(
            Study.id == step.study_id,
            Study.version == step.fingerprint[1],
            Study.status == StudyStatus.RUNNING,
        )
        .values(**values, version=Study.version + 1, updated_at=now)
        .returning(Study.id)
    )
    if step.rows and session.get_bind().dialect.name == "postgresql":
        new_ids = _apply_settled_in_one_statement(session, step, values, now)
        if new_ids:
            cached = session.identity_map.get(session.identity_key(Study, step.study_id))
            if cached is not None:  # the caller's copy of the study: read again when used
                session.expire(cached)
            return new_ids
        _explain_outdated(session, step)
    done = session.execute(
        guard.execution_options(synchronize_session="fetch")  # the session's copy, if any, too
    ).first()
    if done is None:
        _explain_outdated(session, step)
    if not step.rows:
        return []
    new_ids = list(
        session.scalars(
            insert(Evaluation).returning(Evaluation.id, sort_by_parameter_order=True),
            [{**row, "queued_at": now} for row in step.rows],
        )
    )
    assert step.snapshot is not None
    session.execute(insert(SurrogateSnapshot), [{"study_id": step.study_id, **step.snapshot}])
    return new_ids


def _explain_outdated(session: Session, step: Step) -> None:
    """Raise why a version-guarded write matched no study row."""
    if session.get(Study, step.study_id) is None:
        raise StudyNotFound(step.study_id)
    raise StepOutdated(f"study {step.study_id} changed while its next step was planned")


def _apply_settled_in_one_statement(
    session: Session, step: Step, values: dict[str, Any], now: Any
) -> list[int]:
    """PostgreSQL: a settled step's three writes as one statement, data-modifying CTEs.

    ``WITH guard AS (UPDATE studies ... RETURNING id), snapshot AS (INSERT ... SELECT ...
    FROM guard) INSERT INTO evaluations ... SELECT ... FROM guard RETURNING id``: the
    inserts select from the guard, so they write nothing unless the version-guarded UPDATE
    matched. One statement is atomic by itself, so in an ``autocommit`` session (the
    scheduler worker's, ``service.db``) the step costs one round trip instead of five
    (BEGIN, UPDATE, two INSERTs, COMMIT). The statement is built once per shape and its
    values bound per call (building it cost more than running it).

    Returns:
        The new evaluation ids in the candidates' order (the rows are inserted in the order
        of the ``UNION ALL``, so their serial ids increase in it), or [] when the guard
        matched nothing (nothing written).
    """
    assert step.snapshot is not None
    extra = {"queued_at": now, "created_at": now, "attempts": 0, "external": False}
    rows = [{**row, **extra} for row in step.rows]
    snapshot = {**step.snapshot, "created_at": now}
    statement = _settled_statement(
        tuple(values), tuple(snapshot), tuple(c for c in rows[0] if c != "study_id"), len(rows)
    )
    params: dict[str, Any] = {
        "p_study_id": step.study_id,
        "p_version": step.fingerprint[1],
        "p_now": now,
        **{f"p_study_{k}": v for k, v in values.items()},
        **{f"p_snapshot_{k}": v for k, v in snapshot.items()},
    }
    for i, row in enumerate(rows):
        params.update({f"p_row{i}_{k}": v for k, v in row.items() if k != "study_id"})
    return sorted(session.execute(statement, params).scalars().all())


@lru_cache(maxsize=64)
def _settled_statement(
    study_columns: tuple[str, ...],
    snapshot_columns: tuple[str, ...],
    row_columns: tuple[str, ...],
    n_rows: int,
) -> Any:
    """The statement of :func:`_apply_settled_in_one_statement` for one shape of step, with
    a ``p_...`` bound parameter for every value (``p_row{i}_{column}`` for the rows)."""

    def bound(name: str, column: Any) -> Any:
        return bindparam(name, type_=column.type)

    studies, snapshots, evaluations = (
        Study.__table__,
        SurrogateSnapshot.__table__,
        Evaluation.__table__,
    )
    # Core tables, not the ORM entities: with a dict of parameters the ORM would take an
    # INSERT for a bulk insert of rows.
    guard = (
        update(studies)
        .where(
            studies.c.id == bindparam("p_study_id"),
            studies.c.version == bindparam("p_version"),
            studies.c.status == StudyStatus.RUNNING,
        )
        .values(
            **{c: bound(f"p_study_{c}", studies.c[c]) for c in study_columns},
            version=studies.c.version + 1,
            updated_at=bound("p_now", studies.c.updated_at),
        )
        .returning(studies.c.id)
        .cte("guard")
    )
    snapshot = (
        insert(snapshots)
        .from_select(
            ["study_id", *snapshot_columns],
            select(
                guard.c.id, *(bound(f"p_snapshot_{c}", snapshots.c[c]) for c in snapshot_columns)
            ),
        )
        .returning(snapshots.c.id)
        .cte("snapshot")
    )
    rows = union_all(
        *(
            select(guard.c.id, *(bound(f"p_row{i}_{c}", evaluations.c[c]) for c in row_columns))
            for i in range(n_rows)
        )
    )
    return (
        insert(evaluations)
        .from_select(["study_id", *row_columns], rows)
        .returning(evaluations.c.id)
        .add_cte(snapshot)
    )


def advance(session: Session, study_id: int) -> list[int]:
    """Take one scheduling step in the caller's transaction (:func:`plan_step` under the
    study's lock, then :func:`apply_step`).

    The surrogate is fitted while the lock is held; ``workers.scheduler.tasks.advance``
    instead plans in a read-only transaction and applies in a short second one.

    Returns:
        The new evaluation ids (possibly none), to send after the commit.

    Raises:
        StudyNotFound: no study has this id.
    """
    return apply_step(session, plan_step(session, study_id, lock=True))


def _last_snapshot(session: Session, study_id: int) -> SurrogateSnapshot | None:
    return session.scalars(
        select(SurrogateSnapshot)
        .where(SurrogateSnapshot.study_id == study_id)
        .order_by(SurrogateSnapshot.iteration.desc())
        .limit(1)
    ).first()


def reconcile(session: Session) -> list[int]:
    """Repair what a lost message or a lost worker left behind.

    Running evaluations whose lease expired go back to the queue (or fail after their last
    attempt), and queued evaluations of running studies whose message is older than
    ``Settings.requeue_after_s`` are re-sent (their ``queued_at`` is reset). External
    evaluations are re-queued but not sent: external evaluators poll for them.

    Returns:
        Evaluation ids to send (again) after the commit.
    """
    released = {row.id for row in release_expired(session)}
    cutoff = utcnow() - timedelta(seconds=get_settings().requeue_after_s)
    running_studies = select(Study.id).where(Study.status == StudyStatus.RUNNING)
    stale = set(
        session.scalars(
            update(Evaluation)
            .where(
                Evaluation.status == EvaluationStatus.QUEUED,
                Evaluation.queued_at < cutoff,
                Evaluation.study_id.in_(running_studies.scalar_subquery()),
            )
            .values(queued_at=utcnow())
            .returning(Evaluation.id)
            .execution_options(synchronize_session=False)
        ).all()
    )
    ids = sorted(released | stale)
    if not ids:
        return []
    return list(
        session.scalars(
            select(Evaluation.id)
            .where(Evaluation.id.in_(ids), Evaluation.evaluator != "external")
            .order_by(Evaluation.id)
        ).all()
    )


def stalled_studies(session: Session) -> list[int]:
    """Running studies with nothing queued or running: their ``study.advance`` was lost (or
    never sent), so the reconcile task advances them."""
    busy = select(Evaluation.study_id).where(Evaluation.status.in_(PENDING))
    return list(
        session.scalars(
            select(Study.id)
            .where(Study.status == StudyStatus.RUNNING, Study.id.not_in(busy))
            .order_by(Study.id)
        ).all()
    )


def pause_study(session: Session, study_id: int) -> Study:
    """Stop proposing and claiming for a running study; what is running may still report."""
    study = _lock(session, study_id)
    if study.status != StudyStatus.RUNNING:
        raise StudyStateError(f"study {study_id} is {study.status}; only a running study pauses")
    study.status = StudyStatus.PAUSED
    session.flush()
    return study


def resume_study(session: Session, study_id: int) -> list[int]:
    """Resume a paused study where it stopped; nothing was lost while it was paused.

    No surrogate is fitted here (this runs inside API requests): the caller sends the
    returned evaluations *and* a ``study.advance`` after the commit (``workers.dispatch``);
    the reconcile pass would also advance a study left with nothing in flight.

    Returns:
        The ids of its queued evaluations, to send again after the commit.
    """
    study = _lock(session, study_id)
    if study.status != StudyStatus.PAUSED:
        raise StudyStateError(f"study {study_id} is {study.status}; only a paused study resumes")
    study.status = StudyStatus.RUNNING
    session.flush()
    queued = session.scalars(
        update(Evaluation)
        .where(Evaluation.study_id == study_id, Evaluation.status == EvaluationStatus.QUEUED)
        .values(queued_at=utcnow())
        .returning(Evaluation.id)
        .execution_options(synchronize_session=False)
    ).all()
    return sorted(queued)


def cancel_study(session: Session, study_id: int) -> Study:
    """Cancel a study: nothing more is proposed and its queued evaluations fail as cancelled.

    Running evaluations may still report their results (they are kept).
    """
    study = _lock(session, study_id)
    if study.status.is_final:
        raise StudyStateError(f"study {study_id} is already {study.status}")
    study.status = StudyStatus.CANCELLED
    study.stop_reason = "cancelled"
    session.execute(
        update(Evaluation)
        .where(Evaluation.study_id == study_id, Evaluation.status == EvaluationStatus.QUEUED)
        .values(status=EvaluationStatus.FAILED, error="study cancelled", finished_at=utcnow())
        .execution_options(synchronize_session=False)
    )
    session.flush()
    return study
