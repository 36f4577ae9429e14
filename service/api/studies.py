"""``/studies``: create, list, inspect, pause/resume/cancel, delete and export studies."""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Path, Query, Request, Response
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service import loop, scheduler
from service.api.deps import (
    ReaderDep,
    ReadSessionDep,
    SessionDep,
    SettingsDep,
    UserDep,
    after_commit,
)
from service.api.enqueue import enqueue_advance, enqueue_evaluations
from service.api.errors import (
    InvalidRequest,
    InvalidState,
    NotFound,
    PayloadTooLarge,
    UnsupportedMediaType,
)
from service.api.views import evaluation_out, export_csv, export_json, study_detail, study_summary
from service.auth import Principal
from service.models import Evaluation, Study, StudyStatus, SurrogateSnapshot
from service.scheduler.planning import load_records
from service.schemas import ErrorBody, EvaluationOut, Recommendation, StudyDetail, StudySummary
from service.schemas.transfer import StudyDocument
from service.spec import SpecError, StudySpec, load_spec, parse_yaml, parsed_spec

router = APIRouter(prefix="/studies", tags=["studies"])

#: ids are 64-bit signed integers in the database: anything larger names no row
MAX_ID = 2**63 - 1
StudyId = Annotated[int, Path(ge=1, le=MAX_ID, description="the study's id")]

_ERRORS = {
    401: {"model": ErrorBody, "description": "no valid API key"},
    403: {"model": ErrorBody, "description": "the key's scope does not allow this"},
    404: {"model": ErrorBody, "description": "no such study (or not one of yours)"},
    409: {"model": ErrorBody, "description": "the study's state does not allow this"},
    422: {"model": ErrorBody, "description": "invalid input"},
}
_YAML_TYPES = ("application/yaml", "application/x-yaml", "text/yaml", "text/x-yaml")


async def read_spec(request: Request) -> StudySpec:
    """The request body as a validated study spec (JSON, or YAML by its Content-Type).

    Raises:
        SpecError: the body is not a valid spec (one problem per path).
        InvalidRequest: the body is empty, too large, or of an unsupported content type.
    """
    content_type = request.headers.get("content-type", "application/json").split(";")[0].strip()
    body = await request.body()
    if not body.strip():
        raise InvalidRequest(
            "empty request body: send the study spec as JSON (Content-Type: application/json) "
            "or YAML (Content-Type: application/yaml)",
            [("body", "required")],
        )
    limit = request.app.state.settings.max_body_bytes
    if len(body) > limit:  # the body-size middleware stops most before they are read
        raise PayloadTooLarge(f"study spec is {len(body)} bytes, over the {limit} limit")
    text = body.decode("utf-8", errors="replace")
    if content_type in _YAML_TYPES:
        # Parsed here, not by load_spec: a one-line body must never be taken for a file path.
        return _spec_from_data(parse_yaml(text))
    if content_type != "application/json":
        raise UnsupportedMediaType(
            f"unsupported Content-Type {content_type!r}: expected application/json or "
            "application/yaml",
            [("headers.content-type", "expected application/json or application/yaml")],
        )
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidRequest(
            f"body is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
            [("body", exc.msg)],
        ) from None
    return _spec_from_data(data)


def _spec_from_data(data: object) -> StudySpec:
    # Only a mapping goes to load_spec: a bare string there would be read as a file path.
    if not isinstance(data, dict):
        raise SpecError([("", f"expected a mapping of study fields, got {type(data).__name__}")])
    return load_spec(data)


SpecBody = Annotated[StudySpec, Depends(read_spec)]


def visible(study: Study, principal: Principal) -> bool:
    """Whether ``principal`` may see ``study``: an admin sees every study, any other key
    those of its owner."""
    return principal.is_admin or study.owner == principal.owner


def find_study(session: Session, study_id: int, principal: Principal) -> Study:
    """The study with this id, or a 404 naming it: also for another user's study, which
    must not even be known to exist."""
    study = session.get(Study, study_id)
    if study is None or not visible(study, principal):
        raise NotFound(f"study {study_id} does not exist", [("study_id", "unknown study")])
    return study


def get_study(session: SessionDep, study_id: StudyId, principal: UserDep) -> Study:
    """The study with this id (in the request's read-write session), or a 404 naming it."""
    return find_study(session, study_id, principal)


def read_only_study(session: ReadSessionDep, study_id: StudyId, principal: UserDep) -> Study:
    """The study with this id (in the request's read-only session), or a 404 naming it."""
    return find_study(session, study_id, principal)


StudyDep = Annotated[Study, Depends(get_study)]
#: ``?owner=``: whose a new study is (admin keys only; see :func:`_owner`)
OwnerQuery = Annotated[
    str | None,
    Query(min_length=1, max_length=200, description="admin keys only: on whose behalf"),
]
ReadStudyDep = Annotated[Study, Depends(read_only_study)]


def _evaluations(session: Session, study_id: int, after: int = 0) -> list[Evaluation]:
    return list(
        session.scalars(
            select(Evaluation)
            .where(Evaluation.study_id == study_id, Evaluation.id > after)
            .order_by(Evaluation.id)
        )
    )


def _detail(session: Session, study: Study) -> StudyDetail:
    return study_detail(study, _evaluations(session, study.id))


@router.post(
    "",
    status_code=201,
    response_model=StudyDetail,
    responses=_ERRORS,
    openapi_extra={
        "requestBody": {
            "required": True,
            "description": "the study spec (see service/spec.py), as JSON or YAML",
            "content": {
                "application/json": {"schema": {"$ref": "#/components/schemas/StudySpec"}},
                "application/yaml": {"schema": {"type": "string"}},
            },
        }
    },
)
def create_study(
    principal: UserDep,  # first: a request without a valid key has its body never read
    spec: SpecBody,
    session: SessionDep,
    settings: SettingsDep,
    owner: OwnerQuery = None,
) -> StudyDetail:
    """Create a study (owned by the key's user) and queue its initial design; later
    proposals happen in the workers."""
    study = scheduler.create_study(session, spec, owner=_owner(principal, owner))
    ids = scheduler.start_study(session, study)
    after_commit(session, lambda: enqueue_evaluations(ids, settings.database_url))
    return _detail(session, study)


def _owner(principal: Principal, owner: str | None) -> str | None:
    """Whose a new study is: the key's user, or for an admin key whoever it names."""
    if owner is not None and not principal.is_admin and owner != principal.owner:
        raise InvalidRequest(
            f"owner={owner!r}: a {principal.scope} key creates studies of its own user "
            f"({principal.owner!r}) only",
            [("owner", f"expected {principal.owner!r} or nothing")],
        )
    return owner or principal.owner


@router.post("/import", status_code=201, response_model=StudyDetail, responses=_ERRORS)
def import_study(
    principal: UserDep,
    document: StudyDocument,
    session: SessionDep,
    owner: OwnerQuery = None,
) -> StudyDetail:
    """Import a study from the document that ``GET /studies/{id}/export?format=json`` wrote
    (here or on another deployment): a new study with the same spec, seed, evaluations and
    engine state, so that it goes on as the original would have. An unfinished study comes
    back ``paused``, its in-flight evaluations queued again: ``POST .../resume`` runs it."""
    study = scheduler.import_study(session, document, owner=_owner(principal, owner))
    return _detail(session, study)


@router.get("", response_model=list[StudySummary])
def list_studies(
    session: ReadSessionDep,
    principal: UserDep,
    status: StudyStatus | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
) -> list[StudySummary]:
    """Studies, newest first, optionally with one status (a user's key: its own only)."""
    counts = (
        select(Evaluation.study_id, func.count(Evaluation.id).label("n"))
        .group_by(Evaluation.study_id)
        .subquery()
    )
    query = (
        select(Study, func.coalesce(counts.c.n, 0))
        .outerjoin(counts, counts.c.study_id == Study.id)
        .order_by(Study.id.desc())
        .limit(limit)
        .offset(offset)
    )
    if status is not None:
        query = query.where(Study.status == status)
    if not principal.is_admin:
        query = query.where(Study.owner == principal.owner)
    return [study_summary(study, n) for study, n in session.execute(query)]


@router.get("/{study_id}", response_model=StudyDetail, responses=_ERRORS)
def read_study(study_id: StudyId, session: ReadSessionDep, principal: ReaderDep) -> StudyDetail:
    """Status, best yaw and efficiency, gain, counts and cost per fidelity, convergence.

    Also for a worker key of the study's owner: an external evaluator reads the spec it
    computes and whether the study still runs.
    """
    return _detail(session, find_study(session, study_id, principal))


@router.post("/{study_id}/pause", response_model=StudyDetail, responses=_ERRORS)
def pause_study(study: StudyDep, session: SessionDep) -> StudyDetail:
    """Pause: evaluations in flight finish and are kept; nothing new is claimed or proposed."""
    scheduler.pause_study(session, study.id)
    return _detail(session, study)


@router.post("/{study_id}/resume", response_model=StudyDetail, responses=_ERRORS)
def resume_study(study: StudyDep, session: SessionDep, settings: SettingsDep) -> StudyDetail:
    """Resume a paused study where it stopped: its queued evaluations are sent again."""
    ids, study_id = scheduler.resume_study(session, study.id), study.id
    after_commit(session, lambda: enqueue_evaluations(ids, settings.database_url))
    after_commit(session, lambda: enqueue_advance(study_id))
    return _detail(session, study)


@router.post("/{study_id}/cancel", response_model=StudyDetail, responses=_ERRORS)
def cancel_study(study: StudyDep, session: SessionDep) -> StudyDetail:
    """Cancel for good: queued evaluations are dropped, results in flight are still kept."""
    scheduler.cancel_study(session, study.id)
    return _detail(session, study)


@router.delete("/{study_id}", status_code=204, responses=_ERRORS)
def delete_study(study: StudyDep, session: SessionDep) -> Response:
    """Delete a study with its evaluations and snapshots (a running one must be paused or
    cancelled first, so that no worker is still computing for it)."""
    if study.status == StudyStatus.RUNNING:
        raise InvalidState(
            f"study {study.id} is running; cancel it first (POST /api/v1/studies/{study.id}"
            "/cancel), then delete it"
        )
    session.delete(study)
    return Response(status_code=204)


@router.get("/{study_id}/evaluations", response_model=list[EvaluationOut], responses=_ERRORS)
def list_evaluations(
    study: ReadStudyDep,
    session: ReadSessionDep,
    after: Annotated[
        int, Query(ge=0, le=MAX_ID, description="only evaluations with a larger id")
    ] = 0,
) -> list[EvaluationOut]:
    """The study's evaluations with an id above ``after``, in id order (incremental polling)."""
    return [evaluation_out(e, study) for e in _evaluations(session, study.id, after)]


@router.get("/{study_id}/recommendation", response_model=Recommendation | None, responses=_ERRORS)
def recommend(study: ReadStudyDep, session: ReadSessionDep) -> Recommendation | None:
    """The yaw set to use (``service.loop.recommend``): where the highest fidelity is noisy
    (an LES), the evaluated point the study's surrogate ranks highest, with its posterior
    efficiency and std, beside the largest observation; else the best observation. ``null``
    before the baseline and one highest-fidelity result. Fits the surrogate (seconds)."""
    pick = recommendation_of(session, study)
    return None if pick is None else Recommendation(**pick)


def recommendation_of(session: Session, study: Study) -> dict[str, Any] | None:
    """``service.loop.recommend`` on the study's evaluations, warm-started from its last
    surrogate snapshot (what the endpoint and the dashboard show)."""
    last = session.scalars(
        select(SurrogateSnapshot.state)
        .where(SurrogateSnapshot.study_id == study.id)
        .order_by(SurrogateSnapshot.iteration.desc())
        .limit(1)
    ).first()
    records = load_records(session, study.id)
    return loop.recommend(parsed_spec(study.spec), records, last, seed=study.seed)


@router.get("/{study_id}/export", responses={**_ERRORS, 200: {"content": {"text/csv": {}}}})
def export_study(
    study: ReadStudyDep,
    session: ReadSessionDep,
    format: Literal["csv", "json"] = "json",
) -> Response:
    """Every evaluation of the study, as CSV (one row each) or JSON: the summary, every
    evaluation with its noise and cost, and the engine's last state, which
    ``POST /studies/import`` reads back."""
    evaluations = _evaluations(session, study.id)
    if format == "csv":
        return Response(
            export_csv(study, evaluations),
            media_type="text/csv",
            headers={"Content-Disposition": f'attachment; filename="study-{study.id}.csv"'},
        )
    last = session.scalars(
        select(SurrogateSnapshot)
        .where(SurrogateSnapshot.study_id == study.id)
        .order_by(SurrogateSnapshot.iteration.desc())
        .limit(1)
    ).first()
    return Response(export_json(study, evaluations, last), media_type="application/json")
