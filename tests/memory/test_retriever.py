"""MemoryRetriever: embeds the query itself and can only narrow its base filter."""

from __future__ import annotations

import pytest

from services.errors import InvalidInput
from services.memory.retriever import MemoryRetriever, Retriever
from services.memory.schemas import MemoryFilter
from tests.memory.conftest import make_records


def test_retriever_embeds_and_searches(store, embedder) -> None:
    recs = make_records(embedder)
    store.upsert("global", recs)
    r: Retriever = MemoryRetriever(store, embedder)
    hits = r.search_text("school bus", k=1)
    assert hits[0].id == recs[5].id and hits[0].source == "text"
    assert r.search_position([0.0, 5.0, 30.0], k=1)[0].id == recs[0].id
    assert [h.time for h in r.search_time(0.0, 20.0, k=5)] == [0.0, 10.0, 20.0]
    assert r.calls == 3  # type: ignore[attr-defined]
    with pytest.raises(InvalidInput, match="query"):
        r.search_text("  ", k=1)


def test_base_filter_cannot_be_widened(store, embedder) -> None:
    recs = make_records(embedder)
    store.upsert("global", recs)
    base = MemoryFilter(max_round=1, uav_ids=["uav-01", "uav-02"])
    r = MemoryRetriever(store, embedder, base_filter=base)
    wide = MemoryFilter(uav_ids=["uav-03"])  # asks for a UAV outside the base set
    assert r.search_text("school bus", k=8, filters=wide) == []
    visible = {x.id for x in recs if x.round <= 1 and x.uav_id in {"uav-01", "uav-02"}}
    assert {h.id for h in r.search_text("fire truck", k=8)} == visible
    assert {h.id for h in r.search_position([0, 0, 0], k=8)} == visible
    assert {h.id for h in r.search_time(-1, 1000, k=8)} == visible
    narrowed = r.search_time(-1, 1000, k=8, filters=MemoryFilter(time_window=(0, 15)))
    assert {h.time for h in narrowed} <= {0.0, 10.0}


def test_retriever_on_candidate_collection(store, embedder) -> None:
    recs = make_records(embedder)
    store.upsert("candidate", recs[:3])
    r = MemoryRetriever(store, embedder, collection="candidate")
    assert len(r.search_text("vehicle", k=10)) == 3
    with pytest.raises(InvalidInput, match="collection"):
        MemoryRetriever(store, embedder, collection="other")  # type: ignore[arg-type]
