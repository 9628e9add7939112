"""The extractive agent over a real Milvus Lite server and the real embedding model."""

from __future__ import annotations

import pytest

from services.memory.retriever import MemoryRetriever
from services.memory.schemas import MemoryFilter
from services.qa.agent import answer_question
from services.qa.scoring import judge
from tests.qa.conftest import RoundByRound


def ret(memory, **filters) -> MemoryRetriever:
    f = MemoryFilter(**filters) if filters else None
    return MemoryRetriever(memory.store, memory.embedder, base_filter=f)


def test_presence_yes_and_no(memory):
    yes = answer_question(ret(memory), "Was a fire engine spotted anywhere?")
    assert yes.type == "yes_no" and yes.yes_no is True
    assert set(yes.uav_ids) == {"uav-01", "uav-02"}
    assert yes.supporting_ids and set(yes.supporting_ids) <= {1, 2, 3, 4}
    assert yes.evidence[0].memory_id in yes.supporting_ids

    no = answer_question(ret(memory), "Is there a red car?")
    assert no.yes_no is False
    assert no.rounds >= 2  # rephrased before saying no
    assert [s for s in no.trace if s.get("tool") == "search_text"][1]["args"]["query"] != (
        "Is there a red car?"
    )


def test_colour_is_respected(memory):
    assert answer_question(ret(memory), "Is there a blue car?").yes_no is True
    assert answer_question(ret(memory), "Is there a purple car?").yes_no is False


def test_where_which_when(memory):
    where = answer_question(ret(memory), "Where exactly is the fire truck?")
    assert where.type == "where" and where.position_source == "observer_pose"
    assert judge("where", {"position": [102.0, 201.0]}, where.as_dict())
    assert not any(s.get("tool") == "search_position" for s in where.trace)  # 3 sightings do

    which = answer_question(ret(memory), "Which drone filmed the statue?")
    assert which.type == "which" and which.uav_ids == ["uav-03"]

    when = answer_question(ret(memory), "When did the taxi appear?")
    assert when.type == "when" and when.time == pytest.approx(111.0)

    court = answer_question(ret(memory), "Could you take me to the basketball court?")
    assert court.position == [70.5, 1.2, 30.0]
    # one sighting is corroborated with a position-tool round around it
    assert any(s.get("tool") == "search_position" for s in court.trace)


def test_filters_limit_what_the_agent_sees(memory):
    only3 = answer_question(ret(memory, uav_ids=["uav-03"]), "Is there a fire truck?")
    assert only3.yes_no is False
    m0 = answer_question(ret(memory, max_round=0), "Is there a taxi?")  # the taxi joined in round 2
    assert m0.yes_no is False
    assert answer_question(ret(memory, max_round=2), "Is there a taxi?").yes_no is True
    early = answer_question(ret(memory, time_window=(0.0, 20.0)), "Which UAV saw the fire truck?")
    assert early.uav_ids == ["uav-01"]


def test_unknown_question_returns_evidence_honestly(memory):
    res = answer_question(ret(memory), "What is the meaning of life?")
    assert res.type == "unknown" and res.yes_no is None and res.position is None
    assert res.rounds == 1 and res.evidence  # what it found is still shown


def test_bounded_rounds_and_timeout(memory):
    res = answer_question(ret(memory), "Is there a tractor?", max_rounds=1)
    assert res.rounds == 1 and res.yes_no is False
    res = answer_question(ret(memory), "Is there a tractor?", timeout_s=0.0)
    assert res.rounds == 0 and any(s.get("step") == "timeout" for s in res.trace)


def test_lone_caption_errors_are_not_trusted(memory):
    res = answer_question(ret(memory), "Is there a police car?")
    assert res.yes_no is False
    assert any(s.get("step") == "uncorroborated" and 4 in s["ignored"] for s in res.trace)
    assert any(s.get("step") == "corroborate" for s in res.trace)  # used the time tool
    (check,) = [s for s in res.trace if s.get("step") == "corroboration"]
    # uav-02's frames at 30 s and 31.5 s looked at the same ground and show no police car
    assert {"id": 4, "same_ground": 2, "verdict": "refuted"}.items() <= check["checked"][0].items()
    trusting = answer_question(ret(memory), "Is there a police car?", corroborate=False)
    assert trusting.yes_no is True and trusting.supporting_ids == [4]
    # sparse frames (no neighbour close in time) cannot be contradicted
    assert answer_question(ret(memory), "Is there a basketball court?").yes_no is True


@pytest.mark.parametrize(
    "question",
    ["Is there a red car?", "Is there a police car?", "Where exactly is the fire truck?",
     "Could you take me to the basketball court?"],
)  # fmt: skip
def test_batched_rounds_answer_like_round_by_round(memory, question):
    batched_ret = ret(memory)
    batched = answer_question(batched_ret, question)
    plain = answer_question(RoundByRound(ret(memory)), question)
    skip = {"trace": None, "latency_ms": None, "evidence": None}
    assert batched.as_dict() | skip == plain.as_dict() | skip
    # a batch embeds with float noise of ~1e-7: same frames, same scores to 1e-4
    got = {e.memory_id: e.score for e in batched.evidence}
    want = {e.memory_id: e.score for e in plain.evidence}
    assert got.keys() == want.keys()
    assert all(abs(got[i] - want[i]) < 1e-4 for i in got)
    # one embedding batch for the plan, one search per round used, one query for every check
    embeds = [s for s in batched.trace if s.get("tool") == "embed_many"]
    assert len(embeds) == 1 and embeds[0]["args"]["queries"][0] == question
    assert len([s for s in batched.trace if s.get("step") == "corroborate"]) <= 1
    plain_calls = [s["tool"] for s in plain.trace if s.get("tool")]
    assert batched_ret.calls <= len(plain_calls)
    batched_text = [s["args"]["query"] for s in batched.trace if s.get("tool") == "search_text"]
    plain_text = [s["args"]["query"] for s in plain.trace if s.get("tool") == "search_text"]
    assert batched_text == plain_text  # the very rounds, searched as the rounds come


def test_an_absent_object_searches_every_round(memory):
    r = ret(memory)
    res = answer_question(r, "Is there a tractor?")
    assert res.yes_no is False and res.rounds == 3
    assert r.calls == 3  # three rephrasings, each searched in its round
    rounds = [s for s in res.trace if s.get("tool") == "search_text"]
    assert len(rounds) == 3 and [s["args"]["query"] for s in rounds][0] == "Is there a tractor?"
