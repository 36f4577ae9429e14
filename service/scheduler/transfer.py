"""Import a study from its exported document (``service.schemas.transfer``).

The imported study is a new study of the importing user with the document's spec and seed
and every evaluation in the document's order, so the one BO loop sees the same records and,
with the engine's last warm-start state, proposes what the original would have proposed
next. What was in flight where it was exported (queued or running) comes back queued, to be
computed again here, unless it repeats a succeeded evaluation of the document, or its mirror
image (``loop.repeat_of``): then it comes back as that repeat, succeeded with its result, as
the scheduler would have written it (an LES run on the same inflow would only give that
result again). An unfinished study comes back ``paused``: resuming it is a separate,
deliberate step, so an import never starts LES runs on its own. A finished one keeps its
final status, as an archive.
"""

from __future__ import annotations

import math
from typing import Any

from sqlalchemy import insert
from sqlalchemy.orm import Session

from service import loop
from service.engine.records import Candidate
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
from service.schemas.transfer import ImportedEvaluation, StudyDocument
from service.spec import SpecError, StudySpec, load_spec

from .errors import DocumentError
from .persistence import insert_evaluations
from .planning import best_columns

FINAL = {"completed", "failed", "cancelled"}


def import_study(session: Session, document: StudyDocument, owner: str | None) -> Study:
    """Add the document's study for ``owner``; flushes, the caller commits.

    Nothing is queued on the broker: a paused study's queued evaluations are sent when it is
    resumed.

    Raises:
        DocumentError: the spec is invalid, or an evaluation does not fit it (every problem
            is listed, nothing is written).
    """
    try:
        spec = load_spec(document.study.spec)
    except SpecError as exc:
        raise DocumentError(
            [(f"study.spec.{path}" if path else "study.spec", text) for path, text in exc.problems]
        ) from exc
    problems: list[tuple[str, str]] = []
    order = sorted(range(len(document.evaluations)), key=lambda i: document.evaluations[i].id)
    seen: set[int] = set()
    for i in order:
        evaluation = document.evaluations[i]
        if evaluation.id in seen:
            problems.append((f"evaluations.{i}.id", f"id {evaluation.id} appears twice"))
        seen.add(evaluation.id)
        problems.extend(_evaluation_problems(spec, evaluation, f"evaluations.{i}"))
    seed = spec.seed if document.study.seed is None else document.study.seed
    if document.engine is not None:
        problems.extend(_state_problems(spec, seed, document.engine.state))
    if problems:
        raise DocumentError(problems)

    final = document.study.status in FINAL
    study = Study(
        name=document.study.name,
        spec=spec.model_dump(mode="json"),
        seed=int(seed),
        mode=StudyMode(spec.optimizer.mode),
        owner=owner,
        status=StudyStatus(document.study.status) if final else StudyStatus.PAUSED,
        stop_reason=document.study.stop_reason if final else None,
        converged=document.study.converged if final else None,
    )
    session.add(study)
    session.flush()
    rows = [_row(study.id, spec, document.evaluations[i]) for i in order]
    if rows:
        session.execute(insert(Evaluation), rows)
    elif not final:  # exported before it started: its initial design, queued for the resume
        insert_evaluations(session, study.id, spec, loop.initial_design(spec, seed=seed), utcnow())
    _take_repeats(spec, study.evaluations)
    records = [loop.Record.of_row(e) for e in study.evaluations]
    summary = loop.summarize(spec, records)
    for column, value in best_columns(summary).items():
        setattr(study, column, value)
    if document.engine is not None:
        session.add(
            SurrogateSnapshot(
                study_id=study.id,
                iteration=document.engine.iteration,
                state=document.engine.state,
                best_yaw=summary.best_yaw,
                best_power=summary.best.farm_power if summary.best is not None else None,
                best_efficiency=summary.best_efficiency,
                counts=summary.counts,
            )
        )
    session.flush()
    return study


def _take_repeats(spec: StudySpec, evaluations: list[Evaluation]) -> None:
    """Write each queued evaluation that repeats an earlier succeeded one (``loop.repeat_of``,
    the evaluations in id order) as that repeat: succeeded at once, its result, no worker."""
    now = utcnow()
    records: list[loop.Record] = []
    for e in sorted(evaluations, key=lambda e: e.id):
        if e.status == EvaluationStatus.QUEUED:
            candidate = Candidate(x=tuple(e.x), fidelity=e.fidelity_index, source=str(e.source))
            earlier = loop.repeat_of(spec, records, candidate)
            if earlier is not None:
                copied = loop.repeat_result(earlier)
                e.status = EvaluationStatus.SUCCEEDED
                e.farm_power, e.turbine_powers = copied["farm_power"], copied["turbine_powers"]
                e.extra = copied["extra"]
                e.started_at = e.finished_at = now
        records.append(loop.Record.of_row(e))


def _evaluation_problems(
    spec: StudySpec, evaluation: ImportedEvaluation, where: str
) -> list[tuple[str, str]]:
    names = [f.name for f in spec.fidelities]
    problems: list[tuple[str, str]] = []
    if evaluation.fidelity not in names:
        problems.append((f"{where}.fidelity", f"{evaluation.fidelity!r} is not one of {names}"))
    elif names.index(evaluation.fidelity) != evaluation.fidelity_index:
        problems.append(
            (
                f"{where}.fidelity_index",
                f"{evaluation.fidelity!r} is fidelity {names.index(evaluation.fidelity)} of "
                f"the spec, not {evaluation.fidelity_index}",
            )
        )
    if len(evaluation.x) != spec.dim:
        problems.append(
            (f"{where}.x", f"{len(evaluation.x)} yaw angles; the spec controls {spec.dim}")
        )
    if evaluation.status == "succeeded":
        powers = evaluation.turbine_powers
        if evaluation.farm_power is None or powers is None:
            problems.append((where, "a succeeded evaluation needs farm_power and turbine_powers"))
        elif len(powers) != spec.n_turbines:
            problems.append(
                (
                    f"{where}.turbine_powers",
                    f"{len(powers)} powers; the farm has {spec.n_turbines} turbines",
                )
            )
    noise = loop.observation_noise(evaluation.extra)
    if evaluation.extra and noise is None:
        for key in loop.NOISE_KEYS:
            value = evaluation.extra.get(key)
            if value is not None and not (
                isinstance(value, int | float) and math.isfinite(value) and value >= 0
            ):
                problems.append((f"{where}.extra.{key}", "must be a finite number >= 0 [W]"))
    return problems


def _state_problems(spec: StudySpec, seed: int, state: dict[str, Any]) -> list[tuple[str, str]]:
    try:
        loop.check_state(spec, seed, state)
    except ValueError as exc:
        return [("engine.state", str(exc))]
    return []


def _row(study_id: int, spec: StudySpec, evaluation: ImportedEvaluation) -> dict[str, Any]:
    fidelity = spec.fidelities[evaluation.fidelity_index]
    done = evaluation.status in ("succeeded", "failed")
    now = utcnow()
    return {
        "study_id": study_id,
        "fidelity": fidelity.name,
        "fidelity_index": evaluation.fidelity_index,
        "evaluator": fidelity.evaluator,
        "x": [float(v) for v in evaluation.x],
        "yaw": [float(v) for v in spec.full_yaw(evaluation.x)],
        "source": EvaluationSource(evaluation.source),
        "acquisition": evaluation.acquisition,
        "status": EvaluationStatus(evaluation.status) if done else EvaluationStatus.QUEUED,
        "attempts": evaluation.attempts if done else 0,
        "queued_at": now,
        "turbine_powers": evaluation.turbine_powers if evaluation.status == "succeeded" else None,
        "farm_power": evaluation.farm_power if evaluation.status == "succeeded" else None,
        "wall_time": evaluation.wall_time if done else None,
        "core_seconds": evaluation.core_seconds if done else None,
        "extra": evaluation.extra if done else None,
        "error": evaluation.error if evaluation.status == "failed" else None,
        "created_at": evaluation.created_at or now,
        "finished_at": (evaluation.finished_at or now) if done else None,
    }
