"""Caption backends behind one ``Captioner`` protocol: ``provided``, ``openai``, ``transformers``.

``get_captioner(settings)`` (``factory.py``) picks one; each returns a ``CaptionResult`` or raises
a ``CaptionError`` carrying a ``reason`` and whether a retry may help, so the ingestion service
can record the failure on the frame and retry it later (``schemas.py``).
"""

from services.captioning.factory import get_captioner
from services.captioning.schemas import (
    Captioner,
    CaptionError,
    CaptionRejected,
    CaptionResult,
    CaptionUnavailable,
)

__all__ = [
    "CaptionError",
    "CaptionRejected",
    "CaptionResult",
    "CaptionUnavailable",
    "Captioner",
    "get_captioner",
]
