"""Corroboration that knows distance, over a real Milvus Lite server and the real embedder.

A sighting is checked against the same UAV's frames of the same ground, not against every frame
taken within a couple of seconds: a fast UAV at a low frame rate sees an object in one frame
only (its neighbours looked at other ground and cannot contradict it), while a slow UAV that
looked at the same spot for many frames refutes a lone caption error there.
"""

from __future__ import annotations

import uuid

import pytest

from services.memory.retriever import MemoryRetriever
from services.qa.agent import (
    FOOTPRINT_REACH_PER_M,
    MIN_REFUTERS,
    answer_question,
    corroboration_reach_m,
)
from services.qa.reader import Evidence
from tests.qa.conftest import RoundByRound

ALT_M = 40.0  # reach = 0.15 * 40 = 6 m


def _fast() -> list[tuple[str, float, list[float], str]]:
    """25 m/s at 1 frame/s: 25 m between frames, four times the reach."""
    rows = []
    for i in range(9):
        cap = "An empty two-lane road between fields."
        if i == 4:
            cap = "A white ambulance parked on the shoulder of the road."
        rows.append(("uav-fast", float(i), [25.0 * i, 0.0, ALT_M, 0, 0, 0.0], cap))
    return rows


def _slow() -> list[tuple[str, float, list[float], str]]:
    """1 m/s at 2 frames/s over the same street: every frame re-sees the same ground."""
    rows = []
    for i in range(9):
        cap = "A red bus waiting on a street beside shops."
        if i == 4:  # the lone caption error
            cap = "A red bus and a black motorcycle on a street beside shops."
        rows.append(("uav-slow", 100.0 + 0.5 * i, [1000.0 + 0.5 * i, 0.0, ALT_M, 0, 0, 0.0], cap))
    return rows


ROWS = _fast() + _slow()
AMBULANCE_ID = 5  # row 4 of the fast UAV (ids are 1-based)
MOTORCYCLE_ID = 9 + 5


@pytest.fixture(scope="module")
def world(milvus_server, embedder):
    from services.memory.client import connect
    from services.memory.schemas import MemoryRecord
    from services.memory.store import MemoryStore

    store = MemoryStore(
        connect(uri=milvus_server.uri), dim=embedder.dim, prefix="tcor" + uuid.uuid4().hex[:10]
    )
    store.ensure_collections()
    vecs = embedder.encode([r[3] for r in ROWS])
    store.upsert(
        "global",
        [
            MemoryRecord.from_pose(
                id=i + 1,
                uav_id=u,
                round=0,
                frame_index=i,
                time=t,
                pose=p,
                caption=c,
                embedding=vecs[i],
            )
            for i, (u, t, p, c) in enumerate(ROWS)
        ],  # fmt: skip
    )
    yield store, embedder
    store.drop_collections()


@pytest.fixture(params=["batched", "one_per_sighting"])
def retriever(request, world):
    store, embedder = world
    inner = MemoryRetriever(store, embedder)
    return (
        inner if request.param == "batched" else RoundByRound(inner)
    )  # one time query per sighting


def _checked(res) -> dict[int, dict]:
    steps = [s for s in res.trace if s.get("step") == "corroboration"]
    assert len(steps) == 1, res.trace
    return {c["id"]: c for c in steps[0]["checked"]}


def test_a_fast_uavs_single_frame_sighting_counts(retriever):
    res = answer_question(retriever, "Is there an ambulance?")
    assert res.yes_no is True and res.uav_ids == ["uav-fast"]
    assert res.supporting_ids == [AMBULANCE_ID]
    check = _checked(res)[AMBULANCE_ID]
    # frames within 2 s exist (t = 2, 3, 5, 6) but looked at ground 25 m or more away
    assert check == {"id": AMBULANCE_ID, "reach_m": 6.0, "same_ground": 0,
                     "verdict": "uncontradicted"}  # fmt: skip
    where = answer_question(retriever, "Where is the ambulance?")
    assert where.position == [100.0, 0.0, ALT_M]


def test_a_slow_uavs_lone_caption_error_is_refuted(retriever):
    res = answer_question(retriever, "Is there a motorcycle?")
    assert res.yes_no is False
    check = _checked(res)[MOTORCYCLE_ID]
    assert check["verdict"] == "refuted" and check["same_ground"] >= MIN_REFUTERS
    assert any(s.get("step") == "uncorroborated" and MOTORCYCLE_ID in s["ignored"]
               for s in res.trace)  # fmt: skip
    # without the check the same memory says yes: the refutation is what answers no
    trusting = answer_question(retriever, "Is there a motorcycle?", corroborate=False)
    assert trusting.yes_no is True and trusting.supporting_ids == [MOTORCYCLE_ID]
    # what the slow UAV really saw for many frames stands
    bus = answer_question(retriever, "Which UAV saw the red bus?")
    assert bus.uav_ids == ["uav-slow"]


def test_reach_scales_with_height():
    def ev(z: float) -> Evidence:
        return Evidence(1, "", (0.0, 0.0, z, 0.0, 0.0, 0.0), 0.0, "u", 1.0)

    assert corroboration_reach_m(ev(100.0)) == pytest.approx(FOOTPRINT_REACH_PER_M * 100.0)
    assert corroboration_reach_m(ev(200.0)) == pytest.approx(2 * corroboration_reach_m(ev(100.0)))
    assert corroboration_reach_m(ev(0.0)) >= 1.0  # on the ground: still its own spot
