"""Request body size limit: 413 in the one error shape before a byte too many is buffered.

Pure ASGI, so it sees every request (JSON, multipart, bodies a route never reads) before
anything buffers it. ``Content-Length`` over the limit is refused at once; a body without one
(chunked) is counted as it streams and refused the moment it passes the limit. Starlette's own
``RequestBodyLimitMiddleware`` answers plain text and its exception types are private, so it
cannot give LAQA's error body; this module is the small piece that does.
"""

from __future__ import annotations

import json
from collections.abc import Callable

from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.config import Settings
from services.errors import PayloadTooLarge


class RequestTooLarge(PayloadTooLarge, StarletteHTTPException):
    """The request body passed ``max_request_bytes``.

    An ``AppError`` (rendered by the one handler, with details) that is also Starlette's
    ``HTTPException``, so FastAPI's body parsing re-raises it instead of calling it a malformed
    body (which it does to any other exception raised while reading).
    """

    def __init__(self, limit: int, *, size: int | None = None) -> None:
        seen = f"{size} bytes" if size is not None else "more than that"
        message = (
            f"request body is over the limit of {limit} bytes (max_request_bytes): "
            f"got {seen}; send fewer frames per batch or smaller images"
        )
        PayloadTooLarge.__init__(
            self, message, details={"field": "body", "max_bytes": limit, "size": size}
        )
        StarletteHTTPException.__init__(self, status_code=413, detail=message)
        self.headers = None

    def body(self) -> bytes:
        return json.dumps(
            {"error": {"code": self.code, "message": self.message, "details": self.details}}
        ).encode()


def content_length(scope: Scope) -> int | None:
    """The declared body length, or None when absent or not a number."""
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


async def send_error(send: Send, status: int, body: bytes, extra: list | None = None) -> None:
    """Send a complete JSON error response (for middleware that answers before any route)."""
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        *(extra or []),
    ]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


class BodyLimitMiddleware:
    """Refuse request bodies over ``settings.max_request_bytes`` with 413 (``payload_too_large``).

    ``settings`` is called per request, so the limit follows the settings the app's routes see
    (tests override them; a restart is not needed after a config change).
    """

    def __init__(self, app: ASGIApp, settings: Callable[[], Settings]) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.settings().max_request_bytes
        declared = content_length(scope)
        if declared is not None and declared > limit:
            await send_error(send, 413, RequestTooLarge(limit, size=declared).body())
            return
        seen = 0
        started = False

        async def counted_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise RequestTooLarge(limit)
            return message

        async def tracked_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted_receive, tracked_send)
        except RequestTooLarge as exc:  # raised outside a route (a middleware buffering)
            if started:
                raise
            await send_error(send, 413, exc.body())
