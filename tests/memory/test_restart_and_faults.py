"""Restart survival and clean BackendUnavailable, each on a Milvus Lite server of its own."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from services.config import Settings
from services.errors import BackendUnavailable
from services.memory.client import connect, open_store
from services.memory.server import MilvusLiteServer, free_port
from services.memory.store import MemoryStore
from tests.memory.conftest import make_records


def test_connect_to_nothing_is_backend_unavailable() -> None:
    port = free_port()
    t0 = time.monotonic()
    with pytest.raises(BackendUnavailable, match=f"127.0.0.1:{port}") as err:
        connect(Settings(milvus_uri=f"http://127.0.0.1:{port}"), retry_s=0.5)
    assert time.monotonic() - t0 < 10
    assert err.value.status_code == 503


def test_data_survives_restart_and_same_client_recovers(tmp_path: Path, embedder) -> None:
    data_dir = tmp_path / "milvus"
    port = free_port()
    settings = Settings(milvus_uri=f"http://127.0.0.1:{port}", milvus_collection_prefix="rs")
    recs = make_records(embedder)
    with MilvusLiteServer(data_dir=data_dir, port=port) as _:
        store = open_store(settings, dim=embedder.dim)
        store.upsert("global", recs)
        store.upsert("candidate", recs[:2])
    # server is down now: the old client must report 503, not hang or crash
    store.retry_s = 0.5
    with pytest.raises(BackendUnavailable, match="unreachable"):
        store.count("global")
    with MilvusLiteServer(data_dir=data_dir, port=port) as _:
        store.retry_s = 10.0  # the old client reconnects and re-loads the released collection
        hits = store.search_text("global", embedder.encode_one("fire truck"), k=2)
        assert {h.id for h in hits} == {recs[0].id, recs[3].id}
        fresh = open_store(settings, dim=embedder.dim)
        assert fresh.count("global") == len(recs)
        assert fresh.count("candidate") == 2
        assert [h.time for h in fresh.search_time("global", 0, 20, k=5)] == [0.0, 10.0, 20.0]
        assert fresh.search_position("global", [700, 5, 30], k=1)[0].id == recs[7].id


def test_data_survives_a_crash(tmp_path: Path, embedder) -> None:
    data_dir = tmp_path / "milvus"
    port = free_port()
    settings = Settings(milvus_uri=f"http://127.0.0.1:{port}", milvus_collection_prefix="cr")
    recs = make_records(embedder)
    server = MilvusLiteServer(data_dir=data_dir, port=port).start()
    try:
        open_store(settings, dim=embedder.dim).upsert("global", recs)
        server.stop(kill=True)  # SIGKILL: no clean shutdown
        server = MilvusLiteServer(data_dir=data_dir, port=free_port()).start()
        s2 = Settings(milvus_uri=server.uri, milvus_collection_prefix="cr")
        store = open_store(s2, dim=embedder.dim)
        assert store.count("global") == len(recs)
    finally:
        server.stop()


def test_operations_on_a_dead_server_are_backend_unavailable(tmp_path: Path, embedder) -> None:
    server = MilvusLiteServer(data_dir=tmp_path / "m", port=free_port()).start()
    client = connect(Settings(milvus_uri=server.uri))
    store = MemoryStore(client, dim=embedder.dim, prefix="dead", retry_s=0.3)
    store.ensure_collections()
    server.stop()
    vec = embedder.encode_one("x")
    for call in (
        lambda: store.upsert("global", make_records(embedder)),
        lambda: store.search_text("global", vec, k=1),
        lambda: store.search_position("global", [0, 0, 0], k=1),
        lambda: store.search_time("global", 0, 1, k=1),
        lambda: store.get("global", [1]),
    ):
        t0 = time.monotonic()
        with pytest.raises(BackendUnavailable):
            call()
        assert time.monotonic() - t0 < 15
