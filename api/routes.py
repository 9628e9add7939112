"""An app's routes as its router tries them, and what a route depends on.

FastAPI may include a router lazily (an ``_IncludedRouter`` holding ``original_router``), so
``app.router.routes`` alone misses routes. The app factory (readiness, ``/readyz``), the auth
middleware and the idempotency middleware all need the real list, in the router's order where
the first full match decides.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from fastapi import FastAPI
from fastapi.routing import APIRoute


def flatten(routes: Iterable[Any]) -> list[Any]:
    """Every route in the order the router tries them, into lazily included routers too."""
    out: list[Any] = []
    for route in routes:
        original = getattr(route, "original_router", None)  # FastAPI's lazily included router
        if original is not None:
            out.extend(flatten(original.routes))
        else:
            out.append(route)
    return out


def all_routes(app: FastAPI) -> list[Any]:
    return flatten(app.router.routes)


def api_routes(app: FastAPI) -> list[APIRoute]:
    return [r for r in all_routes(app) if isinstance(r, APIRoute)]


def has_path(app: FastAPI, path: str) -> bool:
    """Whether any route of ``app`` serves ``path``."""
    return any(getattr(r, "path", None) == path for r in all_routes(app))


def dependency_calls(route: APIRoute) -> set[Any]:
    """Every callable ``route`` depends on, through sub-dependencies too."""
    calls: set[Any] = set()
    stack = list(route.dependant.dependencies)
    while stack:
        dep = stack.pop()
        if dep.call is not None:
            calls.add(dep.call)
        stack.extend(dep.dependencies)
    return calls
