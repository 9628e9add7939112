"""Build a FastAPI app from routers with LAQA's shared behaviour (errors, health, CORS)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from contextlib import AbstractAsyncContextManager
from typing import Any

from fastapi import APIRouter, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.routing import APIRoute

from api.errors import install_error_handlers
from services.config import get_settings

VERSION = "0.1.0"


def operation_id(route: APIRoute) -> str:
    """``{tag}-{name}`` operation ids, so generated clients read cleanly."""
    tag = route.tags[0] if route.tags else "default"
    return f"{tag}-{route.name}"


def create_app(
    title: str,
    routers: Sequence[APIRouter],
    *,
    description: str = "",
    lifespan: Callable[[FastAPI], AbstractAsyncContextManager[Any]] | None = None,
) -> FastAPI:
    """One service app: the given routers plus ``/healthz`` and one error shape everywhere."""
    app = FastAPI(
        title=title,
        version=VERSION,
        description=description,
        lifespan=lifespan,
        generate_unique_id_function=operation_id,
    )
    install_error_handlers(app)
    origins = get_settings().cors_origins
    if origins:  # closed by default
        app.add_middleware(
            CORSMiddleware, allow_origins=origins, allow_methods=["*"], allow_headers=["*"]
        )

    health = APIRouter(tags=["health"])

    @health.get("/healthz", summary="Liveness probe")
    def healthz() -> dict[str, str]:
        return {"status": "ok"}

    app.include_router(health)
    for router in routers:
        app.include_router(router)
    return app
