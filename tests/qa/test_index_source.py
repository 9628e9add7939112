"""``/ask`` over the object-instance index: frames uploaded through ingestion (whose hook fuses
them into instances), questions answered from ``services.objects.search_objects``."""

from __future__ import annotations

import pytest

from services.qa import service
from services.qa.schemas import AskRequest

pytest.importorskip("services.objects.service")

from tests.objects.conftest import SCENE, make_env  # noqa: E402


@pytest.fixture
def indexed(tmp_path, milvus_server, embedder, milvus_prefix, sqlite_url):
    env = make_env(sqlite_url, tmp_path, milvus_server, embedder, milvus_prefix)
    env.upload(SCENE)
    yield env
    from services.objects import vectors

    vectors.drop(env.store)
    env.store.drop_collections()


def _ask(env, question: str, **kw):
    with env.session() as s:
        return service.ask(
            s, store=env.store, embedder=env.embedder, settings=env.settings,
            request=AskRequest(question=question, **kw),
        )  # fmt: skip


def _count(env) -> int:
    ans = _ask(env, "How many fire trucks were seen?")
    assert any(t.get("tool") == "search_objects" for t in ans.trace)
    assert ans.objects and {o.source for o in ans.objects} == {"index"}
    return ans.count if ans.type == "count" else ans.best_guess["count"]


def test_counts_and_uav_sets_come_from_the_index(indexed):
    # the truck on the bridge is one caption mention: a likely error, not counted (the frame
    # path's rule) until a second frame shows it
    assert _count(indexed) == 1
    indexed.upload([("uav-02", 1, 131.0, (702.0, 201.0, 42.0), "A red fire truck on a bridge.")],
                   start_index=100)  # fmt: skip
    assert _count(indexed) == 2
    which = _ask(indexed, "Which drones saw a fire truck?")
    got = which.uav_ids if which.type == "which" else which.best_guess["uav_ids"]
    assert got == ["uav-01", "uav-02"]
    # memory version 0 holds only uav-01's round
    m0 = _ask(indexed, "Which drones saw a fire truck?", memory_version=0)
    got = m0.uav_ids if m0.type == "which" else m0.best_guess["uav_ids"]
    assert got == ["uav-01"]


def test_an_update_after_a_search_is_searchable(indexed):
    """The per-process label table is keyed by the index version: a new upload is seen."""
    from services.objects.service import search_objects

    def find(text: str) -> list:
        with indexed.session() as s:
            return search_objects(s, store=indexed.store, embedder=indexed.embedder, text=text)

    assert not find("ambulance")
    indexed.upload([("uav-03", 2, 300.0, (50.0, 50.0, 40.0), "A white ambulance on a road.")],
                   start_index=100)  # fmt: skip
    assert [h.object.label for h in find("ambulance")] == ["ambulance"]


def test_describe_over_the_index_names_things_not_places(indexed):
    """The window's frames are read (no "no frame I read" refusal) and places stay out."""
    ans = _ask(indexed, "What did UAV 1 see around t = 11 s?", min_confidence=0)
    assert ans.type == "describe", ans.answer
    names = {o.label for o in ans.objects}
    assert any("fire" in n for n in names)
    assert not names & {"intersection", "road"}  # places, as on the frame path


def test_a_lone_sighting_adds_no_uav_to_an_index_instance(indexed):
    """The frame path's corroboration rule on index instances: uav-03's one frame of the
    ambulance that uav-01 saw in four is taken for a caption error."""
    rows = [("uav-01", 2, 300.0 + i, (50.0 + i, 50.0, 40.0), "A white ambulance on a road.")
            for i in range(4)]  # fmt: skip
    rows.append(("uav-03", 2, 302.5, (52.0, 51.0, 40.0), "A white ambulance on a road."))
    indexed.upload(rows, start_index=100)
    which = _ask(indexed, "Which drones saw the ambulance?", min_confidence=0)
    assert which.uav_ids == ["uav-01"], which.answer
