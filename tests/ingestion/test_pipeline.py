"""Pipelined vector writes: many chunks per upload, a failed chunk fails only its own frames
(and is finished by retry_pending), and the process's frame budget refuses with 503."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from services.blobs import FileBlobStore
from services.config import Settings
from services.db.migrate import upgrade
from services.db.models import Frame
from services.db.session import make_engine, session_scope
from services.ingestion import service
from services.ingestion.pipeline import FrameBudget, IngestionBusy, sealer_for
from services.ingestion.schemas import FrameMeta, UavCreate
from services.memory.client import connect
from services.memory.store import MemoryStore


class FaultyStore:
    """The real store, with a fault injected: its ``fail_call``-th upsert raises."""

    def __init__(self, inner: MemoryStore, fail_call: int) -> None:
        self.inner = inner
        self.fail_call = fail_call
        self.upserts: list[int] = []
        self.flushes = 0

    def upsert(
        self, collection: Any, records: Any, *, flush: bool = True, new: bool = False
    ) -> int:
        self.upserts.append(len(records))
        if len(self.upserts) == self.fail_call:
            raise ConnectionError("injected: Milvus connection reset")
        return self.inner.upsert(collection, records, flush=flush, new=new)

    def flush(self, collection: Any) -> None:
        self.flushes += 1
        self.inner.flush(collection)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def _items(n: int, start: int = 0) -> list[service.FrameInput]:
    return [
        service.FrameInput(
            meta=FrameMeta(
                index=i,
                time=float(i),
                pose=[float(i), 0, 25, 0, 0, 0],
                caption=f"frame {i}: a grey van at the gate",
            ),
            field=f"frames[{i}]",
        )
        for i in range(start, start + n)
    ]


def _upload_context(s: Settings, embedder: Any, *, fail_call: int) -> tuple[Any, ...]:
    """(the real store, the faulty store over it, an ingest context on it, the engine), with
    UAV ``u1`` registered."""
    upgrade(s.database_url)
    real = MemoryStore(connect(s), dim=embedder.dim, prefix=s.milvus_collection_prefix)
    real.ensure_collections()
    store = FaultyStore(real, fail_call=fail_call)
    ctx = service.IngestContext(
        store=store, embedder=embedder, blobs=FileBlobStore(s.blob_root), settings=s
    )
    engine = make_engine(s.database_url)
    with session_scope(engine) as session:
        service.upsert_uav(session, data=UavCreate(id="u1"))
    return real, store, ctx, engine


def test_a_failed_chunk_fails_only_its_frames(settings: Settings, embedder: Any) -> None:
    s = settings.model_copy(
        update={
            "ingest_chunk_frames": 4,
            "ingest_pipeline_depth": 2,
            "object_index_on_ingest": False,
            "ingest_seal_rows": 0,  # seal after every upload
        }
    )
    real, store, ctx, engine = _upload_context(s, embedder, fail_call=2)
    with session_scope(engine) as session:
        out = service.ingest_frames(session, ctx, uav_id="u1", items=_items(10))
        statuses = [o.frame.status for o in out]
    assert store.upserts == [4, 4, 2] and store.flushes == 1  # chunks, one seal per upload
    assert statuses == ["stored"] * 4 + ["failed"] * 4 + ["stored"] * 2
    assert real.count("global") == 6

    with session_scope(engine) as session:
        rep = service.retry_pending(session, ctx)
    assert (rep.attempted, rep.stored, rep.failed) == (4, 4, 0)
    assert real.count("global") == 10
    with session_scope(engine) as session:
        assert {f.status for f in session.query(Frame)} == {"stored"}


def test_uploads_seal_at_the_row_limit_and_when_idle(settings: Settings, embedder: Any) -> None:
    """Small uploads leave their rows unsealed (yet stored and found) until ``seal_rows`` of
    them are due or the stream goes idle; nothing is lost either way."""
    s = settings.model_copy(
        update={
            "ingest_chunk_frames": 4,
            "object_index_on_ingest": False,
            "ingest_seal_rows": 12,
            "ingest_seal_idle_s": 3600.0,  # the idle seal is started by hand below
        }
    )
    real, store, ctx, engine = _upload_context(s, embedder, fail_call=0)
    sealer = sealer_for(store, seal_rows=12, idle_s=3600.0)
    with session_scope(engine) as session:
        out = service.ingest_frames(session, ctx, uav_id="u1", items=_items(10))
    assert store.flushes == 0 and real.count("global") == 10  # unsealed, stored, visible
    assert [o.frame.status for o in out] == ["stored"] * 10
    with session_scope(engine) as session:
        service.ingest_frames(session, ctx, uav_id="u1", items=_items(4, start=10))
    assert store.flushes == 1 and sealer.unsealed == {}  # 14 rows >= 12: sealed in the upload
    with session_scope(engine) as session:
        service.ingest_frames(session, ctx, uav_id="u1", items=_items(3, start=20))
    assert store.flushes == 1 and sealer.unsealed == {"global": 3}
    sealer.idle_s = 0.2
    with sealer._lock:
        sealer._arm()  # as the upload armed it, with a short wait
    deadline = time.monotonic() + 120
    while store.flushes < 2 and time.monotonic() < deadline:  # the idle seal, and only it
        time.sleep(0.05)
    assert store.flushes == 2 and sealer.unsealed == {}
    assert real.count("global") == 17


def test_frame_budget_waits_then_refuses() -> None:
    budget = FrameBudget(limit=10)
    entered = threading.Event()
    release = threading.Event()

    def holder() -> None:
        with budget.hold(8, wait_s=1):
            entered.set()
            release.wait(30)

    t = threading.Thread(target=holder)
    t.start()
    assert entered.wait(30)
    with budget.hold(2, wait_s=0):  # fits beside it
        assert budget.used == 10
    with pytest.raises(IngestionBusy) as err, budget.hold(5, wait_s=0.05):
        pass
    assert err.value.status_code == 503 and err.value.headers["Retry-After"] == "1"
    assert err.value.details["field"] == "frames"
    release.set()
    t.join(30)
    with budget.hold(50, wait_s=0):  # larger than the budget: runs alone
        assert budget.used == 10
    assert budget.used == 0
