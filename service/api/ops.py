"""Operations: ``/healthz`` for load balancers and ``/metrics`` for Prometheus."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse, PlainTextResponse
from sqlalchemy import func, select, text
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from service.api.deps import ReadSessionDep
from service.models import Evaluation, EvaluationStatus, Study, StudyStatus

router = APIRouter(tags=["operations"])

PROMETHEUS_CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


@router.get("/healthz")
def healthz(request: Request) -> Response:
    """200 when the database answers (503 otherwise), with the backend in use."""
    backend = request.app.state.settings.database_url.split(":", 1)[0].split("+", 1)[0]
    try:
        with request.app.state.read_sessionmaker() as session:
            session.execute(text("SELECT 1"))
    except SQLAlchemyError as exc:
        return JSONResponse(
            {"status": "unavailable", "database": backend, "message": f"database error: {exc}"},
            status_code=503,
        )
    return JSONResponse({"status": "ok", "database": backend})


def _labels(**labels: str) -> str:
    inner = ",".join(
        f'{key}="{value.replace(chr(92), chr(92) * 2).replace(chr(34), chr(92) + chr(34))}"'
        for key, value in labels.items()
    )
    return "{" + inner + "}"


def render_metrics(session: Session) -> str:
    """The Prometheus text exposition (format 0.0.4) of studies, evaluations and queues."""
    lines: list[str] = []

    def family(name: str, kind: str, doc: str, samples: list[tuple[dict[str, str], float]]):
        lines.append(f"# HELP {name} {doc}")
        lines.append(f"# TYPE {name} {kind}")
        lines.extend(f"{name}{_labels(**labels)} {value:g}" for labels, value in samples)

    by_status = dict(
        session.execute(select(Study.status, func.count()).group_by(Study.status)).tuples().all()
    )
    family(
        "mfbo_studies",
        "gauge",
        "Studies by status.",
        [({"status": s.value}, by_status.get(s, 0)) for s in StudyStatus],
    )

    rows = session.execute(
        select(
            Evaluation.fidelity,
            Evaluation.status,
            func.count(),
            func.coalesce(func.sum(Evaluation.core_seconds), 0.0),
            func.coalesce(func.sum(Evaluation.wall_time), 0.0),
        ).group_by(Evaluation.fidelity, Evaluation.status)
    ).all()
    family(
        "mfbo_evaluations",
        "gauge",
        "Evaluations by fidelity and status.",
        [({"fidelity": f, "status": str(s)}, n) for f, s, n, _, _ in rows],
    )
    cost: dict[str, list[float]] = {}
    for fidelity, _, _, core_s, wall_s in rows:
        totals = cost.setdefault(fidelity, [0.0, 0.0])
        totals[0] += core_s
        totals[1] += wall_s
    family(
        "mfbo_evaluation_core_seconds_total",
        "counter",
        "Cost of finished evaluations by fidelity [core s].",
        [({"fidelity": f}, c) for f, (c, _) in sorted(cost.items())],
    )
    family(
        "mfbo_evaluation_wall_seconds_total",
        "counter",
        "Wall time of finished evaluations by fidelity [s].",
        [({"fidelity": f}, w) for f, (_, w) in sorted(cost.items())],
    )

    depth = session.execute(
        select(Evaluation.evaluator, func.count())
        .join(Study, Study.id == Evaluation.study_id)
        .where(Evaluation.status == EvaluationStatus.QUEUED, Study.status == StudyStatus.RUNNING)
        .group_by(Evaluation.evaluator)
    ).all()
    family(
        "mfbo_queue_depth",
        "gauge",
        "Queued evaluations of running studies, by evaluator (floris, les, external).",
        [({"evaluator": e}, n) for e, n in sorted(depth)],
    )
    return "\n".join(lines) + "\n"


@router.get("/metrics", response_class=PlainTextResponse)
def metrics(session: ReadSessionDep) -> PlainTextResponse:
    """Prometheus metrics: studies by status, evaluations by fidelity/status, queue depth."""
    return PlainTextResponse(render_metrics(session), media_type=PROMETHEUS_CONTENT_TYPE)
