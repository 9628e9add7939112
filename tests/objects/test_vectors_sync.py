"""The instance collection is written lazily: a sync mark, bulk rows, and readers that need it."""

from __future__ import annotations

from typing import Any

from services.objects import service, vectors
from services.objects.index import index_version, sync_vectors
from tests.objects.conftest import SCENE, Env


def test_deferred_rows_are_synced_by_a_reader_that_needs_milvus(env: Env, monkeypatch: Any) -> None:
    env.upload(SCENE)
    with env.session() as s:
        version = index_version(s)
        assert vectors.synced_version(env.store) < version  # uploads wrote no Milvus rows
        # an index too big for the in-process matrix is searched in Milvus: the read syncs it
        monkeypatch.setattr(service, "LOCAL_MAX_INSTANCES", 0)
        hits = service.search_objects(
            s, store=env.store, embedder=env.embedder, text="scooter", min_similarity=0.9
        )
        assert [h.object.label for h in hits] == ["scooter"]
        assert vectors.synced_version(env.store) == version
        assert sync_vectors(s, store=env.store, embedder=env.embedder) == 0  # nothing new
        # the mark row is never a hit
        vec = service.phrase_vectors(env.embedder, ["scooter"])["scooter"]
        found = vectors.search(env.store, vec, k=100)
        assert found and all(i != vectors.MARK_ID for i, _ in found)
        n_instances = len(service.search_objects(s, store=env.store, embedder=env.embedder))
        assert len(found) == n_instances
