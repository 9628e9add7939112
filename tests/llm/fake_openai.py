"""A FAKE OpenAI-compatible chat server for the error paths a real server cannot be made to hit.

Real HTTP (uvicorn on a free port, in a thread). Each request pops the next scripted reply;
``reject_formats`` makes it answer 400 to those ``response_format`` types the way llama.cpp's
server does. Every request body is recorded for the test to inspect.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, PlainTextResponse, Response

from services.memory.server import free_port


@dataclass
class Scripted:
    content: str | None = None
    status: int = 200
    raw: str | None = None  # send this body verbatim (garbage JSON tests)
    delay_s: float = 0.0
    finish_reason: str = "stop"
    tool_calls: list[dict[str, Any]] | None = None


@dataclass
class FakeState:
    script: list[Scripted] = field(default_factory=list)
    default: Scripted = field(default_factory=lambda: Scripted(content='{"ok": true}'))
    reject_formats: set[str] = field(default_factory=set)
    requests: list[dict[str, Any]] = field(default_factory=list)
    model: str = "fake-model"


def make_app(state: FakeState) -> FastAPI:
    app = FastAPI()

    @app.get("/v1/models")
    async def models() -> dict[str, Any]:
        return {"object": "list", "data": [{"id": state.model, "object": "model"}]}

    @app.post("/v1/chat/completions")
    async def chat(request: Request) -> Response:
        body = await request.json()
        state.requests.append(body)
        fmt = (body.get("response_format") or {}).get("type")
        if fmt in state.reject_formats:
            msg = f'response_format type must be one of "text" or "json_object", but got: {fmt}'
            return JSONResponse({"error": {"code": 400, "message": msg}}, status_code=400)
        item = state.script.pop(0) if state.script else state.default
        if item.delay_s:
            await asyncio.sleep(item.delay_s)
        if item.raw is not None:
            return PlainTextResponse(item.raw, status_code=item.status)
        if item.status != 200:
            return JSONResponse({"error": {"message": "scripted failure"}}, status_code=item.status)
        message: dict[str, Any] = {"role": "assistant", "content": item.content}
        if item.tool_calls:
            message["tool_calls"] = item.tool_calls
        return JSONResponse(
            {
                "id": "fake",
                "object": "chat.completion",
                "model": body.get("model"),
                "choices": [{"index": 0, "message": message, "finish_reason": item.finish_reason}],
                "usage": {"prompt_tokens": 11, "completion_tokens": 7, "total_tokens": 18},
            }
        )

    return app


@contextmanager
def serve_in_thread(app: Any) -> Iterator[str]:
    """Run an ASGI app with uvicorn on a free loopback port; yields its base URL."""
    port = free_port()
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("fake server did not start")
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)


@contextmanager
def fake_openai(state: FakeState | None = None) -> Iterator[tuple[str, FakeState]]:
    """Yields ``(base_url ending in /v1, state)``."""
    state = state or FakeState()
    with serve_in_thread(make_app(state)) as url:
        yield f"{url}/v1", state
