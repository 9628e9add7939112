"""QA fixtures: a small real memory (Milvus Lite server + the real embedder) with known captions."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

# (uav_id, round, time_s, pose, caption)
SCENE = [
    (
        "uav-01",
        0,
        10.0,
        [100.0, 200.0, 40.0, 0, 0, 0.1],
        "A red fire truck parked at an intersection.",
    ),
    (
        "uav-01",
        0,
        11.0,
        [104.0, 203.0, 40.0, 0, 0, 0.1],
        "A fire engine next to a road, no people.",
    ),
    ("uav-02", 0, 30.0, [101.0, 198.0, 42.0, 0, 0, 1.5], "Red fire truck beside a grey building."),
    # a lone caption error: the police car is in no neighbouring frame of uav-02
    (
        "uav-02",
        0,
        31.0,
        [102.0, 199.0, 42.0, 0, 0, 1.5],
        "A red fire truck and a police car beside a grey building.",
    ),
    ("uav-02", 0, 50.0, [-300.0, 50.0, 35.0, 0, 0, 0.0], "A green car driving on a highway."),
    ("uav-03", 1, 70.0, [500.0, -80.0, 38.0, 0, 0, 0.0], "A blue sedan parked near a statue."),
    ("uav-03", 1, 75.0, [505.0, -82.0, 38.0, 0, 0, 0.0], "Two pedestrians walking past a statue."),
    ("uav-01", 1, 90.0, [70.5, 1.2, 30.0, 0, 0, 0.0], "An empty basketball court next to trees."),
    (
        "uav-02",
        2,
        110.0,
        [0.0, 0.0, 50.0, 0, 0, 0.0],
        "Empty road with buildings, no vehicles or people.",
    ),
    ("uav-02", 2, 111.0, [5.0, 0.0, 50.0, 0, 0, 0.0], "A yellow taxi waiting at a traffic light."),
    ("uav-02", 2, 111.5, [6.0, 0.0, 50.0, 0, 0, 0.0], "A taxi turning at the traffic light."),
    # uav-02 still over the fire truck's ground: a second frame that shows no police car (and,
    # as a real captioner sometimes does, leaves the truck out)
    ("uav-02", 0, 31.5, [102.5, 199.5, 42.0, 0, 0, 1.5], "A grey building beside an empty road."),
]


@dataclass
class Memory:
    store: object
    embedder: object
    ids: list[int]
    prefix: str


@pytest.fixture(scope="module")
def memory(milvus_server, embedder) -> Iterator[Memory]:
    """The SCENE frames in a fresh global collection on the shared Milvus Lite server.

    Module-scoped (tests only read it) under its own prefix, so it never collides.
    """
    milvus_prefix = "tqa" + uuid.uuid4().hex[:10]
    from services.memory.client import connect
    from services.memory.schemas import MemoryRecord
    from services.memory.store import MemoryStore

    store = MemoryStore(connect(uri=milvus_server.uri), dim=embedder.dim, prefix=milvus_prefix)
    store.ensure_collections()
    vecs = embedder.encode([row[4] for row in SCENE])
    records = [
        MemoryRecord.from_pose(
            id=i + 1, uav_id=u, round=r, frame_index=i, time=t, pose=p, caption=c,
            embedding=vecs[i],
        )
        for i, (u, r, t, p, c) in enumerate(SCENE)
    ]  # fmt: skip
    store.upsert("global", records)
    yield Memory(store, embedder, [r.id for r in records], milvus_prefix)
    store.drop_collections()


@contextmanager
def serve(app: object) -> Iterator[str]:
    """Run ``app`` under uvicorn on a free loopback port (real HTTP); yields its base URL."""
    import uvicorn

    from services.memory.server import free_port

    port = free_port()
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def qa_app(settings: object) -> object:
    """A fresh QA app whose dependencies read ``settings`` (database, Milvus, limits)."""
    from api.app_factory import create_app
    from api.qa import router
    from services.config import get_settings

    app = create_app("LAQA QA (test)", [router])
    app.dependency_overrides[get_settings] = lambda: settings
    return app


def make_settings(tmp_path: Path, uri: str, prefix: str, db_url: str, **kw: object) -> object:
    """Settings for one test, with the database migrated to head."""
    from services.config import Settings
    from services.db.migrate import upgrade

    upgrade(db_url)
    return Settings(
        data_dir=tmp_path / "data", milvus_uri=uri, milvus_collection_prefix=prefix,
        database_url=db_url, **kw,
    )  # fmt: skip


class RoundByRound:
    """The same memory behind only the three per-call tools: no batched text search and no
    batched window query, so the agent falls back to one call per round and per sighting."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def search_text(self, query, *, k):
        return self.inner.search_text(query, k=k)

    def search_position(self, xyz, *, k, radius_m=None):
        return self.inner.search_position(xyz, k=k, radius_m=radius_m)

    def search_time(self, t0, t1, *, k, filters=None):
        return self.inner.search_time(t0, t1, k=k, filters=filters)
