"""One error hierarchy for every domain; the API maps each to one HTTP status and one body shape.

Services raise these (never FastAPI's HTTPException); ``api/errors.py`` renders every one as
``{"error": {"code": ..., "message": ..., "details": ...}}``.
"""

from __future__ import annotations

import math
from typing import Any


class AppError(Exception):
    """Base of every error LAQA reports to a client."""

    status_code: int = 500
    code: str = "internal_error"

    def __init__(self, message: str, *, details: Any = None) -> None:
        super().__init__(message)
        self.message = message
        self.details = details


class NotFound(AppError):
    status_code = 404
    code = "not_found"


class Conflict(AppError):
    status_code = 409
    code = "conflict"


class InvalidInput(AppError):
    """Semantically invalid input that pydantic could not catch (422)."""

    status_code = 422
    code = "invalid_input"


class PayloadTooLarge(AppError):
    status_code = 413
    code = "payload_too_large"


class UnsupportedMedia(AppError):
    status_code = 415
    code = "unsupported_media_type"


class Unauthorized(AppError):
    """No key, or an unknown or revoked one (401; the header says how to authenticate)."""

    status_code = 401
    code = "unauthorized"
    headers = {"WWW-Authenticate": 'Bearer realm="laqa"'}


class Forbidden(AppError):
    status_code = 403
    code = "forbidden"


class RateLimited(AppError):
    """Too many requests (429); ``retry_after_s`` becomes a ``Retry-After`` header (seconds)."""

    status_code = 429
    code = "rate_limited"

    def __init__(
        self, message: str, *, details: Any = None, retry_after_s: float | None = None
    ) -> None:
        super().__init__(message, details=details)
        if retry_after_s is not None:
            self.headers = {"Retry-After": str(max(1, math.ceil(retry_after_s)))}


class BackendUnavailable(AppError):
    """A dependency (Milvus, a model server, the broker) cannot be reached right now (503)."""

    status_code = 503
    code = "backend_unavailable"
