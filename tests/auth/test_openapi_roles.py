"""The OpenAPI spec of every service shows how to authenticate and which roles each operation
admits, and what it shows is what the server enforces (tests/auth/test_roles_api.py)."""

from __future__ import annotations

import importlib
from typing import Any

import pytest

from services.auth.roles import ROLES
from tests.auth.test_roles_api import ROUTES

APPS = ("main", "ingestion", "qa", "allocation", "gae", "orchestrator", "dashboard")
PUBLIC = {("get", "/healthz"), ("get", "/readyz")}
ROLE_OF_KEY = {"fleet": "fleet", "robot": "robot", "uav-a": "uav", "uav-b": "uav"}


def _spec(name: str) -> dict[str, Any]:
    return importlib.import_module(f"api.{name}").app.openapi()


def _operations(spec: dict[str, Any]) -> list[tuple[str, str, dict[str, Any]]]:
    return [
        (method, path, op)
        for path, item in spec["paths"].items()
        for method, op in item.items()
        if isinstance(op, dict) and "responses" in op
    ]


@pytest.mark.parametrize("name", APPS)
def test_every_operation_shows_its_roles_and_security(name: str) -> None:
    spec = _spec(name)
    ops = _operations(spec)
    if all((m, p) in PUBLIC for m, p, _ in ops):  # the dashboard alone: its JSON is not listed
        assert name == "dashboard" and all(op["x-roles"] == [] for _, _, op in ops)
        return
    schemes = spec["components"]["securitySchemes"]
    assert schemes["bearerAuth"]["type"] == "http" and schemes["bearerAuth"]["scheme"] == "bearer"
    assert schemes["apiKeyHeader"] == {
        "type": "apiKey",
        "in": "header",
        "name": "X-API-Key",
        "description": schemes["apiKeyHeader"]["description"],
    }
    for method, path, op in ops:
        roles = op["x-roles"]
        assert "**Roles:**" in op["description"], (method, path)
        if (method, path) in PUBLIC:
            assert roles == [] and "security" not in op, (method, path)
            continue
        assert roles and "admin" in roles and set(roles) <= set(ROLES), (method, path, roles)
        for role in roles:
            assert role in op["description"]
        assert {next(iter(s)) for s in op["security"]} == {"bearerAuth", "apiKeyHeader"}
        for code in ("401", "403", "429"):
            ref = op["responses"][code]["content"]["application/json"]["schema"]["$ref"]
            assert ref.endswith("/ErrorBody"), (method, path, code)
    assert "ErrorBody" in spec["components"]["schemas"]


def test_documented_roles_are_the_enforced_roles() -> None:
    spec = _spec("main")
    for method, path, _, allowed in ROUTES:
        if path.startswith("/dashboard/"):
            continue  # the dashboard's JSON is for its page, not in the spec
        template = _template(spec, path.split("?")[0])
        op = spec["paths"][template][method.lower()]
        expected = {ROLE_OF_KEY[k] for k in allowed} | {"admin"}
        assert set(op["x-roles"]) == expected, (method, path, op["x-roles"])


def _template(spec: dict[str, Any], path: str) -> str:
    """The spec's template for a concrete path (``/rounds/1`` → ``/rounds/{round_id}``)."""
    parts = path.strip("/").split("/")
    for template in spec["paths"]:
        t = template.strip("/").split("/")
        if len(t) != len(parts):
            continue
        if all(a == b or a.startswith("{") for a, b in zip(t, parts, strict=True)):
            return template
    raise AssertionError(f"no template for {path}")
