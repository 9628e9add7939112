"""The write path without HTTP: caption failures are recorded and retried, retry is idempotent."""

from __future__ import annotations

from typing import Any

import pytest

from services.blobs import FileBlobStore
from services.config import Settings
from services.db.migrate import upgrade
from services.db.models import Frame
from services.db.session import make_engine, session_scope
from services.errors import InvalidInput
from services.ingestion import service
from services.ingestion.schemas import FrameMeta, UavCreate
from services.memory.client import connect
from services.memory.store import MemoryStore
from tests.ingestion.conftest import png_bytes


class FakeCaptioner:
    """Stands in for a VLM server (none runs here): fails its first ``fail_first`` calls."""

    name = "fake-vlm"

    def __init__(self, fail_first: int) -> None:
        self.calls = 0
        self.fail_first = fail_first

    def caption(self, image_bytes: bytes | None, *, provided: str | None = None) -> Any:
        from services.captioning.schemas import CaptionResult, CaptionUnavailable

        self.calls += 1
        if self.calls <= self.fail_first:
            raise CaptionUnavailable("VLM server unreachable", reason="unreachable", retryable=True)
        text = f"an aerial image of {len(image_bytes or b'')} bytes showing a grey warehouse roof"
        return CaptionResult(text=text, source="openai", model="fake-vlm", latency_s=0.0)


@pytest.fixture
def ctx(settings: Settings, embedder: Any) -> service.IngestContext:
    s = settings.model_copy(update={"caption_backend": "openai"})
    upgrade(s.database_url)
    store = MemoryStore(connect(s), dim=embedder.dim, prefix=s.milvus_collection_prefix)
    store.ensure_collections()
    return service.IngestContext(
        store=store,
        embedder=embedder,
        blobs=FileBlobStore(s.blob_root),  # type: ignore[arg-type]
        settings=s,
        captioner=FakeCaptioner(fail_first=2),
    )


def _item(i: int, image: bytes | None, caption: str | None = None) -> service.FrameInput:
    meta = FrameMeta(index=i, time=float(i), pose=[i, 0, 20, 0, 0, 0], caption=caption)
    return service.FrameInput(meta=meta, image=image, field=f"frames[{i}]")


def test_caption_failures_are_kept_and_retried(ctx: service.IngestContext) -> None:
    engine = make_engine(ctx.settings.database_url)
    with session_scope(engine) as session:
        service.upsert_uav(session, data=UavCreate(id="u1"))
    items = [_item(0, png_bytes(0)), _item(1, png_bytes(1)), _item(2, None, "a parked red car")]
    with session_scope(engine) as session:
        out = service.ingest_frames(session, ctx, uav_id="u1", items=items)
        statuses = [o.frame.status for o in out]
        errors = [o.frame.error for o in out]
    assert statuses == ["failed", "failed", "stored"]
    assert all("VLM server unreachable" in e for e in errors[:2]) and errors[2] is None
    assert ctx.store.count("global") == 1

    with session_scope(engine) as session:
        rep = service.retry_pending(session, ctx)
    assert (rep.attempted, rep.stored, rep.failed) == (2, 2, 0)
    with session_scope(engine) as session:
        frames = session.query(Frame).order_by(Frame.index).all()
        assert [f.status for f in frames] == ["stored"] * 3
        assert [f.attempts for f in frames] == [2, 2, 1]
        assert frames[0].caption_source == "openai" and "warehouse" in frames[0].caption
        # nothing left: a second retry does nothing and counts nothing
        rep = service.retry_pending(session, ctx)
        assert rep.attempted == 0
    assert ctx.store.count("global") == 3
    engine.dispose()


def test_validation_refuses_before_writing(ctx: service.IngestContext) -> None:
    engine = make_engine(ctx.settings.database_url)
    with session_scope(engine) as session:
        service.upsert_uav(session, data=UavCreate(id="u2"))
    provided = ctx.settings.model_copy(update={"caption_backend": "provided"})
    bad = [
        (ctx, [_item(0, None)], "caption or an image"),
        (
            service.IngestContext(**{**ctx.__dict__, "settings": provided}),
            [_item(0, None)],
            "caption is required",
        ),
        (ctx, [_item(0, None, "é" * 3000)], "longer than"),
    ]
    for c, items, word in bad:
        with session_scope(engine) as session, pytest.raises(InvalidInput, match=word):
            service.ingest_frames(session, c, uav_id="u2", items=items)
    with session_scope(engine) as session:
        assert session.query(Frame).count() == 0
    engine.dispose()
