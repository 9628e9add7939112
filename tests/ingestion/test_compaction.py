"""``compact_rounds`` (``laqa memory compact``): old rounds leave SQL and Milvus, newer ones stay;
and the embedding cache's pruning."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from services.blobs import FileBlobStore
from services.config import Settings
from services.db.migrate import upgrade
from services.db.models import Frame, Memory, Pilot
from services.db.session import make_engine, session_scope
from services.embedding.cache import SqlEmbeddingCache, prune
from services.ingestion import service
from services.ingestion.compaction import compact_rounds
from services.ingestion.schemas import FrameMeta, UavCreate
from services.memory.client import connect
from services.memory.schemas import MemoryFilter
from services.memory.store import MemoryStore


@pytest.fixture
def ctx(settings: Settings, embedder: Any) -> service.IngestContext:
    s = settings.model_copy(update={"object_index_on_ingest": False})
    upgrade(s.database_url)
    store = MemoryStore(connect(s), dim=embedder.dim, prefix=s.milvus_collection_prefix)
    store.ensure_collections()
    return service.IngestContext(
        store=store, embedder=embedder, blobs=FileBlobStore(s.blob_root), settings=s
    )


def _upload(ctx: service.IngestContext, start: int, n: int, round_id: int, target: Any) -> None:
    items = [
        service.FrameInput(
            meta=FrameMeta(
                index=i, time=float(i), pose=[i, 0, 30, 0, 0, 0], caption=f"frame {i} of a roof"
            ),
            field=f"frames[{i}]",
        )
        for i in range(start, start + n)
    ]
    with session_scope(make_engine(ctx.settings.database_url)) as session:
        service.upsert_uav(session, data=UavCreate(id="u1"))
        service.ingest_frames(
            session, ctx, uav_id="u1", items=items, target=target, round_id=round_id
        )


def test_rounds_before_the_cut_leave_both_stores(ctx: service.IngestContext) -> None:
    for r in range(3):
        _upload(ctx, 10 * r, 4, r, "global")
    _upload(ctx, 100, 2, 1, "candidate")
    engine = make_engine(ctx.settings.database_url)
    with session_scope(engine) as session:
        dry = compact_rounds(session, ctx.store, before_round=2, dry_run=True)
    assert (dry.frames, dry.global_rounds, dry.candidate_rounds) == (10, [0, 1], [1])
    assert ctx.store.count("global") == 12  # a dry run removes nothing

    with session_scope(engine) as session:
        rep = compact_rounds(session, ctx.store, before_round=2)
        assert rep.frames == 10 and rep.memberships == 10
        assert sorted(f.index for f in session.query(Frame)) == [20, 21, 22, 23]
        assert session.query(Pilot).count() == 0
        assert {m.round_id for m in session.query(Memory)} == {2}
    assert ctx.store.rounds("global") == [2] and ctx.store.count("global") == 4
    assert ctx.store.count("candidate") == 0


def test_cli_refuses_to_do_nothing() -> None:
    from cli.main import app

    out = CliRunner().invoke(app, ["memory", "compact"])
    assert out.exit_code == 2 and "nothing to do" in out.output


def test_cache_pruning_by_age_and_by_count(settings: Settings) -> None:
    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    cache = SqlEmbeddingCache(engine, model="m", dim=2)
    cache.put_many({f"{i:064d}": np.ones(2, dtype=np.float32) for i in range(5)})
    assert prune(engine, keep_newest=3) == 2 and cache.count() == 3
    assert prune(engine, older_than=datetime.now(UTC) - timedelta(days=1)) == 0
    assert prune(engine, older_than=datetime.now(UTC) + timedelta(days=1)) == 3
    assert cache.count() == 0


def _vector_rows(ctx: service.IngestContext) -> set[tuple[int, int, int]]:
    """(id, round, frame_index) of every global vector, partition by partition (a query over
    the whole collection shows one row per id and would hide a stale twin)."""
    return {
        (r.id, r.round, r.frame_index)
        for rnd in ctx.store.rounds("global")
        for r in ctx.store.query("global", MemoryFilter(rounds=[rnd]), limit=1000)
    }


def _sql_rows(engine: Any) -> set[tuple[int, int, int]]:
    with session_scope(engine) as session:
        return {
            (m.frame_id, m.round_id, f.index)
            for m, f in session.query(Memory, Frame).filter(Memory.frame_id == Frame.id)
        }


@pytest.mark.parametrize("crash_at", ["milvus", "sql_commit"])
def test_a_crash_mid_compaction_never_pairs_a_new_frame_with_an_old_vector(
    ctx: service.IngestContext, crash_at: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Round 0 holds the newest ids, which SQLite gives again to the next frames. Whatever step
    dies, no vector then speaks for another frame, and a rerun finishes the job."""
    _upload(ctx, 0, 3, 1, "global")
    _upload(ctx, 10, 3, 0, "global")  # the highest ids, in the round to remove
    engine = make_engine(ctx.settings.database_url)

    def boom(*_a: Any, **_k: Any) -> None:
        raise RuntimeError("killed mid-compaction")

    with session_scope(engine) as session:
        if crash_at == "milvus":
            monkeypatch.setattr(ctx.store, "drop_rounds", boom)
        else:
            monkeypatch.setattr(session, "commit", boom)
        with pytest.raises(RuntimeError):
            compact_rounds(session, ctx.store, before_round=1)
        monkeypatch.undo()
        session.rollback()

    _upload(ctx, 20, 3, 2, "global")  # new frames after the crash, before any repair
    assert _vector_rows(ctx) <= _sql_rows(engine)  # no vector speaks for another frame
    with session_scope(engine) as session:
        compact_rounds(session, ctx.store, before_round=1)
        assert sorted(f.index for f in session.query(Frame)) == [0, 1, 2, 20, 21, 22]
    assert _vector_rows(ctx) == _sql_rows(engine)
