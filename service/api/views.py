"""Turn stored rows into the API's response bodies (pure: no queries, no writes)."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from typing import Any

from service import loop
from service.models import Evaluation, EvaluationStatus, Study, SurrogateSnapshot
from service.schemas import (
    BestPoint,
    ConvergencePoint,
    EvaluationOut,
    FidelityStats,
    StudyDetail,
    StudySummary,
    transfer,
)

#: Columns of the CSV export, in order; per-turbine yaw and power follow as yaw_0.., power_0..
EXPORT_COLUMNS = (
    "id",
    "fidelity",
    "fidelity_index",
    "source",
    "status",
    "farm_power",
    "efficiency",
    "wall_time",
    "core_seconds",
    "attempts",
    "worker",
    "created_at",
    "finished_at",
    "error",
)


def _efficiency(evaluation: Evaluation, baseline_power: float | None, highest: int) -> float | None:
    gain, _ = loop.paired_gain(evaluation.extra)
    return loop.efficiency(
        evaluation.farm_power, evaluation.fidelity_index, baseline_power, highest, gain
    )


def _highest_index(study: Study) -> int:
    return len(study.spec["fidelities"]) - 1


def evaluation_out(evaluation: Evaluation, study: Study | None) -> EvaluationOut:
    """The response body of one evaluation.

    Args:
        study: its study, for the efficiency; None only for an evaluation without a result
            (a claim's answer), whose efficiency is None anyway: no query for the study.
    """
    if study is None and evaluation.farm_power is not None:
        raise ValueError(f"evaluation {evaluation.id} has a result: its study is needed")
    return EvaluationOut(
        id=evaluation.id,
        study_id=evaluation.study_id,
        fidelity=evaluation.fidelity,
        fidelity_index=evaluation.fidelity_index,
        source=str(evaluation.source),
        x=list(evaluation.x),
        yaw_deg=list(evaluation.yaw),
        status=str(evaluation.status),
        attempts=evaluation.attempts or 0,
        worker=evaluation.worker,
        repeat_of=_repeat_of(getattr(evaluation, "extra", None)),
        repeat_mirrored=(getattr(evaluation, "extra", None) or {}).get("repeat_mirrored") is True,
        lease_expires_at=evaluation.lease_expires_at,
        turbine_powers=evaluation.turbine_powers,
        farm_power=evaluation.farm_power,
        efficiency=(
            None
            if study is None
            else _efficiency(evaluation, study.baseline_power, _highest_index(study))
        ),
        wall_time=evaluation.wall_time,
        core_seconds=evaluation.core_seconds,
        error=evaluation.error,
        progress=evaluation.progress,
        created_at=evaluation.created_at,
        finished_at=evaluation.finished_at,
    )


def _repeat_of(extra: dict[str, Any] | None) -> int | None:
    value = (extra or {}).get("repeat_of")
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def study_summary(study: Study, n_evaluations: int) -> StudySummary:
    """One line of the study list."""
    return StudySummary(
        id=study.id,
        name=study.name,
        status=str(study.status),
        owner=study.owner,
        seed=study.seed,
        created_at=study.created_at,
        updated_at=study.updated_at,
        n_evaluations=n_evaluations,
        best_efficiency=study.best_efficiency,
    )


def study_detail(study: Study, evaluations: Sequence[Evaluation]) -> StudyDetail:
    """A study's full state, from its row and all its evaluations (in id order).

    Baseline, best point and gain are :func:`service.loop.summarize`'s, as everywhere.
    """
    from service.spec import parsed_spec

    highest = _highest_index(study)
    records = [loop.Record.of_row(e) for e in evaluations]
    summary = loop.summarize(parsed_spec(study.spec), records)
    stats = {
        f["name"]: {
            "name": f["name"],
            "evaluator": f["evaluator"],
            **{s.value: 0 for s in EvaluationStatus},
            "wall_time": 0.0,
            "core_seconds": 0.0,
        }
        for f in study.spec["fidelities"]
    }
    convergence: list[ConvergencePoint] = []
    running_best: float | None = None
    best: Evaluation | None = None
    digests: dict[str, set[str]] = {name: set() for name in stats}
    for evaluation, record in zip(evaluations, records, strict=True):
        row = stats[evaluation.fidelity]
        row[str(evaluation.status)] += 1
        row["wall_time"] += evaluation.wall_time or 0.0
        row["core_seconds"] += evaluation.core_seconds or 0.0
        digest = (loop.row_extra(evaluation) or {}).get(loop.PRECURSOR_KEY)
        if evaluation.status == EvaluationStatus.SUCCEEDED and isinstance(digest, str):
            digests[evaluation.fidelity].add(digest)
        if summary.best is not None and evaluation.id == summary.best.key:
            best = evaluation
        if evaluation.fidelity_index == highest and evaluation.status == EvaluationStatus.SUCCEEDED:
            eta = summary.efficiency(record, highest)
            if eta is not None:
                running_best = eta if running_best is None else max(running_best, eta)
            convergence.append(
                ConvergencePoint(
                    evaluation_id=evaluation.id,
                    iteration=len(convergence) + 1,
                    efficiency=eta,
                    best_efficiency=running_best,
                )
            )
    best_point = None
    if best is not None:
        best_point = BestPoint(
            evaluation_id=best.id,
            x=list(best.x),
            yaw_deg=list(best.yaw),
            farm_power=summary.best.farm_power,  # on the study's level (loop.on_study_levels)
            efficiency=summary.best_efficiency,
        )
    return StudyDetail(
        **study_summary(study, len(evaluations)).model_dump(),
        spec=study.spec,
        mode=str(study.mode) if study.mode is not None else None,
        best=best_point,
        baseline_power=summary.baseline_power,
        gain_percent=summary.gain_percent,
        fidelities=[
            FidelityStats(**row, precursor_realisations=len(digests[name]) or None)
            for name, row in stats.items()
        ],
        convergence=convergence,
        converged=study.converged,
        stop_reason=study.stop_reason,
    )


def export_json(
    study: Study, evaluations: Sequence[Evaluation], last: SurrogateSnapshot | None = None
) -> str:
    """The whole study as one JSON document (``service.schemas.transfer``): its summary,
    every evaluation with its ``extra`` (the LES noise among it) and acquisition value, and
    the engine's state after the last step (``last``), so that an import goes on exactly."""
    detail = study_detail(study, evaluations)
    payload: dict[str, Any] = {
        "format": transfer.FORMAT,
        "version": transfer.VERSION,
        "study": detail.model_dump(mode="json"),
        "evaluations": [
            {
                **evaluation_out(e, study).model_dump(mode="json"),
                "acquisition": e.acquisition,
                "extra": e.extra,
            }
            for e in evaluations
        ],
        "engine": None if last is None else {"iteration": last.iteration, "state": last.state},
    }
    return json.dumps(payload, indent=2)


def export_csv(study: Study, evaluations: Sequence[Evaluation]) -> str:
    """One CSV row per evaluation: its columns, then ``yaw_i`` [deg] and ``power_i`` [W]."""
    n_turbines = len(study.spec["farm"]["layout_x"])
    header = [
        *EXPORT_COLUMNS,
        *(f"yaw_{i}" for i in range(n_turbines)),
        *(f"power_{i}" for i in range(n_turbines)),
    ]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for evaluation in evaluations:
        row = evaluation_out(evaluation, study).model_dump(mode="json")
        powers = row["turbine_powers"] or [None] * n_turbines
        writer.writerow(
            [
                *("" if row[c] is None else row[c] for c in EXPORT_COLUMNS),
                *row["yaw_deg"],
                *("" if p is None else p for p in powers),
            ]
        )
    return buffer.getvalue()
