"""The REST API's routers, mounted under ``/api/v1`` by :func:`service.app.create_app`."""

from __future__ import annotations

from fastapi import APIRouter

from service.api import evaluations, ops, studies

API_PREFIX = "/api/v1"

api_router = APIRouter(prefix=API_PREFIX)
api_router.include_router(studies.router)
api_router.include_router(evaluations.router)
api_router.include_router(ops.router)

__all__ = ["API_PREFIX", "api_router"]
