"""Planning a step: load a study and its evaluations, ask the one loop, describe the writes.

Planning writes nothing, so it runs in a read-only transaction (the surrogate fit, which
can take seconds, then blocks nobody); :func:`service.scheduler.apply_step` writes the step
in a short second one, or refuses it if the study's ``version`` moved meanwhile.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

from sqlalchemy import and_, bindparam, func, select
from sqlalchemy.orm import Session

from service import loop
from service.models import Evaluation, Study, StudyMode, StudyStatus, SurrogateSnapshot
from service.models.evaluation import extra_members
from service.spec import parsed_spec

from .errors import StudyNotFound
from .persistence import evaluation_row, is_queued


@dataclass(frozen=True)
class Step:
    """What one scheduling step does to a study, computed from one read of it.

    Attributes:
        study_id: the study.
        version: the study's ``version`` when it was planned; the step is written only at it.
        status: the study's new status (completed or failed), or None to keep it running.
        stop_reason, converged, error: stored with a new status.
        best: ``best_yaw``, ``best_efficiency``, ``baseline_power`` to store (None: keep).
        rows: the columns of the new evaluations, in the loop's order.
        snapshot: the ``SurrogateSnapshot`` columns to store with them.
    """

    study_id: int
    version: int
    status: StudyStatus | None = None
    stop_reason: str | None = None
    converged: bool | None = None
    error: str | None = None
    best: dict[str, Any] | None = None
    rows: tuple[dict[str, Any], ...] = ()
    snapshot: dict[str, Any] | None = None

    @property
    def targets(self) -> list[tuple[str, str]]:
        """``(fidelity, evaluator)`` of each new queued evaluation: where it is sent (a
        repeat is sent nowhere)."""
        return [(row["fidelity"], row["evaluator"]) for row in self.rows if is_queued(row)]

    @property
    def repeated(self) -> bool:
        """Whether the step writes repeats (``service.loop.repeat_of``): succeeded at once,
        no result will come back to advance the study, so its writer sends the advance."""
        return any(not is_queued(row) for row in self.rows)

    @property
    def empty(self) -> bool:
        """Whether writing the step would change nothing (no new status, no evaluations).

        An empty step need not be applied: whatever changes the study after it was planned
        (a result, a failure, a resume) sends a ``study.advance`` of its own after its commit.
        """
        return self.status is None and not self.rows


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


@cache
def _record_rows() -> Any:
    """The study's evaluations, only the columns the loop reads (plain rows, not ORM
    objects: a third less time for a study's worth of rows). Of ``extra``, which may hold up
    to ``max_extra_bytes`` of an external evaluator's details per row, only the members the
    loop reads (``loop.EXTRA_KEYS``: the noise and the paired gain), as columns of those
    names (``extra_members``: exact on SQLite too)."""
    return (
        select(
            Evaluation.id,
            Evaluation.status,
            Evaluation.fidelity_index,
            Evaluation.x,
            Evaluation.farm_power,
            Evaluation.turbine_powers,
            Evaluation.source,
            Evaluation.error,
            *extra_members(loop.EXTRA_KEYS),
        )
        .where(Evaluation.study_id == bindparam("p_study_id"))
        .order_by(Evaluation.id)
    )


def load_records(session: Session, study_id: int) -> list[loop.Record]:
    """The study's evaluations as loop records, in id (creation) order."""
    rows = session.execute(_record_rows(), {"p_study_id": study_id})
    return [loop.Record.of_row(r) for r in rows]


def best_columns(summary: loop.Summary) -> dict[str, Any]:
    """The study columns that keep its summary (what the study list shows)."""
    return {
        "baseline_power": summary.baseline_power,
        "best_yaw": summary.best_yaw,
        "best_efficiency": summary.best_efficiency,
    }


def plan_step(session: Session, study_id: int) -> Step:
    """Decide one scheduling step for a study, writing nothing (see :func:`service.loop.plan`).

    Paused, finished or cancelled studies get an empty step.

    Raises:
        StudyNotFound: no study has this id.
    """
    found = session.execute(_study_with_last_snapshot(), {"p_study_id": study_id}).first()
    if found is None:
        raise StudyNotFound(study_id)
    study, last = found
    if study.status != StudyStatus.RUNNING:
        return Step(study_id, study.version)
    spec = parsed_spec(study.spec)
    records = load_records(session, study_id)
    result = loop.plan(
        spec,
        records,
        last.state if last is not None else None,
        seed=study.seed,
        sequential=study.mode == StudyMode.SEQUENTIAL,
    )
    if result.action == loop.Action.FAIL:
        return Step(
            study_id,
            study.version,
            status=StudyStatus.FAILED,
            stop_reason=result.reason,
            error=result.error,
        )
    if result.action == loop.Action.STOP:
        assert result.decision is not None
        return Step(
            study_id,
            study.version,
            status=StudyStatus.COMPLETED,
            stop_reason=result.reason,
            converged=result.decision.converged,
            best=best_columns(result.summary),
        )
    if result.action == loop.Action.WAIT:
        return Step(study_id, study.version)
    summary = result.summary
    snapshot = {
        "iteration": (last.iteration if last is not None else 0) + 1,
        "state": result.state,
        "best_yaw": summary.best_yaw,
        "best_power": summary.best.farm_power if summary.best is not None else None,
        "best_efficiency": summary.best_efficiency,
        "counts": summary.counts,
        "engine_seconds": result.engine_seconds,
    }
    return Step(
        study_id,
        study.version,
        best=best_columns(summary),
        rows=tuple(
            evaluation_row(study_id, spec, c, repeat)
            for c, repeat in zip(
                result.candidates,
                result.repeats or (None,) * len(result.candidates),
                strict=True,
            )
        ),
        snapshot=snapshot,
    )
