"""Captions for frames uploaded without one (the configured ``services.captioning`` backend).

A frame the captioner cannot caption is recorded as failed with the backend's reason and
retried later; it is never dropped.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from services.blobs import BlobStore
from services.db.models import Frame
from services.errors import AppError
from services.memory.schemas import MAX_CAPTION_BYTES


def caption_missing(captioner: Any, blobs: BlobStore, frames: Sequence[Frame]) -> dict[int, str]:
    """Caption frames that came without one; returns ``{frame id: error}`` for failures.

    A failure is recorded on the frame (``failed`` + the backend's reason) and retried later by
    :func:`services.ingestion.service.retry_pending`, never dropped.
    """
    errors: dict[int, str] = {}
    for f in frames:
        if f.caption is not None:
            continue
        if captioner is None or f.image_sha256 is None:
            errors[f.id] = "caption: no captioner configured or no image to caption"
            continue
        try:
            image = blobs.get(f.image_sha256)
            text, source = _run_captioner(captioner, image)
        except Exception as exc:  # noqa: BLE001 - any backend failure is recorded per frame
            reason = getattr(exc, "reason", None)
            msg = exc.message if isinstance(exc, AppError) else str(exc)
            errors[f.id] = f"caption{f' ({reason})' if reason else ''}: {msg}"
            continue
        text = " ".join(text.split())
        if not text:
            errors[f.id] = "caption: the captioner returned an empty caption"
            continue
        f.caption = text.encode("utf-8")[:MAX_CAPTION_BYTES].decode("utf-8", errors="ignore")
        f.caption_source = source
    return errors


def _run_captioner(captioner: Any, image: bytes) -> tuple[str, str]:
    """``(text, source)`` from a ``services.captioning`` Captioner (a ``CaptionResult``)."""
    out = captioner.caption(image)
    if isinstance(out, str):
        return out, str(getattr(captioner, "name", "captioner"))
    return str(out.text), str(getattr(out, "source", None) or getattr(captioner, "name", ""))
