"""A small real world for GAE tests: a migrated database, Milvus collections, ingested frames.

Frames go in through the ingestion service (the real write path: SQL rows, embeddings, Milvus);
M0 frames are global memory of round 0, pilots are candidate frames of round 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from services.blobs import FileBlobStore
from services.config import Settings
from services.db.migrate import upgrade
from services.db.session import make_engine, session_scope
from services.ingestion.schemas import FrameMeta, UavCreate
from services.ingestion.service import FrameInput, IngestContext, ingest_frames, upsert_uav
from services.memory.client import connect
from services.memory.store import MemoryStore

# Scene captions: M0 saw the street with the red car; candidates add what M0 lacks.
M0_CAPTIONS = [
    "A red car parked on the road next to a building.",
    "A wide road with a white van and trees.",
    "A parking lot with a red car and a bus.",
]
NOVEL_CAPTIONS = [
    "A purple car stopped at the intersection.",
    "A yellow taxi waiting near a fountain.",
    "An orange traffic cone on the road near a fire hydrant.",
    "A pedestrian crossing the street next to an ambulance.",
]


@dataclass
class World:
    settings: Settings
    engine: Any
    store: MemoryStore
    embedder: Any
    ctx: IngestContext

    def add_uav(self, uav_id: str) -> None:
        with session_scope(self.engine) as s:
            upsert_uav(s, data=UavCreate(id=uav_id))

    def ingest(
        self,
        uav_id: str,
        captions: Sequence[str],
        *,
        target: str,
        round_id: int,
        start_index: int = 0,
        x0: float = 0.0,
        spacing_m: float = 200.0,
    ) -> None:
        items = [
            FrameInput(
                meta=FrameMeta(
                    index=start_index + i,
                    time=float(start_index + i),
                    pose=[x0 + spacing_m * i, 0.0, 30.0, 0.0, 0.0, 0.0],
                    caption=c,
                    payload_bits=8_000_000,
                ),
                field=f"frames[{i}]",
            )
            for i, c in enumerate(captions)
        ]
        with session_scope(self.engine) as s:
            ingest_frames(s, self.ctx, uav_id=uav_id, items=items, target=target, round_id=round_id)


def make_world(settings: Settings, embedder: Any) -> World:
    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    prefix = settings.milvus_collection_prefix
    store = MemoryStore(connect(settings), dim=embedder.dim, prefix=prefix)
    store.ensure_collections()
    blobs = FileBlobStore(settings.blob_root)  # type: ignore[arg-type]
    ctx = IngestContext(store=store, embedder=embedder, blobs=blobs, settings=settings)
    return World(settings=settings, engine=engine, store=store, embedder=embedder, ctx=ctx)


def standard_world(settings: Settings, embedder: Any) -> World:
    """M0 = uav-m's street; uav-a repeats M0, uav-b brings four novel objects (round 1)."""
    w = make_world(settings, embedder)
    for u in ("uav-m", "uav-a", "uav-b"):
        w.add_uav(u)
    w.ingest("uav-m", M0_CAPTIONS, target="global", round_id=0)
    # uav-a flies the same street as M0 and sees the same things
    w.ingest("uav-a", M0_CAPTIONS, target="candidate", round_id=1)
    w.ingest("uav-b", NOVEL_CAPTIONS, target="candidate", round_id=1, x0=5000.0)
    return w
