"""M0's caption errors do not count as knowledge (issue #5): verified sightings in the judge.

The QA agent checks a few sightings against the frames around them and answers from the rest;
when it refutes those and answers from unchecked lone frames, the exam must not score the
candidate's real object as known to M0.
"""

from __future__ import annotations

from services.gae.examinee import outcome_from_agent
from services.gae.scoring import judge_exam
from services.qa.agent import AgentResult
from services.qa.reader import Evidence


def _ev(i: int, uav: str, x: float, y: float, t: float) -> Evidence:
    return Evidence(i, "A blue car on the road.", (x, y, 30.0, 0, 0, 0), t, uav, 0.9)


def _result(evidence: list[Evidence], supporting: list[int], checked: list[dict] | None):
    trace: list[dict] = [{"step": "answer", "type": "where", "match": "strong"}]
    if checked is not None:
        trace.insert(0, {"step": "corroboration", "checked": checked, "truncated": False})
    first = evidence[0]
    return AgentResult(
        type="where",
        answer="there",
        position=[first.pose[0], first.pose[1], 30.0],
        evidence=evidence,
        supporting_ids=supporting,
        trace=trace,
    )


def _verified(result: AgentResult) -> dict[int, bool]:
    return {s["id"]: s["verified"] for s in outcome_from_agent(result).answer["support"]}


def test_support_is_verified_by_the_agent_or_by_a_second_frame_of_the_spot() -> None:
    lone = [_ev(1, "uav-05", -450.0, -292.0, 15.2), _ev(2, "uav-09", 372.0, -450.0, 28.5)]
    refuted = [{"id": 9, "verdict": "refuted"}, {"id": 8, "verdict": "refuted"}]
    # the agent refuted three sightings and answered from two it never checked, far apart
    assert _verified(_result(lone, [1, 2], refuted)) == {1: False, 2: False}
    # ... one it checked and found nothing against (sparse capture) stands
    ok = [*refuted, {"id": 1, "verdict": "uncontradicted"}]
    assert _verified(_result(lone, [1, 2], ok)) == {1: True, 2: False}
    # two supporting frames of one spot vouch for each other; no corroboration step: all stand
    pair = [_ev(1, "uav-02", 330.0, 450.0, 19.5), _ev(2, "uav-02", 333.0, 450.0, 19.4)]
    assert _verified(_result(pair, [1, 2], refuted)) == {1: True, 2: True}
    assert _verified(_result(lone, [1, 2], None)) == {1: True, 2: True}


def test_unverified_sightings_elsewhere_are_not_knowledge() -> None:
    key = {"position": [-200.0, -80.0]}
    far_lone = [
        {"id": 1, "uav_id": "uav-05", "xy": [-450.0, -292.0], "time": 15.2, "verified": False}
    ]
    far_real = [{**far_lone[0], "verified": True}]
    where = {"position": [-450.0, -292.0, 30.0], "match": "strong"}
    assert judge_exam("where", key, {**where, "support": far_lone}) == "wrong"
    assert judge_exam("where", key, {**where, "support": far_real}) == "other_instance"
    # a "yes" (or a time that happens to fall in the window) resting on lone frames elsewhere
    yes = {"yes_no": True, "match": "strong"}
    assert judge_exam("yes_no", {**key, "yes_no": True}, {**yes, "support": far_lone}) == "wrong"
    assert judge_exam("yes_no", {**key, "yes_no": True}, {**yes, "support": far_real}) == (
        "matches"
    )
    when = {**key, "time_windows": [[10.0, 20.0]]}
    got = {"time": 15.2, "match": "strong"}
    assert judge_exam("when", when, {**got, "support": far_lone}) == "wrong"
    assert judge_exam("when", when, {**got, "support": far_real}) == "matches"
    # M0's own frame where the candidate saw it is knowledge, verified or not
    here = [{**far_lone[0], "xy": [-190.0, -85.0]}]
    assert judge_exam("yes_no", {**key, "yes_no": True}, {**yes, "support": here}) == "matches"
    # records from before the flag existed keep their verdicts
    old = [{k: v for k, v in far_lone[0].items() if k != "verified"}]
    assert judge_exam("where", key, {**where, "support": old}) == "other_instance"


def test_a_persistent_caption_error_is_one_view_not_many() -> None:
    """Frames of one flight segment vouch for each other: views need another UAV or time."""
    from services.gae.support import MIN_VIEWS, count_views

    segment = [("uav-03", 40.0 + 0.1 * i) for i in range(20)]  # 2 s of 10-Hz frames
    assert count_views(segment) == 1
    assert count_views([*segment, ("uav-03", 52.0)]) == 2  # a later stretch of the pass
    assert count_views([*segment, ("uav-07", 40.5)]) == 2  # another UAV at the same place
    pair = [_ev(1, "uav-02", 330.0, 450.0, 19.5), _ev(2, "uav-02", 333.0, 450.0, 19.4)]
    result = _result(pair, [1, 2], None)
    result.trace.append({"step": "independent_views", "views": {1: 1, 2: MIN_VIEWS}})
    support = outcome_from_agent(result).answer["support"]
    # both frames vouch for each other (corroborated), but only one has two independent views
    assert [s["corroborated"] for s in support] == [True, True]
    assert [(s["views"], s["verified"]) for s in support] == [(1, False), (MIN_VIEWS, True)]
    yes = {"yes_no": True, "match": "strong", "support": support[:1]}
    assert judge_exam("yes_no", {"yes_no": True, "position": [0.0, 0.0]}, yes) == "wrong"
