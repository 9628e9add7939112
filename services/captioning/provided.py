"""The caption arrived with the frame (onboard model or simulator): pass it through."""

from __future__ import annotations

from services.captioning.schemas import CaptionRejected, CaptionResult, clean_caption


class ProvidedCaptioner:
    name = "provided"
    model = "provided"

    def caption(self, image_bytes: bytes | None, *, provided: str | None = None) -> CaptionResult:
        text = clean_caption(provided or "")
        if not text:
            raise CaptionRejected(
                "caption_backend is 'provided' but the frame has no caption",
                reason="no_caption",
                retryable=False,
                details={"field": "caption"},
            )
        return CaptionResult(text=text, source="provided", model=self.model, latency_s=0.0)
