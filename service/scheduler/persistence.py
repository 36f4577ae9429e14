"""Writing a planned step: the one write path of the scheduler.

A step is written if and only if the study is still running at the ``version`` it was
planned at: one version-guarded UPDATE of the study row, then the new evaluations and the
surrogate snapshot, in the caller's transaction. On PostgreSQL the three are sent as one
statement (data-modifying CTEs: the INSERTs select from the guard, so they write nothing
unless it matched); the same write, one round trip instead of three (five with BEGIN and
COMMIT: the scheduler task applies in an ``autocommit`` session, where one statement is
its own transaction). ``bench/step_write.py`` measures both forms side by side. Whatever changes what a step is planned
from bumps the version (every other step, pause, resume, cancel, delete), so two steps
planned on the same state cannot both be written; an evaluation that finishes meanwhile does
not bump it, and needs not: the step that its own ``study.advance`` plans sees it.
The guarding UPDATE holds the study's row lock until the commit, so a concurrent step waits
and then matches nothing (PostgreSQL re-checks the condition on the new row; SQLite's
writers are serialised) and is told :class:`StepOutdated`.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import TYPE_CHECKING, Any

from sqlalchemy import bindparam, insert, select, union_all, update
from sqlalchemy.orm import Session

from service import loop
from service.engine.records import Candidate
from service.models import (
    Evaluation,
    EvaluationSource,
    EvaluationStatus,
    Study,
    StudyStatus,
    SurrogateSnapshot,
    utcnow,
)
from service.spec import StudySpec

from .errors import StepOutdated, StudyNotFound

if TYPE_CHECKING:
    from service.loop import Record

    from .planning import Step


def evaluation_row(
    study_id: int, spec: StudySpec, candidate: Candidate, repeat: Record | None = None
) -> dict[str, Any]:
    """The columns of a new queued evaluation for ``candidate`` (``queued_at`` is set when
    it is written); with ``repeat``, the earlier evaluation it repeats
    (``service.loop.repeat_of``), of a succeeded one that takes its result, sent nowhere."""
    fidelity = spec.fidelities[candidate.fidelity]
    x = [float(v) for v in candidate.x]
    row = {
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
    if repeat is not None:
        row.update(status=EvaluationStatus.SUCCEEDED, **loop.repeat_result(repeat))
    return row


def is_queued(row: dict[str, Any]) -> bool:
    """Whether a new evaluation's row is one to send (not a repeat, written succeeded)."""
    return row["status"] == EvaluationStatus.QUEUED


def insert_rows(session: Session, rows: Sequence[dict[str, Any]], now: Any) -> list[int]:
    """Insert new evaluations; their ids in the rows' order. A repeat (succeeded at once)
    is stamped started and finished now."""
    if not rows:
        return []
    stamped = [
        {**row, "queued_at": now}
        if is_queued(row)
        else {**row, "queued_at": now, "started_at": now, "finished_at": now}
        for row in rows
    ]
    statement = insert(Evaluation).returning(Evaluation.id, sort_by_parameter_order=True)
    if all(r.keys() == stamped[0].keys() for r in stamped):
        return list(session.scalars(statement, stamped))
    return [session.scalars(statement, [r]).one() for r in stamped]  # in order, one by one


def insert_evaluations(
    session: Session, study_id: int, spec: StudySpec, candidates: Sequence[Candidate], now: Any
) -> list[int]:
    """Insert one queued evaluation per candidate; their ids in the candidates' order."""
    return insert_rows(session, [evaluation_row(study_id, spec, c) for c in candidates], now)


def apply_step(session: Session, step: Step, *, one_statement: bool | None = None) -> list[int]:
    """Write a planned step if the study is still running at the version it was planned at.

    Args:
        one_statement: send the write as one statement (default: on PostgreSQL, where it
            saves the round trips; SQLite runs in-process and has no data-modifying CTEs).

    Returns:
        The new queued evaluation ids, to send after the commit (``step.targets`` says
        where); a step with repeats (``step.repeated``) also needs a ``study.advance``.

    Raises:
        StepOutdated: the study changed since the step was planned (nothing written).
        StudyNotFound: the study was deleted.
    """
    if step.empty:
        return []
    now = utcnow()
    values: dict[str, Any] = dict(step.best or {})
    if step.status is not None:
        values.update(
            status=step.status,
            stop_reason=step.stop_reason,
            converged=step.converged,
            error=step.error,
        )
    if one_statement is None:
        one_statement = session.get_bind().dialect.name == "postgresql"
    if one_statement and step.rows and step.snapshot is not None and not step.repeated:
        new_ids = _write_in_one_statement(session, step, values, now)
        if not new_ids:
            _refuse(session, step)
        cached = session.identity_map.get(session.identity_key(Study, step.study_id))
        if cached is not None:  # the caller's copy of the study: read again when used
            session.expire(cached)
        return new_ids
    guard = (
        update(Study)
        .where(
            Study.id == step.study_id,
            Study.version == step.version,
            Study.status == StudyStatus.RUNNING,
        )
        .values(**values, version=Study.version + 1, updated_at=now)
        .returning(Study.id)
        .execution_options(synchronize_session="fetch")  # the session's copy, if any, too
    )
    if session.execute(guard).first() is None:
        _refuse(session, step)
    new_ids = insert_rows(session, step.rows, now)
    if step.snapshot is not None:
        session.execute(insert(SurrogateSnapshot), [{"study_id": step.study_id, **step.snapshot}])
    return [i for i, row in zip(new_ids, step.rows, strict=True) if is_queued(row)]


def _refuse(session: Session, step: Step) -> None:
    """Raise why the version-guarded write matched no study row."""
    if session.get(Study, step.study_id) is None:
        raise StudyNotFound(step.study_id)
    raise StepOutdated(f"study {step.study_id} changed while its next step was planned")


def _write_in_one_statement(
    session: Session, step: Step, values: dict[str, Any], now: Any
) -> list[int]:
    """``WITH guard AS (UPDATE studies ... RETURNING id), snapshot AS (INSERT ... SELECT ...
    FROM guard) INSERT INTO evaluations ... SELECT ... FROM guard RETURNING id``.

    Returns:
        The new evaluation ids in the rows' order (inserted in the order of the ``UNION
        ALL``, so their serial ids increase in it), or [] when the guard matched nothing.
    """
    assert step.snapshot is not None
    extra = {"queued_at": now, "created_at": now, "attempts": 0, "external": False}
    rows = [{**row, **extra} for row in step.rows]
    snapshot = {**step.snapshot, "created_at": now}
    statement = _one_statement(
        tuple(values), tuple(snapshot), tuple(c for c in rows[0] if c != "study_id"), len(rows)
    )
    params: dict[str, Any] = {
        "p_study_id": step.study_id,
        "p_version": step.version,
        "p_now": now,
        **{f"p_study_{k}": v for k, v in values.items()},
        **{f"p_snapshot_{k}": v for k, v in snapshot.items()},
    }
    for i, row in enumerate(rows):
        params.update({f"p_row{i}_{k}": v for k, v in row.items() if k != "study_id"})
    return sorted(session.execute(statement, params).scalars().all())


@lru_cache(maxsize=64)
def _one_statement(
    study_columns: tuple[str, ...],
    snapshot_columns: tuple[str, ...],
    row_columns: tuple[str, ...],
    n_rows: int,
) -> Any:
    """The statement of :func:`_write_in_one_statement` for one shape of step, built once
    (building it costs more than running it), a ``p_...`` parameter for every value."""

    def bound(name: str, column: Any) -> Any:
        return bindparam(name, type_=column.type)

    # Core tables, not the ORM entities: with a dict of parameters the ORM would take an
    # INSERT for a bulk insert of rows.
    studies, snapshots, evaluations = (
        Study.__table__,
        SurrogateSnapshot.__table__,
        Evaluation.__table__,
    )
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
