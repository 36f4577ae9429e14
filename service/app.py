"""The FastAPI application: ``create_app()`` builds it (``mfbo serve`` runs it under uvicorn).

The app holds no study state of its own: every request reads and writes the database through
one session (see ``service.api.deps``), and wakes workers through the broker after the commit.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI

from service.api import api_router
from service.api.dashboard import router as dashboard_router
from service.api.errors import install_error_handlers
from service.api.limits import RequestLimits
from service.db import get_sessionmaker
from service.settings import Settings, get_settings
from service.spec import StudySpec


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the API application.

    Args:
        settings: the configuration to use; default :func:`service.settings.get_settings`
            (the environment). The database schema must exist (``mfbo migrate``).

    Returns:
        The FastAPI app: routes under ``/api/v1``, OpenAPI at ``/openapi.json``, docs at
        ``/docs``.
    """
    settings = settings or get_settings()
    app = FastAPI(
        title="windfarm-mfbo",
        summary="Multi-fidelity Bayesian optimisation of wind-farm yaw angles",
        version="0.1.0",
        openapi_url="/openapi.json",
        docs_url=None,  # /docs and /redoc come from local files: service.api.dashboard
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.sessionmaker = get_sessionmaker(settings.database_url)
    app.state.read_sessionmaker = get_sessionmaker(settings.database_url, read_only=True)
    app.state.autocommit_sessionmaker = get_sessionmaker(settings.database_url, autocommit=True)
    app.include_router(api_router)
    app.include_router(dashboard_router)  # the dashboard at /, offline /docs and /redoc
    install_error_handlers(app)
    app.add_middleware(RequestLimits, max_body_bytes=settings.max_body_bytes)

    _document_study_spec(app)

    return app


def _document_study_spec(app: FastAPI) -> None:
    """Put ``StudySpec`` and its parts into the OpenAPI components.

    ``POST /studies`` reads its body itself (JSON or YAML), so FastAPI does not see the model;
    the request body refers to ``#/components/schemas/StudySpec``, added here.
    """
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = build()
            spec = StudySpec.model_json_schema(ref_template="#/components/schemas/{model}")
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            components.update(spec.pop("$defs", {}))
            components["StudySpec"] = spec
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
