"""What the exam measures (issue #4): M0's knowledge gaps, judged by content, not metadata.

Pure checks of the judge's verdicts and the examiner's fact selection, then the real stack:
M0 sits exams written by candidates that (a) repeat what M0 knows from another UAV and another
place, (b) bring objects M0 has never seen.
"""

from __future__ import annotations

import pytest

from services.db.session import session_scope
from services.gae import service as gae
from services.gae.examiner import extract_facts, extractive_exam
from services.gae.pilots import CandidateFrame
from services.gae.schemas import ExamCreate
from services.gae.scoring import judge_exam
from tests.gae.world import M0_CAPTIONS, NOVEL_CAPTIONS, World


def _support(*rows: tuple[str, float, float, float]) -> list[dict]:
    return [{"id": i, "uav_id": u, "xy": [x, y], "time": t} for i, (u, x, y, t) in enumerate(rows)]


def test_which_and_when_are_judged_by_the_thing_at_the_place() -> None:
    key_which = {"uav_ids": ["uav-new"], "position": [100.0, 0.0]}
    key_when = {"time_windows": [[95.0, 105.0]], "position": [100.0, 0.0]}
    here = _support(("uav-m", 120.0, 10.0, 3.0))  # M0's own sighting, 22 m away, long before
    assert judge_exam("which", key_which, {"uav_ids": ["uav-m"], "support": here}) == "matches"
    assert judge_exam("when", key_when, {"time": 3.0, "support": here}) == "matches"
    # the candidate's own id and window still match, whatever the evidence
    assert judge_exam("which", key_which, {"uav_ids": ["uav-new"], "support": []}) == "matches"
    # the described thing, seen by M0 far away: M0 answered the question as asked
    far = _support(("uav-m", 2000.0, 0.0, 3.0))
    assert judge_exam("which", key_which, {"uav_ids": ["uav-m"], "support": far}) == (
        "other_instance"
    )
    assert judge_exam("when", key_when, {"time": 3.0, "support": far}) == "other_instance"
    where = {"position": [2000.0, 0.0, 30.0], "support": far}
    assert judge_exam("where", {"position": [100.0, 0.0]}, where) == "other_instance"
    # ... but an answer off M0's own evidence, or resting on a colourless mention, is wrong
    off = {"position": [900.0, 0.0, 30.0], "support": far}
    assert judge_exam("where", {"position": [100.0, 0.0]}, off) == "wrong"
    weak = {"uav_ids": ["uav-m"], "support": far, "match": "weak"}
    assert judge_exam("which", key_which, weak) == "wrong"
    assert judge_exam("when", key_when, {"time": 50.0, "support": far}) == "wrong"
    assert judge_exam("yes_no", {"yes_no": True}, {"yes_no": False}) == "wrong"
    assert judge_exam("where", {"position": [100.0, 0.0]}, None) == "unanswered"


def _pilot(i: int, caption: str, *, x: float, uav: str = "u1") -> CandidateFrame:
    return CandidateFrame(1000 + i, uav, i, i / 35, (x, 0.0, 30.0, 0, 0, 0), caption, 1)


def test_facts_put_things_before_places_and_drop_contradicted_caption_errors() -> None:
    dense = [  # consecutive frames 0.3 m apart: one scene
        _pilot(0, "A black car on the road near a parking lot.", x=0.0),
        _pilot(1, "A black car on the road by a parking lot.", x=0.3),
        _pilot(2, "A black car and a fire truck on the road.", x=0.6),  # lone: hallucinated
        _pilot(3, "A black car on the road.", x=0.9),
        _pilot(4, "A black car on the road.", x=1.2),
    ]
    names = [f.name for f in extract_facts(dense)]
    assert names[0] == "black car" and "fire truck" not in names
    assert set(names[1:]) == {"road", "parking lot"}  # places last
    # sparse pilots (far apart) cannot contradict a lone sighting: it stands
    sparse = [_pilot(i * 100, c.caption, x=i * 300.0) for i, c in enumerate(dense)]
    assert "fire truck" in [f.name for f in extract_facts(sparse)]
    qs = extractive_exam(dense, 6, seed=0)
    # the one thing is asked in all four families before any place gets its presence question
    assert [q.label for q in qs[:4]] == ["car"] * 4
    assert {q.qtype for q in qs[:4]} == {"yes_no", "where", "which", "when"}
    assert all(q.qtype == "yes_no" for q in qs[4:]) and len(qs) == 6
    assert all("position" in q.expected for q in qs)


# --- the real stack -----------------------------------------------------------------------------
def _exam(world: World, uavs: list[str], n: int) -> dict:
    data = ExamCreate(round_id=1, uav_ids=uavs, questions_per_uav=n)
    with session_scope(world.engine) as s:
        exam, _ = gae.create_exam(s, data=data, settings=world.settings)
    with session_scope(world.engine) as s:
        summary = gae.run_exam(
            s, world.store, world.embedder, exam_id=exam.id, settings=world.settings
        )
        view = gae.exam_view(s, gae.get_exam(s, exam.id))
    return {
        "scores": {u["uav_id"]: u for u in summary["uavs"]},
        "records": {u["uav_id"]: u["records"] for u in view["uavs"]},
    }


def _spaced(w: World, uav: str, captions: list[str], *, x0: float, target: str, rnd: int) -> None:
    """One frame per call, 200 m and 10 s apart: no two frames look like one scene."""
    for i, c in enumerate(captions):
        w.ingest(uav, [c], target=target, round_id=rnd, start_index=10 * i, x0=x0 + 200.0 * i)


@pytest.fixture
def quality_world(settings, embedder) -> World:  # noqa: ANN001
    """M0 = uav-m's street (flown twice); uav-a flies it again, uav-b sees four novel objects
    far away, uav-c sees M0's kinds of things (a red car, a bus) 3 km from M0's."""
    from tests.gae.world import make_world

    w = make_world(settings, embedder)
    for u in ("uav-m", "uav-a", "uav-b", "uav-c"):
        w.add_uav(u)
    _spaced(w, "uav-m", M0_CAPTIONS, x0=0.0, target="global", rnd=0)
    # a second pass over the same street, 100 s later: every M0 sighting has two independent
    # views (services.gae.support), the standard for M0 to *know* a thing
    for i, c in enumerate(M0_CAPTIONS):
        w.ingest("uav-m", [c], target="global", round_id=0, start_index=100 + 10 * i, x0=200.0 * i)
    _spaced(w, "uav-a", M0_CAPTIONS, x0=0.0, target="candidate", rnd=1)
    _spaced(w, "uav-b", NOVEL_CAPTIONS, x0=5000.0, target="candidate", rnd=1)
    caps_c = ["A red car parked on the road.", "A bus on the road next to a red car."]
    _spaced(w, "uav-c", caps_c, x0=3000.0, target="candidate", rnd=1)
    return w


def test_known_content_scores_zero_and_novel_objects_score(quality_world: World) -> None:
    out = _exam(quality_world, ["uav-a", "uav-b", "uav-c"], 6)
    score = {u: s["score"] for u, s in out["scores"].items()}
    # uav-a: M0's own street seen by another UAV; uav-c: M0's kinds of things elsewhere
    assert score["uav-a"] == 0 and score["uav-c"] == 0
    assert score["uav-b"] >= 5  # a purple car, a taxi, a cone, a pedestrian: M0 has none
    verdicts = {r["answer"]["verdict"] for r in out["records"]["uav-c"] if r["answer"]}
    assert "other_instance" in verdicts  # judged correct *because* M0 knows such a thing
    a_recs = out["records"]["uav-a"]
    which = [r for r in a_recs if r["qtype"] == "which"]
    assert which and all(r["correct"] and r["answer"]["uav_ids"] == ["uav-m"] for r in which)
    assert all(r["answer"]["verdict"] == "matches" for r in a_recs)
    assert all(not r["correct"] for r in out["records"]["uav-b"])


def test_world_captions_are_what_the_test_assumes() -> None:
    """Guard: the fixtures' M0 knows red cars and buses, and none of uav-b's objects."""
    m0 = {
        f.label
        for f in extract_facts([_pilot(i, c, x=500.0 * i) for i, c in enumerate(M0_CAPTIONS)])
    }
    novel = {
        f.label
        for f in extract_facts([_pilot(i, c, x=500.0 * i) for i, c in enumerate(NOVEL_CAPTIONS)])
    }
    assert {"car", "bus"} <= m0 and not ({"taxi", "traffic cone", "pedestrian"} & m0)
    assert {"taxi", "traffic cone", "pedestrian"} <= novel
