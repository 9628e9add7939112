"""X-Request-ID is accepted or generated, echoed, and carried to the next service; access logs
are one JSON object per line with no secrets in them."""

from __future__ import annotations

import io
import json
import logging
import sys
import uuid

import httpx
from fastapi import APIRouter, Header

from api.app_factory import create_app
from services.observability.context import (
    REQUEST_ID_HEADER,
    current_request_id,
    instrument_httpx_client,
    outgoing_headers,
    request_id_scope,
)
from services.observability.logging import configure_logging, redact, redact_query, redact_text
from tests.observability.conftest import serve

SECRET = "s3cr3t-" + uuid.uuid4().hex[:8]


def _downstream_app() -> object:
    router = APIRouter(tags=["t"])

    @router.get("/whoami")
    def whoami(x_request_id: str | None = Header(default=None)) -> dict[str, str | None]:
        return {"received": x_request_id, "context": current_request_id()}

    return create_app("t-downstream", [router])


def _upstream_app(downstream: str) -> object:
    router = APIRouter(tags=["t"])

    @router.get("/relay")
    def relay() -> dict[str, object]:
        # Two ways the orchestrator's clients can carry the id: an event hook, or the helper.
        with instrument_httpx_client(httpx.Client(base_url=downstream, timeout=10)) as client:
            via_hook = client.get("/whoami").json()
        via_helper = httpx.get(downstream + "/whoami", headers=outgoing_headers(), timeout=10)
        return {"mine": current_request_id(), "hook": via_hook, "helper": via_helper.json()}

    return create_app("t-upstream", [router])


def test_request_id_is_echoed_generated_and_propagated() -> None:
    with serve(_downstream_app()) as down, serve(_upstream_app(down)) as up:
        given = "rid-" + uuid.uuid4().hex
        resp = httpx.get(up + "/relay", headers={REQUEST_ID_HEADER: given}, timeout=30)
        assert resp.status_code == 200
        assert resp.headers[REQUEST_ID_HEADER] == given
        body = resp.json()
        assert body["mine"] == given
        assert body["hook"] == {"received": given, "context": given}
        assert body["helper"] == {"received": given, "context": given}

        # No id given: one is generated, and differs between requests.
        a = httpx.get(up + "/healthz", timeout=10).headers[REQUEST_ID_HEADER]
        b = httpx.get(up + "/healthz", timeout=10).headers[REQUEST_ID_HEADER]
        assert a and b and a != b

        # An unsafe id (header injection / log forging) is replaced, not echoed.
        bad = httpx.get(up + "/healthz", headers={REQUEST_ID_HEADER: "x" * 500}, timeout=10)
        assert bad.headers[REQUEST_ID_HEADER] != "x" * 500
        assert len(bad.headers[REQUEST_ID_HEADER]) == 32

        # Error responses carry the id too.
        missing = httpx.get(up + "/nope", headers={REQUEST_ID_HEADER: given}, timeout=10)
        assert missing.status_code == 404
        assert missing.headers[REQUEST_ID_HEADER] == given


def test_request_id_scope_for_workers() -> None:
    assert current_request_id() is None
    with request_id_scope("job-42") as rid:
        assert rid == "job-42"
        assert outgoing_headers({"A": "1"}) == {"A": "1", REQUEST_ID_HEADER: "job-42"}
    assert current_request_id() is None
    assert outgoing_headers() == {}


def test_access_log_is_json_and_redacts_secrets() -> None:
    log = logging.getLogger("laqa.test")
    router = APIRouter(tags=["t"])

    @router.get("/items/{item_id}")
    def item(item_id: int) -> dict[str, int]:
        log.info(
            "calling model with api_key=%s and Authorization: Bearer %s",
            SECRET,
            SECRET,
            extra={"authorization": f"Bearer {SECRET}", "llm_api_key": SECRET, "item": item_id},
        )
        return {"item": item_id}

    sink = io.StringIO()
    configure_logging(stream=sink, fmt="json", level="INFO")
    try:
        with serve(create_app("t-logs", [router])) as base:
            rid = "log-" + uuid.uuid4().hex
            resp = httpx.get(
                f"{base}/items/7?token={SECRET}&page=2",
                headers={REQUEST_ID_HEADER: rid, "Authorization": f"Bearer {SECRET}"},
                timeout=10,
            )
            assert resp.status_code == 200
    finally:
        configure_logging(stream=sys.stderr)  # back to stderr for the rest of the session
    text = sink.getvalue()
    assert SECRET not in text
    lines = [json.loads(line) for line in text.splitlines() if line.strip()]  # all JSON
    access = [r for r in lines if r["logger"] == "laqa.access" and r.get("request_id") == rid]
    assert len(access) == 1
    line = access[0]
    assert line["method"] == "GET"
    assert line["path"] == "/items/7"
    assert line["route"] == "/items/{item_id}"
    assert line["status"] == 200
    assert isinstance(line["latency_ms"], float) and line["latency_ms"] > 0
    assert "page=2" in line["query"] and "[REDACTED]" in line["query"]
    app_lines = [r for r in lines if r["logger"] == "laqa.test"]
    assert app_lines and app_lines[0]["request_id"] == rid  # ids reach domain log lines too
    assert app_lines[0]["authorization"] == "[REDACTED]"
    assert app_lines[0]["llm_api_key"] == "[REDACTED]"
    assert app_lines[0]["item"] == 7


def test_redaction_helpers() -> None:
    assert redact({"headers": {"Authorization": "Bearer x", "Accept": "a"}}) == {
        "headers": {"Authorization": "[REDACTED]", "Accept": "a"}
    }
    assert "hunter2" not in redact_text("postgresql://laqa:hunter2@db:5432/laqa")
    assert redact_text("postgresql://laqa:hunter2@db:5432/laqa").endswith("@db:5432/laqa")
    assert redact_query("api_key=abc&q=fire+truck") == "api_key=[REDACTED]&q=fire+truck"
    assert redact_query("") == ""


def test_client_controlled_fields_are_bounded_in_access_lines() -> None:
    from services.observability.logging import log_request

    sink = io.StringIO()
    configure_logging(stream=sink)
    try:
        log_request(
            method="GET",
            path="/x/" + "a" * 5000,
            status=404,
            latency_ms=1.0,
            request_id="r",
            query="q=" + "b" * 5000,
        )
    finally:
        configure_logging(stream=sys.stderr)
    line = json.loads(sink.getvalue().splitlines()[-1])
    assert len(line["path"]) < 600 and line["path"].endswith("chars)")
    assert len(line["query"]) < 600


def test_unhandled_error_is_a_500_in_the_one_shape_with_the_request_id() -> None:
    router = APIRouter(tags=["t"])

    @router.get("/bug")
    def bug() -> dict[str, str]:
        raise ZeroDivisionError("a bug")

    sink = io.StringIO()
    configure_logging(stream=sink)
    try:
        with serve(create_app("t-bug", [router])) as base:
            resp = httpx.get(base + "/bug", headers={REQUEST_ID_HEADER: "bug-1"}, timeout=10)
    finally:
        configure_logging(stream=sys.stderr)
    assert resp.status_code == 500
    assert resp.headers[REQUEST_ID_HEADER] == "bug-1"
    assert resp.json()["error"] == {
        "code": "internal_error",
        "message": "internal server error",
        "details": {"request_id": "bug-1"},
    }
    lines = [json.loads(line) for line in sink.getvalue().splitlines()]
    err = [r for r in lines if r["logger"] == "laqa.errors"]
    assert err and err[0]["request_id"] == "bug-1" and "ZeroDivisionError" in err[0]["exc_info"]
    access = [r for r in lines if r["logger"] == "laqa.access"]
    assert access[0]["status"] == 500 and access[0]["level"] == "error"
