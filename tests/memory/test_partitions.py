"""Per-round partitions, scalar indexes and keyframe intervals of the memory collections
(issue #23), on the shared real Milvus Lite server."""

from __future__ import annotations

import dataclasses
from typing import Any

from services.memory.schemas import MemoryFilter
from services.memory.store import INDEXED_SCALARS, partition_name
from tests.memory.conftest import make_records


def test_rows_land_in_their_rounds_partition_and_filters_read_only_those(
    store: Any, embedder: Any
) -> None:
    recs = make_records(embedder)  # rounds 0, 0, 1, 1, 2, 2, 1, 2
    store.upsert("global", recs)
    assert store.rounds("global") == [0, 1, 2]
    name = store.name("global")
    for r in (0, 1, 2):
        rows = store.client.query(
            name, filter="id > 0", output_fields=["round"], partition_names=[partition_name(r)]
        )
        assert {row["round"] for row in rows} == {r}
        assert len(rows) == sum(rec.round == r for rec in recs)
    vec = embedder.encode_one("a red fire truck")
    hits = store.search_text("global", vec, k=8, filters=MemoryFilter(rounds=[1]))
    assert sorted(h.id for h in hits) == sorted(r.id for r in recs if r.round == 1)
    hits = store.search_text("global", vec, k=8, filters=MemoryFilter(max_round=0))
    assert sorted(h.id for h in hits) == [1, 2]
    assert store.search_text("global", vec, k=8, filters=MemoryFilter(rounds=[7])) == []
    assert store.count("global", MemoryFilter(max_round=1)) == 5


def test_scalar_fields_are_indexed(store: Any) -> None:
    name = store.name("global")
    assert set(INDEXED_SCALARS) <= set(store.client.list_indexes(name))
    for field in INDEXED_SCALARS:
        assert store.client.describe_index(name, field)["index_type"] == "INVERTED"


def test_a_row_that_changes_round_leaves_its_old_partition(store: Any, embedder: Any) -> None:
    recs = make_records(embedder)
    store.upsert("candidate", recs)
    moved = dataclasses.replace(recs[0], round=2)  # a pilot re-sent in a later round
    store.upsert("candidate", [moved])
    assert store.count("candidate") == len(recs)
    assert 1 not in {r.id for r in store.query("candidate", MemoryFilter(rounds=[0]))}
    assert store.get("candidate", [1])[0].round == 2


def test_drop_rounds_removes_their_rows(store: Any, embedder: Any) -> None:
    recs = make_records(embedder)
    store.upsert("global", recs)
    assert store.drop_rounds("global", [0, 1, 5]) == 2
    assert store.rounds("global") == [2]
    assert sorted(r.id for r in store.query("global")) == [r.id for r in recs if r.round == 2]


def test_a_keyframe_interval_matches_windows_inside_it(store: Any, embedder: Any) -> None:
    recs = make_records(embedder)  # times 0, 10, ..., 70
    key = dataclasses.replace(recs[2], time_end=28.0)  # stands for frames up to t = 28
    store.upsert("global", [key, *recs[3:]])
    inside = store.search_time("global", 24.0, 26.0, k=5)
    assert [h.id for h in inside] == [key.id] and inside[0].time_end == 28.0
    assert store.count("global", MemoryFilter(time_window=(25.0, 31.0))) == 2  # key + t=30
    assert store.count("global", MemoryFilter(time_window=(28.5, 29.5))) == 0
    assert store.get("global", [recs[3].id])[0].time_end is None  # a plain frame: an instant


class _LostReply:
    """The real client whose insert lands and then loses its reply (a reset connection)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.inserts = 0

    def insert(self, *args: Any, **kwargs: Any) -> Any:
        self.inserts += 1
        self.inner.insert(*args, **kwargs)
        raise ConnectionError("injected: reply lost after the insert landed")

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def test_new_rows_are_inserted_and_a_lost_insert_reply_doubles_nothing(
    store: Any, embedder: Any
) -> None:
    recs = make_records(embedder)
    store.upsert("global", recs[:4], new=True)
    assert store.count("global") == 4
    lossy = _LostReply(store.client)
    store.client = store._parts.client = lossy
    store.upsert("global", recs[4:], new=True)  # the insert landed; the upsert overwrites it
    assert lossy.inserts == 2  # one per round of recs[4:] (rounds 2 and 1), none retried
    assert store.count("global") == len(recs)
    assert sorted(r.id for r in store.query("global")) == sorted(r.id for r in recs)
