"""Helpers over an OpenAPI document: operations, refs, and the known findings of the fuzzer.

The operations are listed at collection time from the in-process apps (``app.openapi()``), so
each one is its own test item and a known defect can be a precise ``xfail(strict=True)``; the
tests themselves always read the spec the live server serves.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from typing import Any

HTTP_METHODS = ("get", "put", "post", "delete", "patch")
SERVICES = ("ingestion", "qa", "allocation", "gae", "orchestrator", "dashboard")


def operations(spec: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    """``(METHOD, path, operation)`` for every operation of the document."""
    for path, item in spec.get("paths", {}).items():
        for method, op in item.items():
            if method in HTTP_METHODS:
                yield method.upper(), path, op


def resolve(spec: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    """Follow one local ``$ref`` (``#/components/schemas/X``)."""
    ref = schema.get("$ref")
    if not ref:
        return schema
    node: Any = spec
    for part in ref.removeprefix("#/").split("/"):
        node = node[part]
    return node


def ref_name(schema: dict[str, Any]) -> str | None:
    ref = schema.get("$ref")
    return ref.rsplit("/", 1)[-1] if ref else None


def service_specs() -> dict[str, dict[str, Any]]:
    """In-process spec of every service app that exists in this checkout (collection time)."""
    out = {}
    for name in SERVICES:
        try:
            module = importlib.import_module(f"api.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"api.{name}":
                raise
            continue
        out[name] = module.app.openapi()
    return out


def main_spec() -> dict[str, Any]:
    import api.main

    return api.main.app.openapi()


def has_path_params(op: dict[str, Any]) -> bool:
    return any(p.get("in") == "path" for p in op.get("parameters", []))


def takes_input(op: dict[str, Any]) -> bool:
    return bool(op.get("parameters")) or "requestBody" in op
