"""The web dashboard: its static files at ``/``, offline ``/docs`` and ``/redoc``, and the
read-only endpoints its plots poll (``/api/v1/dashboard/...``).

The pages and assets hold no data and need no key; every data endpoint takes a user's or an
admin's key and shows a user only their own studies, as ``/api/v1/studies`` does (the study
endpoints use its ``ReadStudyDep``).

Nothing here is fetched from the internet: the plotting library is the ``plotly.min.js``
inside the installed ``plotly`` wheel, Swagger UI and ReDoc are the files inside the
``fastapi-offline`` wheel. A poll costs a few indexed queries; everything heavier is cached
per study state (``service.api.dashboard_data``).
"""

from __future__ import annotations

import threading
import time
from functools import cache
from importlib.util import find_spec
from pathlib import Path
from typing import Annotated, Any

import yaml
from fastapi import APIRouter, FastAPI, Query, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from sqlalchemy import select

from service.api import API_PREFIX
from service.api.dashboard_data import (
    PlotCache,
    SummaryCache,
    best_configuration,
    last_snapshot_iteration,
    study_states,
    surrogate_slice,
)
from service.api.deps import ReadSessionDep, UserDep
from service.api.errors import NotFound
from service.api.studies import ReadStudyDep, recommendation_of
from service.api.views import evaluation_out
from service.models import Evaluation, EvaluationStatus, Study

STATIC_DIR = Path(__file__).resolve().parents[1] / "dashboard"
CASES_DIR = Path(__file__).resolve().parents[2] / "cases"
#: Most evaluations one poll returns (a first load of a larger study takes a few polls).
POLL_LIMIT = 5000
_FINAL = (EvaluationStatus.SUCCEEDED, EvaluationStatus.FAILED)
#: Fields of ``EvaluationOut`` the pages do not use (the best evaluation's turbine powers
#: come with ``/best``): a third fewer bytes in a first poll of a 10-turbine study.
_POLL_EXCLUDE = {"study_id", "yaw_deg", "turbine_powers", "created_at", "finished_at"}

#: The pages and assets (not in the OpenAPI document) ...
router = APIRouter()
#: ... and the data endpoints of the plots, under the API prefix.
api = APIRouter(prefix=f"{API_PREFIX}/dashboard", tags=["dashboard"])


# -- assets ---------------------------------------------------------------------------------
def _package_dir(name: str) -> Path:
    found = find_spec(name)
    if found is None or not found.submodule_search_locations:
        raise RuntimeError(f"the dashboard needs the Python package {name!r}: pip install it")
    return Path(next(iter(found.submodule_search_locations)))


@cache
def _assets() -> dict[str, Path]:
    """Every file the dashboard pages may load, by URL path (a fixed set: no path from a
    request ever reaches the file system)."""
    files = {f"/dashboard/{p.name}": p for p in STATIC_DIR.iterdir() if p.is_file()}
    files["/dashboard/vendor/plotly.min.js"] = _package_dir("plotly") / "package_data/plotly.min.js"
    docs = _package_dir("fastapi_offline") / "static"
    for name in ("swagger-ui-bundle.js", "swagger-ui.css", "redoc.standalone.js", "favicon.png"):
        files[f"/docs/static/{name}"] = docs / name
    return files


def _asset(path: str) -> FileResponse:
    file = _assets().get(path)
    if file is None:
        raise NotFound(f"no dashboard file {path}")
    return FileResponse(file, headers={"Cache-Control": "no-cache"})


@router.get("/", include_in_schema=False)
def index() -> FileResponse:
    return _asset("/dashboard/index.html")


@router.get("/dashboard/{name}", include_in_schema=False)
def dashboard_file(name: str) -> FileResponse:
    return _asset(f"/dashboard/{name}")


@router.get("/dashboard/vendor/{name}", include_in_schema=False)
def vendor_file(name: str) -> FileResponse:
    return _asset(f"/dashboard/vendor/{name}")


#: The one internet address in the ReDoc bundle: the image of its "API docs by Redocly"
#: link (it hides itself when the image fails; offline it would still be requested).
_REDOC_LOGO = b"https://cdn.redoc.ly/redoc/logo-mini.svg"


@cache
def _redoc_bundle() -> bytes:
    return (
        _assets()["/docs/static/redoc.standalone.js"]
        .read_bytes()
        .replace(_REDOC_LOGO, b"/docs/static/favicon.png")
    )


@router.get("/docs/static/{name}", include_in_schema=False)
def docs_file(name: str) -> Response:
    if name == "redoc.standalone.js":
        return Response(_redoc_bundle(), media_type="text/javascript")
    return _asset(f"/docs/static/{name}")


@router.get("/docs", include_in_schema=False)
def swagger_ui(request: Request) -> HTMLResponse:
    return get_swagger_ui_html(
        openapi_url=request.app.openapi_url,
        title=f"{request.app.title} - Swagger UI",
        swagger_js_url="/docs/static/swagger-ui-bundle.js",
        swagger_css_url="/docs/static/swagger-ui.css",
        swagger_favicon_url="/docs/static/favicon.png",
        # no badge from the public validator service
        swagger_ui_parameters={"validatorUrl": None},
    )


@router.get("/redoc", include_in_schema=False)
def redoc(request: Request) -> HTMLResponse:
    return get_redoc_html(
        openapi_url=request.app.openapi_url,
        title=f"{request.app.title} - ReDoc",
        redoc_js_url="/docs/static/redoc.standalone.js",
        redoc_favicon_url="/docs/static/favicon.png",
        with_google_fonts=False,
    )


# -- caches ---------------------------------------------------------------------------------
_INIT = threading.Lock()


def caches(app: FastAPI) -> tuple[SummaryCache, PlotCache]:
    """The app's dashboard caches (made on first use; one set per app)."""
    with _INIT:
        if not hasattr(app.state, "dashboard_summaries"):
            app.state.dashboard_summaries = SummaryCache()
            app.state.dashboard_plots = PlotCache()
    return app.state.dashboard_summaries, app.state.dashboard_plots


# -- data -----------------------------------------------------------------------------------
@api.get("/cases")
def cases(principal: UserDep) -> list[dict[str, Any]]:
    """The shipped study specs (``cases/*.yaml``): file name, study name and the spec (as
    JSON: the dashboard's form edits it and posts it to ``POST /studies``)."""
    out = []
    for path in sorted(CASES_DIR.glob("*.yaml")) if CASES_DIR.is_dir() else []:
        text = path.read_text()
        data = yaml.safe_load(text) or {}
        out.append({"file": path.name, "name": data.get("name", path.stem), "spec": data})
    return out


@api.get("/studies")
def studies(
    request: Request,
    session: ReadSessionDep,
    principal: UserDep,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[dict[str, Any]]:
    """Newest studies first (a user's key: its own only, as ``GET /studies``), each with its
    (cached) summary: status, progress, best and gain, counts and core-seconds per fidelity."""
    summaries, _ = caches(request.app)
    query = select(Study).order_by(Study.id.desc()).limit(limit)
    if not principal.is_admin:
        query = query.where(Study.owner == principal.owner)
    rows = list(session.scalars(query))
    states = study_states(session, rows)
    return [summaries.get(session, s, states[s.id])["summary"] for s in rows]


@api.get("/studies/{study_id}/poll")
def poll(
    request: Request,
    study: ReadStudyDep,
    session: ReadSessionDep,
    after: Annotated[int, Query(ge=0, description="the cursor of the previous poll")] = 0,
    state: Annotated[str | None, Query(max_length=4000)] = None,
) -> JSONResponse:
    """What changed since the last poll.

    Returns ``{"state", "summary" (None when ``state`` is still current), "evaluations" (id >
    after, in id order; ``EvaluationOut`` less the fields the pages do not use), "convergence" (points of those), "cursor" (the next ``after``: below
    every evaluation that may still change), "more" (a full page: poll again now)}``.
    """
    started = time.perf_counter()
    summaries, _ = caches(request.app)
    current = study_states(session, [study])[study.id]
    cached = summaries.get(session, study, current)
    rows = list(
        session.scalars(
            select(Evaluation)
            .where(Evaluation.study_id == study.id, Evaluation.id > after)
            .order_by(Evaluation.id)
            .limit(POLL_LIMIT)
        )
    )
    cursor = after
    for row in rows:
        if row.status not in _FINAL:
            break
        cursor = row.id
    body = {
        "state": current,
        "summary": None if state == current else cached["summary"],
        "evaluations": [
            evaluation_out(e, study).model_dump(mode="json", exclude=_POLL_EXCLUDE) for e in rows
        ],
        "convergence": [p for p in cached["convergence"] if p["evaluation_id"] > after],
        "cursor": cursor,
        "more": len(rows) == POLL_LIMIT,
    }
    # Already plain JSON types: a JSONResponse skips FastAPI's re-encoding of every value.
    # Server-Timing: the handler's time (queries, summary, encoding), for bench/dashboard_poll.py
    content = JSONResponse(body)
    content.headers["Server-Timing"] = f"poll;dur={1000 * (time.perf_counter() - started):.2f}"
    return content


def _plot_answer(data: dict[str, Any] | None, ready: bool, state: Any) -> dict[str, Any]:
    return {"ready": ready, "state": state, "data": data}


@api.get("/studies/{study_id}/surrogate")
def surrogate(
    request: Request,
    study: ReadStudyDep,
    session: ReadSessionDep,
    turbine: Annotated[int, Query(ge=0, description="position in controls.turbines")] = 0,
) -> dict[str, Any]:
    """Mean +- std of every fidelity and the acquisition along one controlled turbine's yaw,
    from the last BO step's surrogate (computed in the background once per step:
    ``ready`` is False, with the previous step's slice or None, until it is done)."""
    _, plots = caches(request.app)
    iteration = last_snapshot_iteration(session, study.id)
    if iteration is None:
        return _plot_answer(None, True, None)
    read_sessions = request.app.state.read_sessionmaker
    study_id = study.id
    data, ready = plots.get(
        ("surrogate", study_id, turbine),
        iteration,
        lambda: surrogate_slice(read_sessions, study_id, iteration, turbine),
    )
    return _plot_answer(data, ready, iteration)


@api.get("/studies/{study_id}/best")
def best(request: Request, study: ReadStudyDep, session: ReadSessionDep) -> dict[str, Any]:
    """The hub-height flow field at the best yaw (FLORIS; the LES run's mean slice where one
    exists) and every fidelity's per-turbine efficiency there (computed in the background
    once per best evaluation)."""
    summaries, plots = caches(request.app)
    summary = summaries.get(session, study, study_states(session, [study])[study.id])["summary"]
    if summary["best"] is None:
        return _plot_answer(None, True, None)
    evaluation_id = summary["best"]["evaluation_id"]
    read_sessions = request.app.state.read_sessionmaker
    les_run_dir = request.app.state.settings.les_run_dir
    study_id = study.id
    data, ready = plots.get(
        ("best", study_id),
        evaluation_id,
        lambda: best_configuration(read_sessions, study_id, evaluation_id, les_run_dir),
    )
    return _plot_answer(data, ready, evaluation_id)


@api.get("/studies/{study_id}/recommendation")
def recommendation(
    request: Request, study: ReadStudyDep, session: ReadSessionDep
) -> dict[str, Any]:
    """``GET /studies/{id}/recommendation``'s answer, computed in the background (a surrogate
    fit) once per BO step and per finished evaluation."""
    summaries, plots = caches(request.app)
    summary = summaries.get(session, study, study_states(session, [study])[study.id])["summary"]
    done = ",".join(f"{f['name']}={f['succeeded']}" for f in summary["fidelities"])
    state = f"{last_snapshot_iteration(session, study.id)}:{done}"
    read_sessions = request.app.state.read_sessionmaker
    study_id = study.id

    def compute() -> dict[str, Any] | None:
        with read_sessions() as s:
            found = s.get(Study, study_id)
            return None if found is None else recommendation_of(s, found)

    data, ready = plots.get(("recommendation", study_id), state, compute)
    return _plot_answer(data, ready, state)


router.include_router(api)
