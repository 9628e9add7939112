"""Schemathesis against every service's served OpenAPI spec (issue 6 part 5), CI-sized.

Each deployable service (``api.<name>:app``) runs under uvicorn on its own port; its spec is
loaded from its live ``/openapi.json`` and every operation is fuzzed with schema-valid
(positive) and schema-violating (negative) requests. Checks: no 5xx, the status code is one the
spec documents, the content type and the body match the documented response schema.

Bounded: ``MAX_EXAMPLES`` per operation and mode, no shrinking, no example database, a fixed
seed (``derandomize``) so a CI failure replays. Rounds are created with ``start: false``: the
fuzzer checks what the API accepts and answers, not hundreds of background round drivers (a
round is driven end to end in ``test_generated_client.py``).

A finding is listed in ``KNOWN`` with the exact reason and marked ``xfail(strict=True)``, so the
suite stays green and the mark fails loudly once the owner fixes it.
"""

from __future__ import annotations

import os
from typing import Any

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.checks import (
    content_type_conformance,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)

from tests.api_contract.spec import operations, service_specs

MAX_EXAMPLES = int(os.environ.get("LAQA_FUZZ_EXAMPLES", "12"))
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]
PROBES = {("GET", "/healthz"), ("GET", "/readyz")}
FUZZ_SERVICES = ("ingestion", "qa", "allocation", "gae", "orchestrator")

# (METHOD, path) -> reason. Every entry is a defect seen by this file, described in the report.
_VALIDATION_422 = (
    "422 body is ErrorBody but the spec documents FastAPI's HTTPValidationError "
    "(route lacks error_responses(422); shared fix in create_app)"
)
KNOWN: dict[tuple[str, str], str] = {
    ("GET", "/uavs/{uav_id}/frames"): _VALIDATION_422,
    ("POST", "/frames/retry-pending"): _VALIDATION_422,
    ("GET", "/frames/{frame_id}"): _VALIDATION_422,
    ("GET", "/frames/{frame_id}/image"): _VALIDATION_422,
    ("GET", "/jobs/{job_id}"): _VALIDATION_422,
    ("GET", "/rounds/{round_id}"): _VALIDATION_422,
    ("GET", "/rounds/{round_id}/decision"): _VALIDATION_422,
    ("POST", "/rounds/{round_id}/close"): _VALIDATION_422,
    ("POST", "/rounds/{round_id}/resume"): _VALIDATION_422,
    ("POST", "/jobs/{job_id}/cancel"): _VALIDATION_422,
}


def _cases() -> list[Any]:
    out = []
    for name, spec in service_specs().items():
        if name not in FUZZ_SERVICES:
            continue
        for method, path, _ in operations(spec):
            if (method, path) in PROBES:
                continue
            reason = KNOWN.get((method, path))
            marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
            out.append(pytest.param(name, method, path, id=f"{name} {method} {path}", marks=marks))
    return out


_schemas: dict[str, Any] = {}


def _live_schema(url: str) -> Any:
    """The spec the live server serves, loaded once per service."""
    if url not in _schemas:
        _schemas[url] = schemathesis.openapi.from_url(f"{url}/openapi.json")
    return _schemas[url]


def _no_background_rounds(case: Any) -> Any:
    if case.method == "POST" and case.path == "/rounds" and isinstance(case.body, dict):
        case.body["start"] = False
    return case


def _strategy(operation: Any) -> st.SearchStrategy[Any]:
    strategies = [operation.as_strategy(GenerationMode.POSITIVE)]
    try:
        strategies.append(operation.as_strategy(GenerationMode.NEGATIVE))
    except Exception:  # noqa: BLE001 - an operation without inputs has no negative cases
        pass
    return st.one_of(strategies).map(_no_background_rounds)


@pytest.mark.parametrize(("service", "method", "path"), _cases())
def test_operation_survives_fuzzing(stack: Any, service: str, method: str, path: str) -> None:
    url = stack.services[service].url
    operation = _live_schema(url)[path][method]
    seen: list[int] = []

    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
        print_blob=True,
    )
    @given(case=_strategy(operation))
    def fuzz(case: Any) -> None:
        response = case.call_and_validate(base_url=url, checks=CHECKS, timeout=60)
        seen.append(response.status_code)

    fuzz()
    assert seen, f"no request reached {method} {path}"


def test_fuzzing_covers_every_service_operation() -> None:
    """The parametrisation lists each service's operations (an app failing to import would
    otherwise shrink the fuzzed surface silently)."""
    by_service: dict[str, int] = {}
    for p in _cases():
        by_service[p.values[0]] = by_service.get(p.values[0], 0) + 1
    assert set(by_service) == set(FUZZ_SERVICES)
    assert sum(by_service.values()) >= 25


def test_malformed_json_bodies_are_clean_422s(stack: Any) -> None:
    """Bytes that are not JSON at all (schemathesis always sends JSON): 4xx, one error shape."""
    for service, path in [("ingestion", "/uavs"), ("qa", "/ask"), ("allocation", "/allocate")]:
        for raw in (b"{", b"\xff\xfe", b"[1, 2", b'{"a": NaN}', b"null"):
            r = httpx.post(
                f"{stack.services[service].url}{path}",
                content=raw,
                headers={"content-type": "application/json"},
                timeout=30,
            )
            assert r.status_code == 422, (service, path, raw, r.status_code, r.text)
            assert set(r.json()["error"]) == {"code", "message", "details"}
