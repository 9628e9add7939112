"""What a captioner returns and how it fails.

``CaptionError.reason`` is a short machine-readable word stored on the failed frame;
``retryable`` tells the ingestion service whether trying again later can help (a VLM server that
was down: yes; bytes that are not an image: no).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

from services.errors import AppError, BackendUnavailable, InvalidInput

CaptionSource = Literal["provided", "openai", "transformers"]
MAX_CAPTION_BYTES = 4096  # the memory collection's VARCHAR limit


@dataclass(frozen=True)
class CaptionResult:
    text: str
    source: CaptionSource
    model: str
    latency_s: float


class CaptionError(AppError):
    """A frame could not be captioned (502 unless a subclass says otherwise)."""

    status_code = 502
    code = "caption_failed"

    def __init__(self, message: str, *, reason: str, retryable: bool, details: object = None):
        super().__init__(message, details={"reason": reason, **(details or {})})  # type: ignore[dict-item]
        self.reason = reason
        self.retryable = retryable


class CaptionUnavailable(CaptionError, BackendUnavailable):
    """The caption backend cannot be reached or keeps failing (503, retry later)."""

    status_code = 503
    code = "backend_unavailable"


class CaptionRejected(CaptionError, InvalidInput):
    """The input cannot be captioned as sent (422, retrying the same input will not help)."""

    status_code = 422
    code = "invalid_input"


class Captioner(Protocol):
    name: str
    model: str

    def caption(self, image_bytes: bytes | None, *, provided: str | None = None) -> CaptionResult:
        """Caption one frame; raises ``CaptionError``."""
        ...


def clean_caption(text: str) -> str:
    """Collapse whitespace and cut to the memory's 4096-byte limit on a character boundary."""
    text = " ".join(text.split())
    data = text.encode("utf-8")
    if len(data) <= MAX_CAPTION_BYTES:
        return text
    return data[:MAX_CAPTION_BYTES].decode("utf-8", errors="ignore").rstrip()


_MAGIC = (
    (b"\x89PNG\r\n\x1a\n", "image/png"),
    (b"\xff\xd8\xff", "image/jpeg"),
    (b"GIF87a", "image/gif"),
    (b"GIF89a", "image/gif"),
    (b"BM", "image/bmp"),
)


def image_mime(data: bytes) -> str | None:
    """The MIME type of an image from its magic bytes, or None when it is not one we know."""
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "image/webp"
    for magic, mime in _MAGIC:
        if data.startswith(magic):
            return mime
    return None


def require_image(image_bytes: bytes | None) -> str:
    """The image's MIME type, or ``CaptionRejected`` (reason ``bad_image``)."""
    if not image_bytes:
        raise CaptionRejected("no image to caption", reason="no_image", retryable=False)
    mime = image_mime(image_bytes)
    if mime is None:
        raise CaptionRejected(
            "image bytes are not PNG, JPEG, WebP, GIF or BMP", reason="bad_image", retryable=False
        )
    return mime
