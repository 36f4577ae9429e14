"""Operations: ``/healthz`` for load balancers and ``/metrics`` for Prometheus."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse, PlainTextResponse
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from sqlalchemy import func, select, text
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from service.api.deps import AdminDep, ReadSessionDep
from service.models import Evaluation, EvaluationStatus, Study, StudyStatus

router = APIRouter(tags=["operations"])

PROMETHEUS_CONTENT_TYPE = CONTENT_TYPE_LATEST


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


def render_metrics(session: Session) -> str:
    """The Prometheus text exposition of studies, evaluations and queues (read per scrape
    from the database, the source of truth; ``prometheus_client`` writes the format)."""
    by_status = dict(
        session.execute(select(Study.status, func.count()).group_by(Study.status)).tuples().all()
    )
    studies = GaugeMetricFamily("mfbo_studies", "Studies by status.", labels=["status"])
    for status in StudyStatus:
        studies.add_metric([status.value], by_status.get(status, 0))

    rows = session.execute(
        select(
            Evaluation.fidelity,
            Evaluation.status,
            func.count(),
            func.coalesce(func.sum(Evaluation.core_seconds), 0.0),
            func.coalesce(func.sum(Evaluation.wall_time), 0.0),
        ).group_by(Evaluation.fidelity, Evaluation.status)
    ).all()
    evaluations = GaugeMetricFamily(
        "mfbo_evaluations", "Evaluations by fidelity and status.", labels=["fidelity", "status"]
    )
    cost: dict[str, list[float]] = {}
    for fidelity, status, n, core_s, wall_s in rows:
        evaluations.add_metric([fidelity, str(status)], n)
        totals = cost.setdefault(fidelity, [0.0, 0.0])
        totals[0] += core_s
        totals[1] += wall_s
    core = CounterMetricFamily(
        "mfbo_evaluation_core_seconds",
        "Cost of finished evaluations by fidelity [core s].",
        labels=["fidelity"],
    )
    wall = CounterMetricFamily(
        "mfbo_evaluation_wall_seconds",
        "Wall time of finished evaluations by fidelity [s].",
        labels=["fidelity"],
    )
    for fidelity, (core_s, wall_s) in sorted(cost.items()):
        core.add_metric([fidelity], core_s)
        wall.add_metric([fidelity], wall_s)

    depth = session.execute(
        select(Evaluation.evaluator, func.count())
        .join(Study, Study.id == Evaluation.study_id)
        .where(Evaluation.status == EvaluationStatus.QUEUED, Study.status == StudyStatus.RUNNING)
        .group_by(Evaluation.evaluator)
    ).all()
    queue = GaugeMetricFamily(
        "mfbo_queue_depth",
        "Queued evaluations of running studies, by evaluator (floris, les, external).",
        labels=["evaluator"],
    )
    for evaluator, n in sorted(depth):
        queue.add_metric([evaluator], n)

    registry = CollectorRegistry(auto_describe=False)
    registry.register(_Families([studies, evaluations, core, wall, queue]))
    return generate_latest(registry).decode()


class _Families:
    """A collector of metric families computed once (one scrape's)."""

    def __init__(self, families: list[Metric]) -> None:
        self.families = families

    def collect(self) -> list[Metric]:
        return self.families


@router.get("/metrics", response_class=PlainTextResponse)
def metrics(session: ReadSessionDep, _: AdminDep) -> PlainTextResponse:
    """Prometheus metrics: studies by status, evaluations by fidelity/status, queue depth
    (an admin key: scrape with ``authorization: Bearer <key>``)."""
    return PlainTextResponse(render_metrics(session), media_type=PROMETHEUS_CONTENT_TYPE)
