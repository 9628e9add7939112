"""A FAKE OpenAI-compatible VLM server (no real VLM can run here).

It checks what a real server would need: a chat request whose user message carries the prompt
and one ``image_url`` part holding a base64 ``data:`` URL of a decodable image. Its caption is
computed from the pixels it received (size and dominant colour), so a test can tell the image
really travelled. ``mode`` scripts the failures: ``error500``, ``slow``, ``garbage``, ``reject``.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass, field
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from PIL import Image


@dataclass
class FakeVLMState:
    mode: str = "ok"
    fail_first: int = 0  # answer 500 to this many requests before behaving as ``mode``
    requests: list[dict[str, Any]] = field(default_factory=list)


def _caption_from_data_url(url: str) -> str:
    header, _, b64 = url.partition(",")
    if not header.startswith("data:image/") or ";base64" not in header:
        raise ValueError(f"not a base64 image data URL: {header[:40]!r}")
    img = Image.open(io.BytesIO(base64.b64decode(b64))).convert("RGB")
    r, g, b = (sum(c) / len(c) for c in zip(*img.getdata(), strict=True))
    colour = max((r, "red"), (g, "green"), (b, "blue"))[1]
    return f"A {img.width}x{img.height} aerial image, mostly {colour}."


def make_app(state: FakeVLMState) -> FastAPI:
    app = FastAPI()

    @app.post("/v1/chat/completions")
    async def chat(request: Request) -> Response:
        import asyncio

        body = await request.json()
        state.requests.append(body)
        if state.fail_first > 0:
            state.fail_first -= 1
            return JSONResponse({"error": "scripted"}, status_code=500)
        if state.mode == "error500":
            return JSONResponse({"error": "scripted"}, status_code=500)
        if state.mode == "garbage":
            return PlainTextResponse("{not json", status_code=200)
        if state.mode == "reject":
            return JSONResponse({"error": "model not found"}, status_code=404)
        if state.mode == "slow":
            await asyncio.sleep(3)
        try:
            parts = body["messages"][0]["content"]
            texts = [p["text"] for p in parts if p["type"] == "text"]
            images = [p["image_url"]["url"] for p in parts if p["type"] == "image_url"]
            assert len(texts) == 1 and texts[0] and len(images) == 1
            caption = _caption_from_data_url(images[0])
        except (KeyError, TypeError, AssertionError, ValueError, OSError) as exc:
            return JSONResponse({"error": f"bad request: {exc}"}, status_code=400)
        return JSONResponse(
            {
                "model": body.get("model"),
                "choices": [
                    {
                        "index": 0,
                        "message": {"role": "assistant", "content": caption},
                        "finish_reason": "stop",
                    }
                ],
            }  # fmt: skip
        )

    return app
