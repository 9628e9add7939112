"""Orphans both ways, made for real in Milvus and on disk, found and repaired by ``laqa doctor``.

The memory is written by the real ingestion path (SQLite file migrated by Alembic, the shared
Milvus Lite server, the real embedding model); the damage is done behind its back with raw
pymilvus calls and file deletions, as a restored snapshot or a stray tool would.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services.config import Settings
from services.db.migrate import upgrade
from services.db.session import make_engine, session_scope
from services.ingestion import consistency
from services.ingestion import service as ingestion
from services.ingestion.schemas import BatchFrame, UavCreate
from services.memory.client import connect
from services.memory.store import MemoryStore
from tests.ingestion.conftest import png_bytes

LAQA = str(Path(sys.executable).with_name("laqa"))
STRAY_ID = 1_000_000_007  # far above any SQL id, so the SQL sequence never reaches it


def _frames(start: int, n: int, what: str) -> list[ingestion.FrameInput]:
    return [
        ingestion.FrameInput(
            meta=BatchFrame(
                index=i,
                time=float(i),
                pose=[10.0 * i, 2.0, 30.0, 0.0, 0.0, 0.0],
                caption=f"frame {i}: a {what} near the school",
            ),
            image=png_bytes(i) if i == start else None,
            field=f"frames[{i - start}]",
        )
        for i in range(start, start + n)
    ]


@pytest.fixture
def stack(settings: Settings, embedder: Any) -> Any:
    """A memory of 8 global frames and 3 candidate (pilot) frames, written by ingestion."""
    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    from services.blobs import get_blob_store

    store = MemoryStore(
        connect(settings), dim=embedder.dim, prefix=settings.milvus_collection_prefix
    )
    store.ensure_collections()
    ctx = ingestion.IngestContext(
        store=store, embedder=embedder, blobs=get_blob_store(settings), settings=settings
    )
    with session_scope(engine) as session:
        ingestion.upsert_uav(session, data=UavCreate(id="uav-d"))
        session.commit()
        glob = ingestion.ingest_frames(session, ctx, uav_id="uav-d", items=_frames(0, 8, "red car"))
        pil = ingestion.ingest_frames(
            session,
            ctx,
            uav_id="uav-d",
            items=_frames(100, 3, "bus"),
            target="candidate",
            round_id=1,
        )
    assert {o.frame.status for o in glob + pil} == {"stored"}
    yield {
        "engine": engine,
        "store": store,
        "ctx": ctx,
        "global": [o.frame for o in glob],
        "pilot": [o.frame for o in pil],
    }
    store.drop_collections()
    engine.dispose()


def _raw_row(store: MemoryStore, collection: str, fid: int) -> dict[str, Any]:
    """One stored row as pymilvus returns it (embedding included), to copy or tamper with."""
    (row,) = store.client.get(store.name(collection), ids=[fid])
    return {
        k: (list(map(float, v)) if k in ("embedding", "position") else v) for k, v in row.items()
    }


def test_check_and_repair_both_ways(stack: Any, settings: Settings, embedder: Any) -> None:
    store: MemoryStore = stack["store"]
    g, p = stack["global"], stack["pilot"]
    with session_scope(stack["engine"]) as session:
        clean = consistency.check(session, store, blob_root=settings.blob_root)
    assert clean.problems == 0, clean.to_dict()
    assert clean.collections["global"].expected == clean.collections["global"].vectors == 8
    assert clean.collections["candidate"].expected == clean.collections["candidate"].vectors == 3

    gname, cname = store.name("global"), store.name("candidate")
    # 1. a vector deleted behind SQL's back (frame 3), and a candidate one (pilot 1)
    store.client.delete(gname, ids=[g[3].id])
    store.client.delete(cname, ids=[p[1].id])
    # 2. a vector with no SQL row at all
    stray = _raw_row(store, "global", g[0].id) | {"id": STRAY_ID, "caption": "nobody wrote me"}
    store.client.insert(gname, [stray])
    # 3. a vector whose caption and round disagree with SQL (frame 5)
    store.client.upsert(gname, [_raw_row(store, "global", g[5].id) | {"caption": "x", "round": 9}])
    # 4. a blob file gone (frame 0's image) and a blob file nobody names
    blob0 = consistency._blob_path(settings.blob_root, g[0].image_sha256)
    image0 = blob0.read_bytes()
    blob0.unlink()
    stray_sha = stack["ctx"].blobs.put(b"not an image anybody uploaded")
    for name in (gname, cname):
        store.client.flush(name)

    # 5. a job whose worker died without the reaper running (reported, not repaired here)
    from services.jobs.models import Job
    from services.jobs.service import utcnow

    old = utcnow() - timedelta(minutes=10)
    with session_scope(stack["engine"]) as session:
        for jid, state in (("job-lost", "running"), ("job-done", "succeeded")):
            session.add(
                Job(id=jid, kind="exam", state=state, heartbeat_at=old, created_at=old,
                    updated_at=old)
            )  # fmt: skip

    with session_scope(stack["engine"]) as session:
        found = consistency.check(
            session, store, blob_root=settings.blob_root, stale_after_s=30.0, page_size=3
        )
    assert found.stale_jobs == ["job-lost"]
    gc, cc = found.collections["global"], found.collections["candidate"]
    assert gc.missing == [g[3].id] and cc.missing == [p[1].id]
    assert gc.orphans == [STRAY_ID] and cc.orphans == []
    assert gc.stale == [g[5].id]
    assert gc.vectors == 8 and cc.vectors == 2
    assert found.missing_blobs == [g[0].id]
    assert found.unreferenced_blobs == [stray_sha]
    assert found.problems == 5
    assert found.to_dict()["collections"]["global"]["orphans"] == {"count": 1, "sample": [STRAY_ID]}

    with session_scope(stack["engine"]) as session:
        done = consistency.repair(session, stack["ctx"])
    assert done.deleted_vectors == {"global": 1}
    assert done.requeued_frames == 3  # g3, p1, g5
    assert done.stored >= 3 and done.failed == 0
    after = done.after
    assert after.collections["global"].vectors == 8 and after.collections["candidate"].vectors == 3
    assert sum(c.problems for c in after.collections.values()) == 0
    assert after.missing_blobs == [g[0].id]  # reported, cannot be recreated
    assert store.existing_ids("global", [STRAY_ID]) == set()
    (rec,) = store.get("global", [g[3].id])
    assert rec.caption == g[3].caption and rec.round == 0
    want = embedder.encode([g[3].caption])[0]
    assert float(np.dot(np.asarray(rec.embedding), want)) > 0.999
    (rec5,) = store.get("global", [g[5].id])
    assert rec5.caption == g[5].caption and rec5.round == 0

    # the CLI, on damage to the candidate collection this time; the lost image is back
    stack["ctx"].blobs.put(image0)
    store.client.delete(cname, ids=[p[0].id])
    store.client.insert(cname, [_raw_row(store, "candidate", p[2].id) | {"id": STRAY_ID + 1}])
    store.client.flush(cname)
    rc, out = _doctor(settings, "--check-data")
    assert rc == 1, out
    cand = out["data"]["collections"]["candidate"]
    assert cand["missing"] == {"count": 1, "sample": [p[0].id]}
    assert cand["orphans"] == {"count": 1, "sample": [STRAY_ID + 1]}
    assert out["data"]["unreferenced_blobs"]["count"] == 1
    assert all(c["ok"] for c in out["checks"])

    rc, out = _doctor(settings, "--repair")
    assert rc == 0, out
    assert out["data"]["deleted_vectors"] == {"candidate": 1}
    assert out["data"]["requeued_frames"] == 1
    assert out["data"]["after"]["problems"] == 0
    assert out["data"]["after"]["collections"]["candidate"]["vectors"] == 3
    with session_scope(stack["engine"]) as session:
        final = consistency.check(session, store, blob_root=settings.blob_root)
    assert final.problems == 0 and store.existing_ids("candidate", [STRAY_ID + 1]) == set()


def _doctor(settings: Settings, *args: str) -> tuple[int, dict[str, Any]]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("LAQA_")} | {
        "LAQA_DATA_DIR": str(settings.data_dir),
        "LAQA_DATABASE_URL": settings.database_url,
        "LAQA_MILVUS_URI": settings.milvus_uri,
        "LAQA_MILVUS_COLLECTION_PREFIX": settings.milvus_collection_prefix,
    }
    r = subprocess.run(
        [LAQA, "doctor", "--json", *args], env=env, capture_output=True, text=True, timeout=300
    )
    try:
        return r.returncode, json.loads(r.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        raise AssertionError(f"rc={r.returncode}\n{r.stdout}\n{r.stderr}") from None
