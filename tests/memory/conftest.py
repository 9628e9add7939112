"""Fixtures for the memory store tests: a store on the shared real Milvus Lite server."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from services.memory.schemas import MemoryRecord

CAPTIONS = [
    ("uav-01", 0, "A red fire truck is parked next to the stone bridge."),
    ("uav-01", 0, "Two pedestrians cross an empty parking lot."),
    ("uav-02", 1, "A white ambulance drives along the river road."),
    ("uav-02", 1, "A red fire truck sprays water on a burning warehouse."),
    ("uav-03", 2, "Green trees surround a small pond in the park."),
    ("uav-03", 2, "A yellow school bus waits at the crossing."),
    ("uav-01", 1, "A blue sedan is parked in front of the supermarket."),
    ("uav-02", 2, "Construction cranes stand above an unfinished tower."),
]


@pytest.fixture
def store(milvus_server: object, milvus_prefix: str, embedder: object) -> Iterator[object]:
    from services.config import Settings
    from services.memory.client import connect
    from services.memory.store import MemoryStore

    client = connect(Settings(milvus_uri=milvus_server.uri))  # type: ignore[attr-defined]
    s = MemoryStore(client, dim=embedder.dim, prefix=milvus_prefix, retry_s=1.0)  # type: ignore[attr-defined]
    s.ensure_collections()
    yield s
    s.drop_collections()
    client.close()


def make_records(embedder: object, start_id: int = 1) -> list[MemoryRecord]:
    """Eight frames of three UAVs over rounds 0..2, at x = 100 * i, time = 10 * i seconds."""
    vecs = embedder.encode([c for _, _, c in CAPTIONS])  # type: ignore[attr-defined]
    return [
        MemoryRecord.from_pose(
            id=start_id + i,
            uav_id=uav,
            round=rnd,
            frame_index=i,
            time=10.0 * i,
            pose=[100.0 * i, 5.0, 30.0, 0.0, -1.2, 0.5 * i],
            caption=caption,
            embedding=vecs[i],
        )
        for i, (uav, rnd, caption) in enumerate(CAPTIONS)
    ]
