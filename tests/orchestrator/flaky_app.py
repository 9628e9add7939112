"""A small real service for the retry tests: answers 503 a configured number of times first."""

from __future__ import annotations

import os
import time

from fastapi import FastAPI, Request, Response

app = FastAPI()
FAILS = int(os.environ.get("FLAKY_FAILS", "2"))
calls: dict[str, list[float]] = {}
idempotency_keys: dict[str, list[str | None]] = {}


@app.post("/flaky/{key}")
def flaky(key: str, request: Request, response: Response) -> dict:
    seen = calls.setdefault(key, [])
    seen.append(time.monotonic())
    idempotency_keys.setdefault(key, []).append(request.headers.get("idempotency-key"))
    if len(seen) <= FAILS:
        response.status_code = 503
        return {"error": {"code": "backend_unavailable", "message": "warming up", "details": None}}
    return {"ok": True, "attempt": len(seen)}


@app.get("/calls/{key}")
def get_calls(key: str) -> dict:
    seen = calls.get(key, [])
    return {
        "n": len(seen),
        "gaps_s": [b - a for a, b in zip(seen, seen[1:], strict=False)],
        "idempotency_keys": idempotency_keys.get(key, []),
    }


@app.get("/missing")
def missing(response: Response) -> dict:
    response.status_code = 404
    return {"error": {"code": "not_found", "message": "round_id 9 does not exist", "details": None}}


@app.get("/slow")
def slow() -> dict:
    time.sleep(2.0)
    return {"ok": True}
