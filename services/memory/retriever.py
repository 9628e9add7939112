"""The Retriever the QA agent and the GAE examinee search memory through.

It binds a store, an embedder, one collection and a base filter (an exam's memory version and
UAV set), so callers can only narrow what they see, never widen it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from services.errors import InvalidInput
from services.memory.schemas import Collection, MemoryFilter, MemoryHit, merge_filters
from services.memory.store import MemoryStore

MAX_PLANNED = 256  # vectors embed_many keeps for later rounds (a plan holds a handful)


class Retriever(Protocol):
    """Text, position and time retrieval (ReMEmbR's three tools) over one memory view."""

    def search_text(
        self, query: str, *, k: int, filters: MemoryFilter | None = None
    ) -> list[MemoryHit]: ...

    def search_position(
        self,
        xyz: Sequence[float],
        *,
        k: int,
        filters: MemoryFilter | None = None,
        radius_m: float | None = None,
    ) -> list[MemoryHit]: ...

    def search_time(
        self, t0: float, t1: float, *, k: int, filters: MemoryFilter | None = None
    ) -> list[MemoryHit]: ...


class _Encoder(Protocol):
    def encode_one(self, text: str) -> np.ndarray: ...


class MemoryRetriever:
    """``Retriever`` over a ``MemoryStore``; every call is restricted by ``base_filter``."""

    def __init__(
        self,
        store: MemoryStore,
        embedder: _Encoder,
        *,
        collection: Collection = "global",
        base_filter: MemoryFilter | None = None,
    ) -> None:
        store.name(collection)  # validates the collection name
        self.store = store
        self.embedder = embedder
        self.collection: Collection = collection
        self.base_filter = base_filter
        self.calls = 0  # N_ret for the GAE's overhead accounting
        self._planned: dict[str, np.ndarray] = {}  # embed_many's vectors, by query text

    def _filters(self, filters: MemoryFilter | None) -> MemoryFilter | None:
        return merge_filters(self.base_filter, filters)

    def search_text(
        self, query: str, *, k: int, filters: MemoryFilter | None = None
    ) -> list[MemoryHit]:
        if not isinstance(query, str) or not query.strip():
            raise InvalidInput("query must be a non-empty string", details={"field": "query"})
        self.calls += 1
        vec = self._planned.get(query)
        if vec is None:
            vec = self.embedder.encode_one(query)
        return self.store.search_text(self.collection, vec, k=k, filters=self._filters(filters))

    def embed_many(self, queries: Sequence[str]) -> None:
        """Embed queries the caller may search later in one batch; ``search_text`` reuses them.

        One forward pass for a plan's rephrasings, while each is still searched only when
        needed (a Milvus search costs per query vector; a batch of them barely less).
        """
        fresh = [q for q in dict.fromkeys(queries) if isinstance(q, str) and q.strip()]
        fresh = [q for q in fresh if q not in self._planned]
        if not fresh:
            return
        encode = getattr(self.embedder, "encode", None)
        vecs = (
            list(encode(fresh))
            if encode is not None
            else [self.embedder.encode_one(q) for q in fresh]
        )
        self._planned.update(zip(fresh, vecs, strict=True))
        while len(self._planned) > MAX_PLANNED:
            self._planned.pop(next(iter(self._planned)))

    def search_text_many(
        self, queries: Sequence[str], *, k: int, filters: MemoryFilter | None = None
    ) -> list[list[MemoryHit]]:
        """Top-``k`` for each query, embedded in one batch and searched in one Milvus call.

        One round trip, not one pass: Milvus Lite's server CPU for two vectors is about twice
        that of one (``MemoryStore.search_text_many``). Use it for queries all of whose hits
        the caller reads.
        """
        if not queries or any(not isinstance(q, str) or not q.strip() for q in queries):
            raise InvalidInput("queries must be non-empty strings", details={"field": "queries"})
        self.calls += 1
        encode = getattr(self.embedder, "encode", None)
        if encode is not None:
            vecs = list(encode(list(queries)))
        else:
            vecs = [self.embedder.encode_one(q) for q in queries]
        return self.store.search_text_many(
            self.collection, vecs, k=k, filters=self._filters(filters)
        )

    def search_time_windows(
        self,
        windows: Sequence[tuple[str, float, float]],
        *,
        limit: int,
        near: Sequence[tuple[float, float, float]] | None = None,
    ) -> list[MemoryHit]:
        """Frames in any of the ``(uav_id, t0, t1)`` windows (optionally near ``(x, y, r)``)."""
        self.calls += 1
        return self.store.search_time_windows(
            self.collection, windows, limit=limit, filters=self._filters(None), near=near
        )

    def search_position(
        self,
        xyz: Sequence[float],
        *,
        k: int,
        filters: MemoryFilter | None = None,
        radius_m: float | None = None,
    ) -> list[MemoryHit]:
        self.calls += 1
        return self.store.search_position(
            self.collection, xyz, k=k, filters=self._filters(filters), radius_m=radius_m
        )

    def search_time(
        self, t0: float, t1: float, *, k: int, filters: MemoryFilter | None = None
    ) -> list[MemoryHit]:
        self.calls += 1
        return self.store.search_time(self.collection, t0, t1, k=k, filters=self._filters(filters))
