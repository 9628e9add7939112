"""PostgreSQL goes down and comes back while UAVs upload batches over real HTTP.

Three clients post batches of frames to a real ``uvicorn api.ingestion:app`` process (real
Milvus Lite server, real embedding model) whose database is a real PostgreSQL server. Mid-load
the server is stopped the hard way (``pg_ctl -m immediate``, what a crash or an OOM kill does),
held down for a couple of seconds, and started again. While it is down the service must answer
503 (never 500); clients retry the same batch (same ``(uav_id, index)`` pairs) until it is
accepted, and afterwards SQL and Milvus hold exactly the frames that were sent, once each.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import pytest
import sqlalchemy as sa

from services.config import Settings
from services.db.migrate import upgrade
from services.db.models import Frame
from services.db.session import make_engine, session_scope
from services.ingestion import consistency
from services.memory.client import connect
from services.memory.server import free_port
from services.memory.store import MemoryStore
from tests.hardening_faults.conftest import PrivatePostgres, ServiceProcess, wait_until

pytestmark = pytest.mark.fault

UAVS = 3
BATCHES = 8
PER_BATCH = 10
DOWN_S = 2.5
RETRYABLE = {503, 409}


def _batch(uav: int, b: int) -> dict[str, Any]:
    return {
        "frames": [
            {
                "index": b * PER_BATCH + i,
                "time": float(b * PER_BATCH + i),
                "pose": [float(i), float(b), 30.0 + uav, 0.0, 0.0, 0.0],
                "caption": f"uav {uav} batch {b} frame {i}: a grey van passes the gas station",
            }
            for i in range(PER_BATCH)
        ]
    }


class Sender(threading.Thread):
    """Posts every batch of one UAV, retrying each (same key) until it is accepted."""

    def __init__(self, url: str, uav: int) -> None:
        super().__init__(daemon=True)
        self.url, self.uav = url, uav
        self.uav_id = f"uav-pg-{uav}"
        self.statuses: Counter[int | str] = Counter()
        self.acked: list[dict[str, Any]] = []
        self.unexpected: list[str] = []
        self.in_progress = 0

    def run(self) -> None:
        with httpx.Client(base_url=self.url, timeout=60) as client:
            self._until_ok(client, "/uavs", {"id": self.uav_id}, key=None)
            for b in range(BATCHES):
                # The same Idempotency-Key on every retry: the key's record must be released
                # (or finished) once the database is back, not left "in progress" for minutes.
                r = self._until_ok(
                    client,
                    f"/uavs/{self.uav_id}/frames/batch",
                    _batch(self.uav, b),
                    key=f"pg-{self.uav}-{b}",
                )
                if r is not None:
                    self.acked.extend(r.json()["frames"])

    def _until_ok(
        self, client: httpx.Client, path: str, body: dict[str, Any], *, key: str | None
    ) -> httpx.Response | None:
        headers = {"Idempotency-Key": key} if key else {}
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                r = client.post(path, json=body, headers=headers)
            except httpx.TransportError as exc:
                self.statuses[type(exc).__name__] += 1
                time.sleep(0.2)
                continue
            self.statuses[r.status_code] += 1
            if r.status_code in (200, 201):
                return r
            if r.status_code not in RETRYABLE:
                self.unexpected.append(f"{path}: {r.status_code} {r.text[:300]}")
                return None
            if r.status_code == 409:  # the same key's earlier try is still running
                assert "in progress" in r.json()["error"]["message"], r.text
                self.in_progress += 1
            else:
                assert r.json()["error"]["code"] == "backend_unavailable", r.text
            time.sleep(0.2)
        self.unexpected.append(f"{path}: not accepted within 120 s")
        return None


def test_postgres_restart_under_ingest_load(
    private_pg: PrivatePostgres,
    service_process: list[ServiceProcess],
    milvus_server: Any,
    milvus_prefix: str,
    tmp_path: Path,
) -> None:
    db_url = private_pg.create_database("laqa_")
    settings = Settings(
        data_dir=tmp_path / "data",
        database_url=db_url,
        milvus_uri=milvus_server.uri,
        milvus_collection_prefix=milvus_prefix,
        port=free_port(),
    )
    upgrade(db_url)
    svc = ServiceProcess(settings, log_path=tmp_path / "api.log")
    service_process.append(svc)
    svc.start()
    r = httpx.get(f"{svc.url}/readyz", timeout=180)  # loads the model, opens the collections
    assert r.status_code == 200, r.text

    senders = [Sender(svc.url, u) for u in range(UAVS)]
    for s in senders:
        s.start()
    try:
        wait_until(
            lambda: sum(len(s.acked) for s in senders) >= 2 * PER_BATCH,
            timeout_s=120,
            what="the first batches",
        )
        private_pg.stop("immediate")
        down_at = time.monotonic()
        assert not private_pg.running
        probe = httpx.post(f"{svc.url}/uavs", json={"id": "uav-pg-probe"}, timeout=30)
        assert probe.status_code == 503, probe.text
        body = probe.json()["error"]
        assert body["code"] == "backend_unavailable" and body["details"]["backend"] == "database"
        assert probe.headers.get("retry-after")
        time.sleep(max(0.0, DOWN_S - (time.monotonic() - down_at)))
    finally:
        if not private_pg.running:
            private_pg.start()
    for s in senders:
        s.join(timeout=240)
    assert not any(s.is_alive() for s in senders), "a sender is stuck"

    unexpected = [u for s in senders for u in s.unexpected]
    assert unexpected == [], unexpected
    statuses = sum((s.statuses for s in senders), Counter())
    assert statuses[500] == 0, statuses
    assert statuses[503] > 0, f"no request met the outage: {statuses}"
    # A retry may meet its own first try still running, but not a claim left "in progress"
    # by the outage: that one would answer 409 until the claim lapses (minutes), far more
    # often than this.
    assert sum(s.in_progress for s in senders) < 50, statuses

    sent = UAVS * BATCHES * PER_BATCH
    acked = [f for s in senders for f in s.acked]
    assert len(acked) == sent
    assert {f["status"] for f in acked} == {"stored"}, Counter(f["status"] for f in acked)

    engine = make_engine(db_url)
    try:
        with engine.connect() as conn:
            rows = conn.execute(sa.select(Frame.id, Frame.uav_id, Frame.index)).all()
        assert len(rows) == sent
        assert len({(u, i) for _, u, i in rows}) == sent  # no duplicates
        assert {f["id"] for f in acked} == {fid for fid, *_ in rows}
        store = MemoryStore(connect(settings), dim=384, prefix=milvus_prefix)
        assert store.count("global") == sent
        with session_scope(engine) as session:
            report = consistency.check(session, store)
        assert report.problems == 0 and report.unfinished == 0, report.to_dict()
        assert report.collections["global"].vectors == sent
    finally:
        engine.dispose()
        store = MemoryStore(connect(settings), dim=384, prefix=milvus_prefix)
        store.drop_collections()
