"""Pilot sampling, priors, budget split, examiner, judge and overhead model: pure functions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.errors import InvalidInput
from services.gae import overhead, pilots, priors
from services.gae.examiner import extract_facts, extractive_exam, llm_exam
from services.gae.pilots import CandidateFrame
from services.gae.scoring import QuestionRecord, judge, score_uav


def _frames(n: int, uav: str = "uav-1") -> list[CandidateFrame]:
    return [
        CandidateFrame(i + 100, uav, i, float(i), (10.0 * i, 0, 30, 0, 0, 0), f"frame {i}", 1000)
        for i in range(n)
    ]


def test_random_sampling_is_seeded_sized_and_in_flight_order() -> None:
    fr = _frames(200)
    a = pilots.sample_random(fr, ratio=0.05, seed=3)
    assert len(a) == 10 and [p.index for p in a] == sorted(p.index for p in a)
    assert a == pilots.sample_random(list(reversed(fr)), ratio=0.05, seed=3)
    assert a != pilots.sample_random(fr, ratio=0.05, seed=4)
    assert len(pilots.sample_random(fr, ratio=0.001)) == 1  # at least one frame
    assert len(pilots.sample_random(fr, count=500)) == 200
    assert pilots.pilot_payload_bits(a) == 10_000
    for bad in (0.0, -0.1, 1.5, math.nan, math.inf):
        with pytest.raises(InvalidInput, match="pilot_ratio"):
            pilots.sample_random(fr, ratio=bad)


def test_keyframes_catch_a_short_rare_event() -> None:
    """190 frames of one scene, then a 10-frame event: key frames must include the event."""
    rng = np.random.default_rng(0)
    base, event = rng.normal(size=16), rng.normal(size=16)
    emb = np.array([base + 0.01 * rng.normal(size=16) for _ in range(200)])
    emb[120:130] = event + 0.01 * rng.normal(size=(10, 16))
    emb /= np.linalg.norm(emb, axis=1, keepdims=True)
    fr = _frames(200)
    keys = pilots.sample_keyframes(fr, emb, ratio=0.01)
    assert len(keys) == 2 and any(120 <= p.index < 130 for p in keys)
    assert keys == pilots.sample_keyframes(fr, emb, ratio=0.01)  # deterministic
    with pytest.raises(InvalidInput, match="embeddings"):
        pilots.sample_keyframes(fr, emb[:5], ratio=0.1)


def test_pilot_hash_tracks_content() -> None:
    fr = _frames(5)
    assert pilots.pilot_set_hash(fr) == pilots.pilot_set_hash(list(reversed(fr)))
    changed = [*fr[:4], CandidateFrame(104, "uav-1", 4, 4.0, fr[4].pose, "other", 1000)]
    assert pilots.pilot_set_hash(changed) != pilots.pilot_set_hash(fr)


def test_budget_split_follows_eta_and_sums_exactly() -> None:
    eta = priors.data_size_prior({"a": 700, "b": 200, "c": 100})
    assert eta == pytest.approx({"a": 0.7, "b": 0.2, "c": 0.1})
    split = priors.split_budget(20, eta)
    assert sum(split.values()) == 20 and split["a"] > split["b"] > split["c"] >= 1
    assert priors.split_budget(3, eta) == {"a": 1, "b": 1, "c": 1}
    with pytest.raises(InvalidInput, match="total_questions"):
        priors.split_budget(2, eta)
    with pytest.raises(InvalidInput, match="eta_prior"):
        priors.given_prior({"a": 1.0}, ["a", "b"])
    with pytest.raises(InvalidInput):
        priors.normalise({"a": math.nan})


def test_rescue_and_inspection_maps_shift_the_prior() -> None:
    extent = (0.0, 1000.0, 0.0, 1000.0)
    buildings = np.array([[100.0, 100.0], [150.0, 120.0], [120.0, 180.0]])
    rescue = priors.rescue_belief_map(buildings, extent_m=extent, shape=(20, 20))
    inspection = priors.inspection_belief_map(buildings, extent_m=extent, shape=(20, 20))
    assert rescue.max() == pytest.approx(1.0) and np.allclose(rescue + inspection, 1.0)
    routes = {
        "urban": np.array([[110.0, 110.0], [140.0, 150.0]]),
        "rural": np.array([[900.0, 900.0], [950.0, 850.0]]),
    }
    eta_res = priors.belief_map_prior(routes, rescue, extent_m=extent)
    eta_ins = priors.belief_map_prior(routes, inspection, extent_m=extent)
    assert sum(eta_res.values()) == pytest.approx(1.0)
    assert eta_res["rural"] > eta_res["urban"] and eta_ins["urban"] > eta_ins["rural"]


CAPS = [
    "A purple car parked next to a yellow taxi on the road.",
    "No people visible; a traffic cone near a building.",
]


def test_extractive_examiner_grounds_every_question() -> None:
    fr = [
        CandidateFrame(7, "uav-4", 0, 12.0, (10, 20, 30, 0, 0, 0), CAPS[0], 1),
        CandidateFrame(8, "uav-4", 1, 14.0, (90, 20, 30, 0, 0, 0), CAPS[1], 1),
    ]
    facts = extract_facts(fr)
    names = [f.name for f in facts]
    assert names[:3] == ["purple car", "yellow taxi", "traffic cone"]  # foreground first
    assert "person" not in names  # negated ("no people") and generic
    qs = extractive_exam(fr, 8, seed=1)
    assert len(qs) == 8 and len({(q.label, q.colour, q.qtype) for q in qs}) == 8
    for q in qs:
        frame = next(f for f in fr if f.frame_id == q.pilot_frame_id)
        if q.qtype == "where":
            assert q.expected["position"] == [frame.pose[0], frame.pose[1]]
        if q.qtype == "which":
            assert q.expected["uav_ids"] == ["uav-4"]
        if q.qtype == "when":
            lo, hi = q.expected["time_windows"][0]
            assert lo <= frame.time <= hi
    assert extractive_exam(fr, 8, seed=1) == qs
    assert extractive_exam([], 5) == []


class _ScriptedLLM:
    """A real object that returns fixed JSON: stands in for a model server in a pure test."""

    def __init__(self, reply: dict) -> None:
        self.reply = reply
        self.prompts: list[str] = []

    def complete_json(self, prompt, schema):  # noqa: ANN001, ANN201
        self.prompts.append(prompt)
        return self.reply


def test_llm_examiner_drops_ungrounded_items_and_tops_up() -> None:
    fr = [CandidateFrame(7, "uav-4", 0, 12.0, (10, 20, 30, 0, 0, 0), CAPS[0], 1)]
    fake = _ScriptedLLM(
        {
            "questions": [
                {"type": "where", "entity": "purple car", "frame_id": 7},
                {"type": "yes_no", "entity": "dragon", "frame_id": 7},  # not in the caption
                {"type": "which", "entity": "taxi", "frame_id": 99},  # no such pilot
            ]
        }
    )
    res = llm_exam(fake, fr, 3)
    assert res.dropped == 2 and len(res.questions) == 3
    assert res.questions[0].qtype == "where" and res.questions[0].expected["position"] == [10, 20]
    assert [q.position for q in res.questions] == [0, 1, 2]


def test_judge_and_scores() -> None:
    assert judge("where", {"position": [0, 0]}, {"position": [30, 30, 5]})
    assert not judge("where", {"position": [0, 0]}, {"position": [40, 40, 5]})
    assert judge("which", {"uav_ids": ["u1"]}, {"uav_ids": ["u1"]})
    assert not judge("which", {"uav_ids": ["u1"]}, {"uav_ids": ["u1", "u2"]})
    assert judge("when", {"time_windows": [[5, 15]]}, {"time": 10})
    assert not judge("yes_no", {"yes_no": True}, None)  # unanswered is never correct

    def rec(correct: bool, answered: bool = True, invalid: bool = False) -> QuestionRecord:
        r = QuestionRecord("u1", 0, "yes_no", "q", {"yes_no": True}, 1)
        r.correct, r.answered, r.invalid = correct, answered, invalid
        return r

    s = score_uav(
        "u1", [rec(True), rec(False), rec(False, answered=False), rec(False, invalid=True)]
    )
    assert (s.score, s.questions, s.invalid, s.unanswered) == (2, 3, 1, 1)
    assert s.qom == pytest.approx(2 / 3)
    recs = [rec(False), rec(True), rec(False, invalid=True)]  # 3 written of a budget of 10
    s = score_uav("u1", recs, budget=10)
    assert (s.score, s.questions) == (1, 2) and s.qom == pytest.approx(1 / 9)
    one = score_uav("u1", [rec(False)], budget=10)
    ten = score_uav("u1", [rec(False) for _ in range(10)], budget=10)
    assert (one.qom, ten.qom) == (pytest.approx(0.1), 1.0)  # one new thing is not ten
    assert score_uav("u1", [], budget=10).qom == 0.0


def test_overhead_model() -> None:
    ov = overhead.account(
        rounds_per_question=[1, 2, 3, 2],
        gen_latencies_s=[0.1, 0.3],
        answer_latencies_s=[0.2, 0.4, 0.6, 0.4],
        k=2,
        n_inf=2,
        t_cap_s=1.0,
        t_comp_measured_s=2.0,
    )
    assert (ov.n_ret, ov.n_llm) == (8, 10)
    assert ov.t0_s == pytest.approx(0.2) and ov.t_gen_s == pytest.approx(0.2)
    assert ov.t_comp_model_s == pytest.approx(1.0 + 1 * 0.2 + 4 * 0.2)
    t = overhead.pilot_upload_time_s(
        np.array([1e6, 2e6]),
        np.array([1.0, 1.0]),
        np.zeros((2, 2)),
        power_w=1.0,
        noise_power_w=1.0,
        bandwidth_hz=1e6,
    )
    assert t == pytest.approx(2.0)  # 2 Mbit at 1 Mbit/s (SINR 1 -> log2(2) = 1)


def test_invalid_runs_are_retried_counted_and_never_scored() -> None:
    from services.gae.examinee import answer_one
    from services.gae.examiner import ExamQuestion
    from services.qa.agent import AgentResult

    q = ExamQuestion(
        "u1", 0, "yes_no", "Is there a purple car?", "car", "purple", {"yes_no": True}, 7
    )
    invalid = AgentResult(
        type="unknown", answer="-", rounds=2, trace=[{"reason": "no valid model answer"}]
    )
    valid = AgentResult(type="yes_no", answer="Yes", yes_no=True, supporting_ids=[3], rounds=1)
    script = [invalid, valid]
    rec = answer_one(q, lambda _text: script.pop(0), max_invalid_runs=2)  # fake answerer
    assert (rec.invalid, rec.invalid_runs, rec.correct, rec.rounds) == (False, 1, True, 3)
    rec = answer_one(q, lambda _text: invalid, max_invalid_runs=2)
    assert (rec.invalid, rec.invalid_runs, rec.correct) == (True, 3, False)
    assert score_uav("u1", [rec]).questions == 0  # left out of L_k
    no_evidence = AgentResult(type="yes_no", answer="Yes", yes_no=True, rounds=1)
    rec = answer_one(q, lambda _text: no_evidence)
    assert (rec.answered, rec.correct) == (False, False)  # no guessing without evidence


def test_footprint_points_measure_distance_to_walls_not_centres() -> None:
    # two 40-m blocks either side of a 10-m street, and one lone 5-m house on open ground
    boxes = np.array(
        [[0.0, 0.0, 40.0, 40.0], [50.0, 0.0, 90.0, 40.0], [300.0, 300.0, 305.0, 305.0]]
    )
    pts = priors.footprint_points(boxes, spacing_m=2.0)
    assert pts.shape[1] == 2 and len(pts) == len(np.unique(pts, axis=0))
    # every outline point lies on some box edge
    on_edge = [
        any(
            (x0 <= px <= x1 and py in (y0, y1)) or (y0 <= py <= y1 and px in (x0, x1))
            for x0, y0, x1, y1 in boxes
        )
        for px, py in pts
    ]
    assert all(on_edge)
    extent = (-100.0, 500.0, -100.0, 500.0)
    walls = priors.rescue_belief_map(pts, extent_m=extent, shape=(120, 120))
    centres = np.column_stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2])
    by_centre = priors.rescue_belief_map(centres, extent_m=extent, shape=(120, 120))

    def cell(x: float, y: float) -> tuple[int, int]:
        return int((y + 100) / 5), int((x + 100) / 5)

    street, lawn = cell(45.0, 20.0), cell(320.0, 302.0)  # mid-street / 15 m from the house
    # by centres the street (20 m from two centres) looks as open as the lawn; by walls it
    # is 5 m from a wall and far less open than the lawn, which is 15 m from one
    assert by_centre[street] >= 0.9 * by_centre[lawn]
    assert walls[street] < 0.5 * walls[lawn]
    assert priors.footprint_points(np.zeros((0, 4))).shape == (0, 2)
    with pytest.raises(InvalidInput):
        priors.footprint_points(np.array([[0.0, 0.0, math.nan, 1.0]]))
