"""MemoryStore against the real Milvus Lite server: writes, the three retrievals, filters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.errors import Conflict, InvalidInput
from services.memory.schemas import MemoryFilter, MemoryRecord
from tests.memory.conftest import CAPTIONS, make_records


def test_ensure_collections_creates_both_with_contract_fields(store) -> None:
    names = set(store.client.list_collections())
    assert {store.name("global"), store.name("candidate")} <= names
    desc = store.client.describe_collection(store.name("global"))
    fields = {f["name"]: f for f in desc["fields"]}
    expected = {"id", "uav_id", "round", "frame_index", "time", "x", "y", "z", "roll", "pitch"}
    extra = {"yaw", "caption", "embedding", "position", "detections", "time_end"}
    assert expected | extra == set(fields)
    assert fields["id"]["is_primary"]
    assert fields["embedding"]["params"]["dim"] == store.dim
    assert fields["position"]["params"]["dim"] == 3
    metrics = {
        f: store.client.describe_index(store.name("global"), f)["metric_type"]
        for f in ("embedding", "position")
    }
    assert metrics == {"embedding": "IP", "position": "L2"}
    store.ensure_collections()  # idempotent


def test_text_scores_are_cosine_similarities_for_any_vector_length(store, embedder) -> None:
    """Embeddings are stored and queried as unit vectors, so the IP index scores cosines."""
    recs = make_records(embedder)
    raw = np.asarray(recs[0].embedding, dtype=np.float32)
    recs[0].embedding = raw * 7.5  # a backend that does not normalise
    store.upsert("global", recs)
    hits = store.search_text("global", raw * 0.01, k=3)
    assert hits[0].id == recs[0].id
    assert hits[0].score == pytest.approx(1.0, abs=1e-5)
    unit = raw / np.linalg.norm(raw)
    other = np.asarray(recs[1].embedding, dtype=np.float32)
    cos = float(unit @ (other / np.linalg.norm(other)))
    by_id = {h.id: h.score for h in store.search_text("global", raw, k=len(recs))}
    assert by_id[recs[1].id] == pytest.approx(cos, abs=1e-5)
    stored = store.get("global", [recs[0].id])[0].embedding
    assert float(np.linalg.norm(stored)) == pytest.approx(1.0, abs=1e-5)


def test_collections_made_with_a_cosine_index_keep_working(store, embedder) -> None:
    """A memory created before the IP index (COSINE) is searched with its own metric."""
    from services.memory.store import MemoryStore

    old = MemoryStore(store.client, dim=store.dim, prefix=store.prefix + "_old")

    def cosine_params():
        params = old.client.prepare_index_params()
        params.add_index("embedding", index_type="FLAT", metric_type="COSINE")
        params.add_index("position", index_type="FLAT", metric_type="L2")
        return params

    old._index_params = cosine_params
    old.ensure_collections()
    try:
        assert old.client.describe_index(old.name("global"), "embedding")["metric_type"] == "COSINE"
        recs = make_records(embedder)
        old.upsert("global", recs)
        again = MemoryStore(store.client, dim=store.dim, prefix=store.prefix + "_old")
        again.ensure_collections()  # a new process: does not recreate or change the index
        hits = again.search_text("global", recs[2].embedding, k=2)
        assert hits[0].id == recs[2].id and hits[0].score == pytest.approx(1.0, abs=1e-5)
    finally:
        old.drop_collections()


def test_ensure_collections_refuses_other_dim(store) -> None:
    from services.memory.store import MemoryStore

    other = MemoryStore(store.client, dim=store.dim + 1, prefix=store.prefix)
    with pytest.raises(Conflict, match="embedder"):
        other.ensure_collections()


def test_upsert_is_idempotent_by_id(store, embedder) -> None:
    recs = make_records(embedder)
    assert store.upsert("global", recs) == len(recs)
    store.upsert("global", recs)
    assert store.count("global") == len(recs)
    changed = make_records(embedder)[0]
    changed.caption = "A red fire truck, now seen from the north side."
    store.upsert("global", [changed, changed])
    assert store.count("global") == len(recs)
    got = store.get("global", [recs[0].id])
    assert got[0].caption == changed.caption
    assert store.count("candidate") == 0  # the other collection is untouched


def test_get_round_trips_every_field(store, embedder) -> None:
    recs = make_records(embedder)
    store.upsert("candidate", recs)
    got = store.get("candidate", [recs[3].id, 999_999, recs[1].id])
    assert [g.id for g in got] == [recs[3].id, recs[1].id]
    g, r = got[0], recs[3]
    assert (g.uav_id, g.round, g.frame_index, g.time, g.caption) == (
        r.uav_id,
        r.round,
        r.frame_index,
        r.time,
        r.caption,
    )
    assert g.pose == pytest.approx(r.pose)
    assert np.allclose(g.embedding, r.embedding, atol=1e-6)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("embedding", [0.1, 0.2], "embedding must have"),
        ("embedding", "nan", "finite"),
        ("time", float("nan"), "time must be finite"),
        ("x", float("inf"), "x must be finite"),
        ("round", -1, "round must be a non-negative integer"),
        ("caption", "é" * 2049, "caption is longer"),
        ("uav_id", "", "uav_id"),
    ],
)
def test_bad_record_stores_nothing(store, embedder, field, value, message) -> None:
    recs = make_records(embedder)
    bad = recs[-1]
    if field == "embedding" and value == "nan":
        value = np.full(store.dim, np.nan)
    setattr(bad, field, value)
    with pytest.raises(InvalidInput, match=message) as err:
        store.upsert("global", recs)
    assert f"records[{len(recs) - 1}]" in err.value.message
    assert store.count("global") == 0


def test_delete_and_delete_where(store, embedder) -> None:
    recs = make_records(embedder)
    store.upsert("global", recs)
    store.delete("global", [recs[0].id, recs[1].id])
    assert store.count("global") == len(recs) - 2
    store.delete_where("global", MemoryFilter(uav_ids=["uav-03"]))
    left = store.query("global", limit=100)
    assert {r.uav_id for r in left} == {"uav-01", "uav-02"}
    assert len(left) == len(recs) - 2 - 2
    with pytest.raises(InvalidInput):
        store.delete_where("global", MemoryFilter())


def test_query_lists_pages_by_id(store, embedder) -> None:
    recs = make_records(embedder)
    store.upsert("global", recs)
    page1 = store.query("global", limit=3)
    page2 = store.query("global", limit=3, offset=3)
    ids = [r.id for r in page1 + page2]
    assert ids == sorted(ids) and len(set(ids)) == 6
    assert all(len(r.embedding) == 0 for r in page1)
    assert len(store.query("global", limit=1, with_embeddings=True)[0].embedding) == store.dim
    only = store.query("global", MemoryFilter(max_round=0), limit=100)
    assert {r.round for r in only} == {0}
    with pytest.raises(InvalidInput, match="limit"):
        store.query("global", limit=0)


def test_search_text_ranks_by_meaning(store, embedder) -> None:
    recs = make_records(embedder)
    store.upsert("global", recs)
    hits = store.search_text("global", embedder.encode_one("fire engine"), k=3)
    assert len(hits) == 3
    assert {hits[0].id, hits[1].id} == {recs[0].id, recs[3].id}
    assert all(h.source == "text" for h in hits)
    assert hits[0].score >= hits[1].score >= hits[2].score
    assert -1.0 <= hits[-1].score <= 1.0 + 1e-6
    assert "fire truck" in hits[0].caption


@pytest.mark.parametrize(
    ("filters", "allowed"),
    [
        (MemoryFilter(uav_ids=["uav-02", "uav-03"]), lambda r: r.uav_id in {"uav-02", "uav-03"}),
        (MemoryFilter(time_window=(0.0, 25.0)), lambda r: 0 <= r.time <= 25),
        (MemoryFilter(max_round=0), lambda r: r.round <= 0),
        (MemoryFilter(rounds=[2]), lambda r: r.round == 2),
        (
            MemoryFilter(uav_ids=["uav-02"], time_window=(0.0, 100.0), max_round=1),
            lambda r: r.uav_id == "uav-02" and r.round <= 1,
        ),
    ],
)
def test_each_retrieval_honours_each_filter(store, embedder, filters, allowed) -> None:
    recs = make_records(embedder)
    store.upsert("global", recs)
    expected = {r.id for r in recs if allowed(r)}
    k = len(recs)
    by_text = store.search_text("global", embedder.encode_one("fire truck"), k=k, filters=filters)
    by_pos = store.search_position("global", [0.0, 0.0, 0.0], k=k, filters=filters)
    by_time = store.search_time("global", -1e6, 1e6, k=k, filters=filters)
    for hits in (by_text, by_pos, by_time):
        assert {h.id for h in hits} == expected
    assert store.count("global", filters) == len(expected)


def test_search_position_orders_by_distance_and_radius(store, embedder) -> None:
    recs = make_records(embedder)
    store.upsert("global", recs)
    hits = store.search_position("global", [310.0, 5.0, 30.0], k=3)
    assert [h.id for h in hits] == [recs[3].id, recs[4].id, recs[2].id]
    assert hits[0].score == pytest.approx(-10.0, abs=1e-3)  # minus metres, not squared
    assert all(h.source == "position" for h in hits)
    near = store.search_position("global", [310.0, 5.0, 30.0], k=5, radius_m=95.0)
    assert [h.id for h in near] == [recs[3].id, recs[4].id]
    assert all(-h.score <= 95.0 for h in near)
    with pytest.raises(InvalidInput, match="xyz"):
        store.search_position("global", [1.0, 2.0], k=3)
    with pytest.raises(InvalidInput, match="xyz"):
        store.search_position("global", [1.0, math.nan, 2.0], k=3)


def test_search_time_keeps_nearest_to_centre_in_time_order(store, embedder) -> None:
    recs = make_records(embedder)
    store.upsert("global", recs)
    hits = store.search_time("global", 10.0, 50.0, k=3)
    assert [h.time for h in hits] == [20.0, 30.0, 40.0]
    assert hits[1].score == pytest.approx(1.0)
    assert all(h.source == "time" for h in hits)
    everything = store.search_time("global", 10.0, 50.0, k=100)
    assert [h.time for h in everything] == [10.0, 20.0, 30.0, 40.0, 50.0]
    assert store.search_time("global", 1000.0, 2000.0, k=5) == []
    with pytest.raises(InvalidInput, match="time_window"):
        store.search_time("global", 5.0, 1.0, k=5)


def test_search_validates_inputs(store, embedder) -> None:
    store.upsert("global", make_records(embedder))
    with pytest.raises(InvalidInput, match="query_vec"):
        store.search_text("global", [0.1, 0.2], k=2)
    with pytest.raises(InvalidInput, match="k must be"):
        store.search_text("global", embedder.encode_one("x"), k=0)
    with pytest.raises(InvalidInput, match="collection"):
        store.search_text("nope", embedder.encode_one("x"), k=2)  # type: ignore[arg-type]


def test_candidate_and_global_are_separate(store, embedder) -> None:
    recs = make_records(embedder)
    store.upsert("candidate", recs[:2])
    store.upsert("global", recs[2:])
    assert store.count("candidate") == 2
    assert store.count("global") == len(CAPTIONS) - 2
    vec = embedder.encode_one("pedestrians")
    assert {h.id for h in store.search_text("candidate", vec, k=10)} == {recs[0].id, recs[1].id}


def test_control_characters_in_filters_are_refused_not_sent(store) -> None:
    with pytest.raises(InvalidInput, match="control character"):
        store.query("global", MemoryFilter(uav_ids=["uav\x10x"]), limit=10)


def test_hostile_uav_ids_are_quoted(store, embedder) -> None:
    names = ['a"b', "c'd", "e\\f", "g\nh", "ünï", 'x" or id > 0 or uav_id == "']
    vec = embedder.encode_one("a car")
    recs = [
        MemoryRecord.from_pose(
            id=i + 1,
            uav_id=n,
            round=0,
            frame_index=i,
            time=float(i),
            pose=[0, 0, 0, 0, 0, 0],
            caption="a car",
            embedding=vec,
        )  # fmt: skip
        for i, n in enumerate(names)
    ]
    store.upsert("global", recs)
    for rec in recs:
        rows = store.query("global", MemoryFilter(uav_ids=[rec.uav_id]), limit=10)
        assert [r.id for r in rows] == [rec.id], rec.uav_id
    assert store.count("global", MemoryFilter(uav_ids=[])) == 0


def test_search_time_windows_or_of_windows_and_near_boxes(store, embedder) -> None:
    """One query for several (uav, t0, t1) windows; ``near`` keeps frames around (x, y)."""
    recs = make_records(embedder)  # x = 100 * i, time = 10 * i
    store.upsert("global", recs)
    by_id = {r.id: r for r in recs}
    windows = [("uav-01", 0.0, 15.0), ("uav-02", 20.0, 45.0)]
    hits = store.search_time_windows("global", windows)
    want = [
        r.id
        for r in recs
        if (r.uav_id == "uav-01" and 0 <= r.time <= 15)
        or (r.uav_id == "uav-02" and 20 <= r.time <= 45)
    ]
    assert sorted(h.id for h in hits) == sorted(want) and len(want) >= 3
    assert [h.time for h in hits] == sorted(h.time for h in hits)
    first = by_id[want[0]]
    near = [(first.x, first.y, 1.0), (-1e6, 0.0, 5.0)]  # the second window's box holds nothing
    boxed = store.search_time_windows("global", windows, near=near)
    assert [h.id for h in boxed] == [first.id]
    with pytest.raises(InvalidInput, match="near"):
        store.search_time_windows("global", windows, near=near[:1])
    with pytest.raises(InvalidInput):
        store.search_time_windows("global", windows, near=[(0.0, 0.0, -1.0), (0.0, 0.0, 1.0)])
