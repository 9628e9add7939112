"""The request id of the work in progress, carried from an incoming request to outgoing calls.

A contextvar (not a thread-local) so it follows ``await`` and the threadpool that runs sync
endpoints; ``outgoing_headers()`` and ``httpx_request_hook`` put it on calls to other services so
one id ties the orchestrator's log line to the GAE, allocation and QA lines it caused.
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

REQUEST_ID_HEADER = "X-Request-ID"
_MAX_LEN = 128
# A client's id is echoed into logs and headers: accept only a safe, bounded alphabet.
_SAFE_ID = re.compile(rf"^[A-Za-z0-9._:/+=@-]{{1,{_MAX_LEN}}}$")

request_id_var: ContextVar[str | None] = ContextVar("laqa_request_id", default=None)


def new_request_id() -> str:
    return uuid.uuid4().hex


def accept_request_id(value: str | None) -> str:
    """The caller's id when it is safe to echo, else a fresh one (never trust raw headers)."""
    if value and _SAFE_ID.match(value):
        return value
    return new_request_id()


def current_request_id() -> str | None:
    return request_id_var.get()


@contextmanager
def request_id_scope(request_id: str | None = None) -> Iterator[str]:
    """Run a block (a Celery task, a CLI command) under one request id, restored afterwards."""
    rid = accept_request_id(request_id)
    token = request_id_var.set(rid)
    try:
        yield rid
    finally:
        request_id_var.reset(token)


def outgoing_headers(headers: dict[str, str] | None = None) -> dict[str, str]:
    """``headers`` plus ``X-Request-ID`` of the current request, for a call to another service."""
    out = dict(headers or {})
    rid = request_id_var.get()
    if rid and not any(k.lower() == REQUEST_ID_HEADER.lower() for k in out):
        out[REQUEST_ID_HEADER] = rid
    return out


def httpx_request_hook(request: Any) -> None:
    """httpx ``event_hooks={"request": [httpx_request_hook]}``: adds the current request id.

    Works for ``httpx.Client`` (sync hook); use :func:`httpx_async_request_hook` for
    ``httpx.AsyncClient``. A header set explicitly by the caller wins.
    """
    rid = request_id_var.get()
    if rid and REQUEST_ID_HEADER not in request.headers:
        request.headers[REQUEST_ID_HEADER] = rid


async def httpx_async_request_hook(request: Any) -> None:
    httpx_request_hook(request)


def instrument_httpx_client(client: Any) -> Any:
    """Add the request-id hook to an existing httpx client (sync or async); returns it."""
    import httpx

    hook = httpx_async_request_hook if isinstance(client, httpx.AsyncClient) else httpx_request_hook
    hooks = client.event_hooks
    if hook not in hooks["request"]:
        hooks["request"] = [*hooks["request"], hook]
        client.event_hooks = hooks
    return client
