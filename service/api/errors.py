"""Errors of the REST API and the handlers that turn them into 4xx JSON bodies.

Every error answer has the body ``{"error": KIND, "message": TEXT, "problems": [{path,
message}, ...]}`` (:class:`service.schemas.ErrorBody`), so a client can always show the user
what was wrong and where.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.orm.exc import StaleDataError

logger = logging.getLogger(__name__)

#: seconds a client is told to wait before retrying while the database is unreachable
RETRY_AFTER_S = 2


class ApiError(Exception):
    """An error with an HTTP status, a machine-readable kind and a message for a human.

    Args:
        message: what was wrong (and, where it helps, what was expected).
        problems: optional ``(path, message)`` pairs, one per problem.
    """

    status_code = 400
    kind = "invalid_request"

    def __init__(self, message: str, problems: Iterable[tuple[str, str]] = ()) -> None:
        super().__init__(message)
        self.message = message
        self.problems = [(str(path), str(text)) for path, text in problems]


class NotFound(ApiError):
    """The study or evaluation named in the path does not exist."""

    status_code = 404
    kind = "not_found"


class Conflict(ApiError):
    """The request contradicts what is stored (e.g. a second result for one evaluation)."""

    status_code = 409
    kind = "conflict"


class InvalidState(ApiError):
    """The target exists but is not in a state that allows the request."""

    status_code = 409
    kind = "invalid_state"


class InvalidRequest(ApiError):
    """The request body or parameters cannot be used."""

    status_code = 422
    kind = "invalid_request"


class Unauthorized(ApiError):
    """No API key, or one that is unknown or revoked."""

    status_code = 401
    kind = "unauthorized"


class Forbidden(ApiError):
    """The key is valid but its scope does not allow this request."""

    status_code = 403
    kind = "forbidden"


class PayloadTooLarge(ApiError):
    """The body, or a part of it, is over its size limit."""

    status_code = 413
    kind = "too_large"


class UnsupportedMediaType(ApiError):
    """The body's Content-Type is not one the endpoint reads."""

    status_code = 415
    kind = "unsupported_media_type"


def error_body(kind: str, message: str, problems: Iterable[tuple[str, str]] = ()) -> dict:
    """The JSON error body (see :class:`service.schemas.ErrorBody`)."""
    return {
        "error": kind,
        "message": message,
        "problems": [{"path": path, "message": text} for path, text in problems],
    }


def _loc_path(loc: Iterable[Any]) -> str:
    parts = [str(p) for p in loc if p not in ("body",)]
    return ".".join(parts) or "body"


def _problems_from_pydantic(errors: Iterable[dict[str, Any]]) -> list[tuple[str, str]]:
    problems = []
    for err in errors:
        message = str(err.get("msg", "invalid"))
        if message.startswith("Value error, "):
            message = message[len("Value error, ") :]
        problems.append((_loc_path(err.get("loc", ())), message))
    return problems


def _summary(prefix: str, problems: list[tuple[str, str]]) -> str:
    shown = "; ".join(f"{path}: {text}" for path, text in problems[:5])
    more = f" (and {len(problems) - 5} more)" if len(problems) > 5 else ""
    return f"{prefix}: {shown}{more}" if shown else prefix


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers that map exceptions to JSON error answers on ``app``."""
    from service import evaluations, scheduler
    from service.spec import SpecError

    evaluation_kinds: dict[type[Exception], str] = {
        evaluations.EvaluationNotFound: "not_found",
        evaluations.ResultAlreadyRecorded: "conflict",
        evaluations.EvaluationNotRunning: "invalid_state",
        evaluations.LeaseNotHeld: "invalid_state",
        evaluations.InvalidResult: "invalid_result",
    }

    @app.exception_handler(scheduler.StudyNotFound)
    async def _study_not_found(_: Request, exc: scheduler.StudyNotFound) -> JSONResponse:
        return JSONResponse(
            error_body("not_found", str(exc), [("study_id", "unknown study")]), status_code=404
        )

    @app.exception_handler(scheduler.StudyStateError)
    async def _study_state(_: Request, exc: scheduler.StudyStateError) -> JSONResponse:
        return JSONResponse(error_body("invalid_state", str(exc)), status_code=409)

    @app.exception_handler(scheduler.DocumentError)
    async def _document(_: Request, exc: scheduler.DocumentError) -> JSONResponse:
        problems = exc.problems
        return JSONResponse(
            error_body("invalid_request", _summary("invalid study document", problems), problems),
            status_code=422,
        )

    @app.exception_handler(evaluations.EvaluationError)
    async def _evaluation_error(_: Request, exc: evaluations.EvaluationError) -> JSONResponse:
        kind = evaluation_kinds.get(type(exc), "conflict")
        return JSONResponse(error_body(kind, str(exc)), status_code=exc.http_status)

    @app.exception_handler(ApiError)
    async def _api_error(_: Request, exc: ApiError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status_code == 401 else None
        return JSONResponse(
            error_body(exc.kind, exc.message, exc.problems),
            status_code=exc.status_code,
            headers=headers,
        )

    @app.exception_handler(SpecError)
    async def _spec_error(_: Request, exc: SpecError) -> JSONResponse:
        problems = [(f"spec.{path}" if path else "spec", text) for path, text in exc.problems]
        return JSONResponse(
            error_body("invalid_spec", _summary("invalid study spec", problems), problems),
            status_code=422,
        )

    @app.exception_handler(RequestValidationError)
    async def _request_validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        problems = _problems_from_pydantic(exc.errors())
        return JSONResponse(
            error_body("invalid_request", _summary("invalid request", problems), problems),
            status_code=422,
        )

    @app.exception_handler(ValidationError)
    async def _validation(_: Request, exc: ValidationError) -> JSONResponse:
        problems = _problems_from_pydantic(exc.errors())
        return JSONResponse(
            error_body("invalid_request", _summary("invalid request", problems), problems),
            status_code=422,
        )

    async def _unavailable(_: Request, exc: Exception) -> JSONResponse:
        return JSONResponse(
            error_body(
                "unavailable",
                "the database is unreachable right now; nothing was changed: retry in "
                f"{RETRY_AFTER_S} s",
            ),
            status_code=503,
            headers={"Retry-After": str(RETRY_AFTER_S)},
        )

    # A lost or refused connection (a database restarting, a network cut): the request's
    # transaction was rolled back, so the client may simply retry.
    app.add_exception_handler(OperationalError, _unavailable)
    app.add_exception_handler(InterfaceError, _unavailable)

    @app.exception_handler(DBAPIError)
    async def _dbapi(request: Request, exc: DBAPIError) -> JSONResponse:
        if exc.connection_invalidated:
            return await _unavailable(request, exc)
        return await _internal(request, exc)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        # A bug: logged with its traceback; the client gets the error body it always gets.
        logger.error("%s %s failed", request.method, request.url.path, exc_info=exc)
        return JSONResponse(
            error_body("internal", "internal error: the server logged it; nothing was changed"),
            status_code=500,
        )

    @app.exception_handler(StaleDataError)
    async def _stale(_: Request, exc: StaleDataError) -> JSONResponse:
        return JSONResponse(
            error_body(
                "conflict",
                "the study was changed by another request at the same time; retry the request",
            ),
            status_code=409,
        )
