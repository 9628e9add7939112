"""Milvus dies in the middle of a batch upload: every frame still ends up stored exactly once."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import sqlalchemy as sa

from services.config import Settings
from services.db.models import Frame
from services.db.session import make_engine
from services.memory.client import connect
from services.memory.server import MilvusLiteServer, free_port
from services.memory.store import MemoryStore

BATCHES = 12
PER_BATCH = 25


def _batch(b: int) -> dict[str, Any]:
    return {
        "frames": [
            {
                "index": b * PER_BATCH + i,
                "time": float(b * PER_BATCH + i),
                "pose": [float(i), float(b), 25.0, 0.0, 0.0, 0.0],
                "caption": f"batch {b} frame {i}: a car drives past the warehouse",
            }
            for i in range(PER_BATCH)
        ]
    }


def test_kill_milvus_mid_batch_then_retry(start_app: Any, tmp_path: Path, milvus_prefix: str):
    server = MilvusLiteServer(data_dir=tmp_path / "milvus", port=free_port())
    server.start(log_path=tmp_path / "milvus.log")
    try:
        settings = Settings(
            data_dir=tmp_path / "data",
            milvus_uri=server.uri,
            milvus_collection_prefix=milvus_prefix,
        )
        live = start_app(settings)
        assert live.client.post("/uavs", json={"id": "uav-k"}).status_code == 201

        responses: list[dict[str, Any]] = []
        errors: list[str] = []

        def send() -> None:
            for b in range(BATCHES):
                r = live.client.post("/uavs/uav-k/frames/batch", json=_batch(b))
                if r.status_code not in (200, 201):
                    errors.append(r.text)
                responses.append(r.json())

        sender = threading.Thread(target=send)
        sender.start()
        deadline = time.monotonic() + 120
        while len(responses) < 2:
            assert time.monotonic() < deadline and sender.is_alive(), errors
            time.sleep(0.01)
        server.stop(kill=True)  # the sender is busy with the next batch right now

        def failed_seen() -> bool:
            return any(
                f["status"] != "stored" for resp in responses for f in resp.get("frames", [])
            )

        while not failed_seen():
            assert time.monotonic() < deadline and sender.is_alive(), "no batch failed"
            time.sleep(0.05)
        server.start(log_path=tmp_path / "milvus.log")
        sender.join(timeout=180)
        assert not sender.is_alive()
        assert errors == [], errors  # a Milvus outage is not a client error
        n_failed_during = sum(f["status"] != "stored" for resp in responses for f in resp["frames"])
        assert n_failed_during > 0

        r = live.client.post("/frames/retry-pending")
        assert r.status_code == 200, r.text

        sent = BATCHES * PER_BATCH
        engine = make_engine(settings.database_url)
        with engine.connect() as conn:
            rows = conn.execute(sa.select(Frame.id, Frame.status, Frame.attempts)).all()
        engine.dispose()
        assert len(rows) == sent
        assert {status for _, status, _ in rows} == {"stored"}
        assert max(attempts for *_, attempts in rows) >= 2  # some frames really were retried

        store = MemoryStore(connect(settings), dim=384, prefix=milvus_prefix)
        store.ensure_collections()
        assert store.count("global") == sent
        milvus_ids = [rec.id for rec in store.query("global", limit=sent + 10)]
        assert len(milvus_ids) == len(set(milvus_ids)) == sent
        assert set(milvus_ids) == {fid for fid, *_ in rows}
    finally:
        server.stop()
