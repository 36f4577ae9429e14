"""The FastAPI application: ``create_app()`` builds it (``mfbo serve`` runs it under uvicorn).

The app holds no study state of its own: every request reads and writes the database through
one session (see ``service.api.deps``), and wakes workers through the broker after the commit.
"""

from __future__ import annotations

from fastapi import FastAPI

from service.api import API_PREFIX, api_router
from service.api.errors import install_error_handlers
from service.db import get_sessionmaker
from service.settings import Settings, get_settings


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
    )
    app.state.settings = settings
    app.state.sessionmaker = get_sessionmaker(settings.database_url)
    app.include_router(api_router)
    install_error_handlers(app)

    @app.get("/", include_in_schema=False)
    def root() -> dict[str, str]:
        return {"api": API_PREFIX, "openapi": "/openapi.json", "docs": "/docs"}

    return app
