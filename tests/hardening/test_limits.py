"""Every input limit through HTTP (issue #6 item 2): a 413 or 422 in the one error shape with a
message that names the limit, and nothing stored.

The live stack (``conftest.py``) runs with small limits so the oversize inputs stay small:
``max_request_bytes`` 2 MB, ``max_image_bytes`` 100 kB, ``max_batch_frames`` 20,
``max_question_chars`` 200, ``max_uavs`` 30; the exam limits are the schema's constants.
"""

from __future__ import annotations

import base64
import json
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from services.allocation.schemas import EXAMPLE_REQUEST
from services.gae.schemas import MAX_EXAM_UAVS, MAX_QUESTIONS_PER_UAV, MAX_TOTAL_QUESTIONS
from tests.hardening.conftest import MAX_REQUEST_BYTES, Live

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _frame(index: int, **extra: Any) -> dict[str, Any]:
    return {"index": index, "time": 1.0, "pose": [0, 0, 0, 0, 0, 0], "caption": "a car", **extra}


def _uav(live: Live) -> str:
    uid = f"lim-{uuid.uuid4().hex[:8]}"
    assert live.client.post("/uavs", json={"id": uid}).status_code == 201
    return uid


def _chunks(total: int, size: int = 64 * 1024) -> Iterator[bytes]:
    sent = 0
    while sent < total:
        n = min(size, total - sent)
        sent += n
        yield b" " * n


def _body_declared(live: Live, uid: str) -> Any:
    raw = b'{"frames": []' + b" " * MAX_REQUEST_BYTES + b"}"
    return live.client.post(
        f"/uavs/{uid}/frames/batch", content=raw, headers={"content-type": "application/json"}
    )


def _body_streamed(live: Live, uid: str) -> Any:
    # no Content-Length (chunked): counted as it streams
    return live.client.post(
        f"/uavs/{uid}/frames/batch",
        content=_chunks(MAX_REQUEST_BYTES + 1),
        headers={"content-type": "application/json"},
    )


def _image_multipart(live: Live, uid: str) -> Any:
    image = PNG_MAGIC + b"\x00" * live.settings.max_image_bytes
    meta = json.dumps(_frame(0))
    return live.client.post(
        f"/uavs/{uid}/frames", data={"metadata": meta}, files={"image": ("a.png", image)}
    )


def _image_base64(live: Live, uid: str) -> Any:
    image = PNG_MAGIC + b"\x00" * live.settings.max_image_bytes
    frame = _frame(0, image_base64=base64.b64encode(image).decode())
    return live.client.post(f"/uavs/{uid}/frames/batch", json={"frames": [frame]})


def _batch(live: Live, uid: str) -> Any:
    frames = [_frame(i) for i in range(live.settings.max_batch_frames + 1)]
    return live.client.post(f"/uavs/{uid}/frames/batch", json={"frames": frames})


def _pilots(live: Live, uid: str) -> Any:
    frames = [_frame(i) for i in range(live.settings.max_batch_frames + 1)]
    return live.client.post(f"/uavs/{uid}/pilots", json={"round_id": 1, "frames": frames})


def _k(live: Live, uid: str) -> Any:
    n = live.settings.max_uavs + 1
    uavs = [{"id": f"u{i}", "qom": 0.5, "payload_bits": 1e8, "pilot_bits": 1e6} for i in range(n)]
    gains = [[1e-9 if i == j else 1e-12 for j in range(n)] for i in range(n)]
    body = {**EXAMPLE_REQUEST, "uavs": uavs, "channel": {"gains": gains}}
    return live.client.post("/allocate", json=body)


def _question(live: Live, uid: str) -> Any:
    question = "Where is the red car? " * (live.settings.max_question_chars // 10)
    return live.client.post("/ask", json={"question": question})


def _exam_uavs(live: Live, uid: str) -> Any:
    ids = [f"u{i}" for i in range(MAX_EXAM_UAVS + 1)]
    return live.client.post("/exams", json={"round_id": 1, "uav_ids": ids})


def _exam_questions(live: Live, uid: str) -> Any:
    body = {"round_id": 1, "uav_ids": [uid], "questions_per_uav": MAX_QUESTIONS_PER_UAV + 1}
    return live.client.post("/exams", json=body)


def _exam_total(live: Live, uid: str) -> Any:
    body = {"round_id": 1, "uav_ids": [uid], "total_questions": MAX_TOTAL_QUESTIONS + 1}
    return live.client.post("/exams", json=body)


LIMITS: list[tuple[str, Callable[[Live, str], Any], int, str]] = [
    ("request body (Content-Length)", _body_declared, 413, "max_request_bytes"),
    ("request body (chunked)", _body_streamed, 413, "max_request_bytes"),
    ("image (multipart)", _image_multipart, 413, "image"),
    ("image (base64 in a batch)", _image_base64, 413, "frames[0]"),
    ("batch size", _batch, 413, "frames"),
    ("pilot batch size", _pilots, 413, "frames"),
    ("K (max_uavs)", _k, 422, "max_uavs"),
    ("question length", _question, 422, "question"),
    ("exam UAVs", _exam_uavs, 422, "uav_ids"),
    ("exam questions per UAV", _exam_questions, 422, "questions_per_uav"),
    ("exam total questions", _exam_total, 422, "total_questions"),
]


@pytest.mark.parametrize(
    ("send", "status", "word"), [p[1:] for p in LIMITS], ids=[p[0] for p in LIMITS]
)
def test_limit_is_refused_clearly_and_stores_nothing(
    live: Live, send: Callable[[Live, str], Any], status: int, word: str
) -> None:
    uid = _uav(live)
    tables = ("frames", "pilots", "asks", "exams", "jobs", "idempotency_records")
    before = {t: live.count(t) for t in tables}
    r = send(live, uid)
    assert r.status_code == status, r.text[:500]
    body = r.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message", "details"}
    error = body["error"]
    expected = "payload_too_large" if status == 413 else ("validation_error", "invalid_input")
    assert error["code"] in expected, error
    assert word in error["message"], error["message"]
    assert {t: live.count(t) for t in tables} == before


def test_a_body_just_under_the_limit_is_read(live: Live) -> None:
    """The limit refuses only what is over it: a body of exactly ``max_request_bytes`` reaches
    the route (which answers about its content, not its size)."""
    uid = _uav(live)
    head, tail = b'{"frames": [', b"]}"
    raw = head + b" " * (MAX_REQUEST_BYTES - len(head) - len(tail)) + tail
    assert len(raw) == MAX_REQUEST_BYTES
    r = live.client.post(
        f"/uavs/{uid}/frames/batch", content=raw, headers={"content-type": "application/json"}
    )
    assert r.status_code == 422 and "frames" in r.json()["error"]["message"], r.text[:300]
