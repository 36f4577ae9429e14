"""Evaluations: read one, and the ask/tell endpoints of external evaluators.

An external evaluator (an LES on someone's own cluster) claims the next queued evaluation of
a fidelity with a lease, renews the lease with heartbeats while it computes, and reports a
result or a failure. All of it goes through ``service.evaluations``, the same idempotent path
the Celery workers use: a result is stored once, by the worker that holds the lease.
"""

from __future__ import annotations

from functools import cache
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, Response
from sqlalchemy import bindparam, select
from sqlalchemy.orm import Session, joinedload

from service import evaluations
from service.api.deps import (
    AutocommitSessionDep,
    ReadSessionDep,
    SessionDep,
    SettingsDep,
    UserDep,
    WorkerDep,
    after_commit,
)
from service.api.enqueue import enqueue_advance, enqueue_evaluations
from service.api.errors import InvalidRequest, InvalidState, NotFound, PayloadTooLarge
from service.api.studies import MAX_ID, StudyId, find_study, visible
from service.api.views import evaluation_out
from service.auth import Principal
from service.db import json_dumps
from service.models import Evaluation, EvaluationStatus, StudyStatus
from service.schemas import (
    ClaimRequest,
    ErrorBody,
    EvaluationOut,
    FailureRequest,
    HeartbeatRequest,
    ResultRequest,
)
from service.settings import Settings

router = APIRouter(tags=["evaluations"])

EvaluationId = Annotated[int, Path(ge=1, le=MAX_ID, description="the evaluation's id")]

_ERRORS = {
    401: {"model": ErrorBody, "description": "no valid API key"},
    403: {"model": ErrorBody, "description": "the key's scope does not allow this"},
    404: {"model": ErrorBody, "description": "no such study or evaluation (or not yours)"},
    409: {"model": ErrorBody, "description": "the evaluation's state does not allow this"},
    422: {"model": ErrorBody, "description": "invalid input"},
}


@cache
def _with_study() -> Any:
    # Built once (building and hashing the statement costs more than running it).
    return (
        select(Evaluation)
        .where(Evaluation.id == bindparam("p_id"))
        .options(joinedload(Evaluation.study))
    )


def _find_evaluation(session: Session, evaluation_id: int, principal: Principal) -> Evaluation:
    # With its study in the same query: the answer needs it (efficiency), no lazy load later.
    evaluation = session.scalars(_with_study(), {"p_id": evaluation_id}).first()
    if evaluation is None or not visible(evaluation.study, principal):
        raise NotFound(
            f"evaluation {evaluation_id} does not exist", [("evaluation_id", "unknown evaluation")]
        )
    return evaluation


def get_evaluation(
    session: SessionDep, evaluation_id: EvaluationId, principal: WorkerDep
) -> Evaluation:
    """The evaluation with this id (read-write session), or a 404 naming it."""
    return _find_evaluation(session, evaluation_id, principal)


def read_only_evaluation(
    session: ReadSessionDep, evaluation_id: EvaluationId, principal: UserDep
) -> Evaluation:
    """The evaluation with this id (read-only session), or a 404 naming it."""
    return _find_evaluation(session, evaluation_id, principal)


EvaluationDep = Annotated[Evaluation, Depends(get_evaluation)]


@router.get("/evaluations/{evaluation_id}", response_model=EvaluationOut, responses=_ERRORS)
def read_evaluation(
    evaluation: Annotated[Evaluation, Depends(read_only_evaluation)],
) -> EvaluationOut:
    """One evaluation: yaw, status, lease, powers, cost, error."""
    return evaluation_out(evaluation, evaluation.study)


@router.post(
    "/studies/{study_id}/claims",
    response_model=EvaluationOut,
    status_code=201,
    responses={**_ERRORS, 204: {"description": "nothing of this fidelity is queued right now"}},
)
def claim_evaluation(
    body: ClaimRequest,
    study_id: StudyId,
    session: AutocommitSessionDep,
    principal: WorkerDep,
) -> EvaluationOut | Response:
    """Lease the oldest queued evaluation of one fidelity (204 when none is queued now).

    The claim is tried first, in one statement (it only matches a running study with that
    fidelity); only when it finds nothing is the study read, to tell an unknown study (404),
    an unknown fidelity (422) or a study that is not running (409) from an empty queue (204).
    The lease is held by this key's ``<key name>/<worker>``: no other key can renew it or
    report for it.
    """
    if not principal.is_admin:
        find_study(session, study_id, principal)  # another user's study: 404, nothing claimed
    worker = principal.worker_identity(body.worker)
    evaluation = evaluations.claim_next(
        session, study_id, body.fidelity, worker, body.lease_s, external=True
    )
    if evaluation is not None:
        return evaluation_out(evaluation, None)  # no result yet: no efficiency, no study read
    study = find_study(session, study_id, principal)
    names = [f["name"] for f in study.spec["fidelities"]]
    if body.fidelity not in names:
        raise InvalidRequest(
            f"study {study.id} has no fidelity {body.fidelity!r}; its fidelities are {names}",
            [("fidelity", f"expected one of {names}")],
        )
    if study.status != StudyStatus.RUNNING:
        raise InvalidState(
            f"study {study.id} is {study.status}: only a running study hands out evaluations"
        )
    return Response(status_code=204)


@router.post(
    "/evaluations/{evaluation_id}/heartbeat", response_model=EvaluationOut, responses=_ERRORS
)
def heartbeat(
    body: HeartbeatRequest,
    evaluation: EvaluationDep,
    session: SessionDep,
    settings: SettingsDep,
    principal: WorkerDep,
) -> EvaluationOut:
    """Renew the lease of a running evaluation held by ``worker`` (of this key), and keep
    the progress it reports, if any."""
    if body.progress is not None:
        _check_extra_size("progress", body.progress, settings)
    study = evaluation.study
    worker = principal.worker_identity(body.worker)
    row = evaluations.heartbeat(
        session, evaluation.id, worker, body.lease_s, progress=body.progress
    )
    return evaluation_out(row, study)


def _check_extra_size(name: str, value: dict[str, Any], settings: Settings) -> None:
    """Refuse a JSON body field over ``Settings.max_extra_bytes`` (413)."""
    size = len(json_dumps(value))
    if size > settings.max_extra_bytes:
        raise PayloadTooLarge(
            f"{name} is {size} bytes as JSON, over the {settings.max_extra_bytes} limit "
            "(keep large outputs in files and put their paths here)",
            [(name, "too large")],
        )


@router.post("/evaluations/{evaluation_id}/result", response_model=EvaluationOut, responses=_ERRORS)
def post_result(
    body: ResultRequest,
    evaluation_id: EvaluationId,
    session: AutocommitSessionDep,
    settings: SettingsDep,
    principal: WorkerDep,
) -> EvaluationOut:
    """Store the result of a running evaluation, once; then the study takes its next step."""
    if body.extra is not None:
        _check_extra_size("extra", body.extra, settings)
    # Looked up here rather than by a dependency: one hop to the threadpool less.
    evaluation = _find_evaluation(session, evaluation_id, principal)
    study = evaluation.study  # loaded with it; the UPDATE's RETURNING refreshes only columns
    row = evaluations.record_result(
        session,
        evaluation.id,
        principal.worker_identity(body.worker),
        body.turbine_powers,
        wall_time=body.wall_time,
        core_seconds=body.core_seconds,
        extra=body.extra,
    )
    study_id = row.study_id
    after_commit(session, lambda: enqueue_advance(study_id))
    return evaluation_out(row, study)


@router.post(
    "/evaluations/{evaluation_id}/failure", response_model=EvaluationOut, responses=_ERRORS
)
def post_failure(
    body: FailureRequest,
    evaluation: EvaluationDep,
    session: SessionDep,
    settings: SettingsDep,
    principal: WorkerDep,
) -> EvaluationOut:
    """Report a failed run: it is queued again while attempts are left, else marked failed."""
    study = evaluation.study
    worker = principal.worker_identity(body.worker)
    row = evaluations.record_failure(session, evaluation.id, worker, body.error)
    evaluation_id, study_id = row.id, row.study_id
    if row.status == EvaluationStatus.QUEUED:
        after_commit(session, lambda: enqueue_evaluations([evaluation_id], settings.database_url))
    else:
        after_commit(session, lambda: enqueue_advance(study_id))
    return evaluation_out(row, study)
