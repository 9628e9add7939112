"""The keyframe policy on the write path: near-repeats are folded into their keyframe, the
keyframe's interval grows across uploads, and SQL rows = keyframe vectors + folded rows."""

from __future__ import annotations

from typing import Any

import pytest

from services.blobs import FileBlobStore
from services.config import Settings
from services.db.migrate import upgrade
from services.db.models import Frame
from services.db.session import make_engine, session_scope
from services.ingestion import consistency, service
from services.ingestion.schemas import FrameMeta, UavCreate
from services.memory.client import connect
from services.memory.store import MemoryStore

CAR = "A red car is parked next to a grey warehouse."
BUS = "A yellow school bus waits at the crossing."


@pytest.fixture
def ctx(settings: Settings, embedder: Any) -> service.IngestContext:
    s = settings.model_copy(update={"keyframe_policy": True, "object_index_on_ingest": False})
    upgrade(s.database_url)
    store = MemoryStore(connect(s), dim=embedder.dim, prefix=s.milvus_collection_prefix)
    store.ensure_collections()
    return service.IngestContext(
        store=store, embedder=embedder, blobs=FileBlobStore(s.blob_root), settings=s
    )


def _item(i: int, t: float, x: float, caption: str) -> service.FrameInput:
    meta = FrameMeta(index=i, time=t, pose=[x, 0, 30, 0, 0, 0.5], caption=caption)
    return service.FrameInput(meta=meta, field=f"frames[{i}]")


def _ingest(ctx: service.IngestContext, items: list[service.FrameInput]) -> list[str]:
    engine = make_engine(ctx.settings.database_url)
    with session_scope(engine) as session:
        service.upsert_uav(session, data=UavCreate(id="u1"))
        out = service.ingest_frames(session, ctx, uav_id="u1", items=items)
        return [o.frame.status for o in out]


def _frames(ctx: service.IngestContext) -> dict[int, Frame]:
    with session_scope(make_engine(ctx.settings.database_url)) as session:
        rows = session.query(Frame).all()
        session.expunge_all()
    return {f.index: f for f in rows}


def test_near_repeats_fold_into_their_keyframe_across_uploads(
    ctx: service.IngestContext,
) -> None:
    # 0-4 hover over the car, 5-9 hover 50 m away over the bus
    first = [_item(i, float(i), 0.1 * i, CAR) for i in range(5)]
    first += [_item(i, float(i), 50 + 0.1 * i, BUS) for i in range(5, 10)]
    assert _ingest(ctx, first) == ["stored"] + ["folded"] * 4 + ["stored"] + ["folded"] * 4
    frames = _frames(ctx)
    k0, k5 = frames[0], frames[5]
    assert [frames[i].keyframe_id for i in range(1, 5)] == [k0.id] * 4
    assert (k0.time_end, k5.time_end) == (4.0, 9.0)

    # the next upload continues the bus keyframe (within 10 s of it), then a new one starts
    second = [_item(10, 10.0, 50.3, BUS), _item(11, 11.0, 50.2, BUS), _item(12, 16.0, 50.0, BUS)]
    assert _ingest(ctx, second) == ["folded", "folded", "stored"]
    frames = _frames(ctx)
    assert frames[5].time_end == 11.0 and frames[12].keyframe_id is None
    hit = ctx.store.search_time("global", 10.4, 10.6, k=3)
    assert [h.id for h in hit] == [k5.id] and hit[0].time_end == 11.0  # the vector grew too

    # the invariant: SQL rows = frames sent = keyframes (one vector each) + folded rows
    statuses = [f.status for f in frames.values()]
    assert len(frames) == 13
    assert statuses.count("stored") == ctx.store.count("global") == 3
    assert statuses.count("folded") == 10
    with session_scope(make_engine(ctx.settings.database_url)) as session:
        report = consistency.check(session, ctx.store)
    assert report.collections["global"].problems == 0
    assert report.collections["global"].folded == 10


def test_a_changed_caption_or_pose_is_kept_and_resends_are_not_rewritten(
    ctx: service.IngestContext,
) -> None:
    items = [_item(0, 0.0, 0.0, CAR), _item(1, 1.0, 0.0, BUS), _item(2, 2.0, 9.0, BUS)]
    assert _ingest(ctx, items) == ["stored", "stored", "stored"]  # new caption, then 9 m away
    assert _ingest(ctx, [_item(3, 3.0, 9.1, BUS)]) == ["folded"]
    assert _ingest(ctx, [_item(3, 3.0, 9.1, BUS)]) == ["folded"]  # a re-send: the stored row
    assert ctx.store.count("global") == 3


def test_policy_off_stores_every_frame(ctx: service.IngestContext) -> None:
    ctx.keyframes = False
    items = [_item(i, float(i), 0.0, CAR) for i in range(4)]
    assert _ingest(ctx, items) == ["stored"] * 4
    assert ctx.store.count("global") == 4


def test_a_retried_keyframe_stays_one_with_its_interval(ctx: service.IngestContext) -> None:
    items = [_item(i, float(i), 0.1 * i, CAR) for i in range(3)]
    assert _ingest(ctx, items) == ["stored", "folded", "folded"]
    engine = make_engine(ctx.settings.database_url)
    with session_scope(engine) as session:  # its vector write failed (Milvus was down)
        key = session.query(Frame).filter(Frame.index == 0).one()
        key.status = "failed"
        session.commit()
        assert service.retry_pending(session, ctx).stored == 1
    frames = _frames(ctx)
    assert frames[0].status == "stored" and frames[0].time_end == 2.0
    assert {frames[i].keyframe_id for i in (1, 2)} == {frames[0].id}
    assert ctx.store.get("global", [frames[0].id])[0].time_end == 2.0
