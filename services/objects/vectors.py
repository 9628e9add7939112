"""``<prefix>_objects``: one Milvus row per object instance, its label embedding for text search.

Written lazily (``services.objects.index.sync_vectors``): a row with id :data:`MARK_ID`
records the object-index version the collection holds every instance of, so the rows of
instances touched since are found in SQL (``object_instances.version``) and written in bulk,
durably and from any process, instead of one Milvus round trip per ingested batch.

It goes through the memory store's client and its retry / error translation (``_call``), so a
Milvus restart looks the same here as for the frame collections.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from pymilvus import DataType, MilvusClient

from services.memory.store import MAX_K, MemoryStore
from services.objects.models import MAX_PHRASE_CHARS

_ensured: set[tuple[int, str]] = set()
MARK_ID = -1  # the sync mark's row: its label is "synced:<index version>"
_MARK_PREFIX = "synced:"


def collection_name(store: MemoryStore) -> str:
    return f"{store.prefix}_objects"


def ensure(store: MemoryStore) -> str:
    """Create (once per process and client) and load the instance collection; its name."""
    name = collection_name(store)
    key = (id(store.client), name)
    if key in _ensured:
        return name
    if not store._call(store.client.has_collection, name):
        schema = MilvusClient.create_schema(auto_id=False, enable_dynamic_field=False)
        schema.add_field("id", DataType.INT64, is_primary=True)
        schema.add_field("label", DataType.VARCHAR, max_length=4 * MAX_PHRASE_CHARS)
        schema.add_field("embedding", DataType.FLOAT_VECTOR, dim=store.dim)
        params = store.client.prepare_index_params()
        params.add_index("embedding", index_type="FLAT", metric_type="IP")
        store._call(store.client.create_collection, name, schema=schema, consistency_level="Strong")
        # declared, not waited for (as MemoryStore.ensure_collections: pymilvus polls at 0.5 s)
        store._call(store.client.create_index, name, params, sync=False)
    store._call(store.client.load_collection, name)
    _ensured.add(key)
    return name


def upsert(store: MemoryStore, rows: Sequence[dict[str, Any]]) -> None:
    """Write ``{id, label, embedding}`` rows (idempotent by instance id).

    Not flushed: the collection is small (one row per instance) and a growing segment is
    searched exactly; a flush per upload would cost more than the update itself.
    """
    if not rows:
        return
    name = ensure(store)
    data = [
        {
            "id": int(r["id"]),
            "label": str(r["label"]),
            "embedding": [float(v) for v in np.asarray(r["embedding"], dtype=np.float32)],
        }
        for r in rows
    ]
    for start in range(0, len(data), 1000):
        store._call(store.client.upsert, name, data[start : start + 1000])


def search(store: MemoryStore, vec: np.ndarray, *, k: int) -> list[tuple[int, float]]:
    """``(instance id, cosine similarity)`` of the ``k`` nearest labels, best first."""
    name = ensure(store)
    res = store._call(
        store.client.search,
        name,
        data=[[float(v) for v in vec]],
        anns_field="embedding",
        limit=max(1, min(int(k), MAX_K)),
        output_fields=["id"],
        filter=f"id != {MARK_ID}",
    )
    rows = list(res[0]) if res else []
    return [(int(r["id"]), float(r["distance"])) for r in rows]


def synced_version(store: MemoryStore) -> int:
    """The index version the collection was last synced to (0: never)."""
    name = ensure(store)
    rows = store._call(store.client.get, name, ids=[MARK_ID], output_fields=["label"])
    for r in rows or ():
        label = str(r.get("label", ""))
        if label.startswith(_MARK_PREFIX):
            return int(label[len(_MARK_PREFIX) :])
    return 0


def mark_synced(store: MemoryStore, version: int) -> None:
    """Record that every instance of index ``version`` has its row."""
    upsert(
        store,
        [{"id": MARK_ID, "label": f"{_MARK_PREFIX}{int(version)}", "embedding": _zero(store)}],
    )


def _zero(store: MemoryStore) -> np.ndarray:
    return np.zeros(store.dim, dtype=np.float32)


def drop(store: MemoryStore) -> None:
    """Drop the collection (rebuild)."""
    name = collection_name(store)
    if store._call(store.client.has_collection, name):
        store._call(store.client.drop_collection, name)
    _ensured.discard((id(store.client), name))
