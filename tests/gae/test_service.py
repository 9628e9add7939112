"""run_exam on the real stack (SQLite/PostgreSQL, Milvus Lite, the real embedder, the QA agent)."""

from __future__ import annotations

import pytest
from sqlalchemy import func, select

from services.db.session import session_scope
from services.errors import NotFound
from services.gae import service as gae
from services.gae.models import ExamRecord
from services.gae.schemas import ExamCreate
from tests.gae.world import World


def _create(world: World, **kw) -> str:
    data = ExamCreate(round_id=1, uav_ids=["uav-a", "uav-b"], questions_per_uav=4, **kw)
    with session_scope(world.engine) as s:
        exam, _job = gae.create_exam(s, data=data, settings=world.settings)
        return exam.id


def _run(world: World, exam_id: str) -> dict:
    with session_scope(world.engine) as s:
        return gae.run_exam(
            s, world.store, world.embedder, exam_id=exam_id, settings=world.settings
        )


def test_novel_memory_scores_higher_and_rerun_is_idempotent(world: World) -> None:
    exam_id = _create(world)
    summary = _run(world, exam_id)
    by = {u["uav_id"]: u for u in summary["uavs"]}
    assert by["uav-a"]["questions"] == 4 and by["uav-b"]["questions"] == 4
    # M0 already holds uav-a's street (bar lone sightings its agent does not trust), none of uav-b's
    assert by["uav-b"]["qom"] == 1.0
    assert by["uav-a"]["qom"] < by["uav-b"]["qom"]
    assert by["uav-b"]["pilot_bits"] == 4 * 8_000_000
    ov = summary["overheads"]
    assert ov["k"] == 2 and ov["n_llm"] == 2 + ov["n_ret"] and ov["n_ret"] >= 8
    again = _run(world, exam_id)
    assert again == summary
    with session_scope(world.engine) as s:
        n = s.execute(
            select(func.count()).select_from(ExamRecord).where(ExamRecord.exam_id == exam_id)
        ).scalar_one()
        view = gae.exam_view(s, gae.get_exam(s, exam_id))
    assert n == 8
    recs = [r for u in view["uavs"] for r in u["records"]]
    assert all(r["pilot_frame_id"] is not None for r in recs)
    assert all(r["answered"] == bool(r["evidence"]) for r in recs)  # no evidence => unanswered


def test_same_pilots_and_memory_hit_the_cache(world: World) -> None:
    first = _run(world, _create(world))
    second_id = _create(world)
    second = _run(world, second_id)
    assert second["cached_from"] is not None
    assert [u["score"] for u in second["uavs"]] == [u["score"] for u in first["uavs"]]
    # a different seed with sampling draws other pilots: no cache hit
    third = _run(world, _create(world, pilot_count=2, seed=7))
    assert third["cached_from"] is None


def test_empty_m0_leaves_every_question_unanswered(settings, embedder) -> None:
    from tests.gae.world import NOVEL_CAPTIONS, make_world

    w = make_world(settings, embedder)
    w.add_uav("uav-b")
    w.ingest("uav-b", NOVEL_CAPTIONS, target="candidate", round_id=1)
    with session_scope(w.engine) as s:
        exam, _ = gae.create_exam(
            s,
            data=ExamCreate(round_id=1, uav_ids=["uav-b"], questions_per_uav=6),
            settings=w.settings,
        )
    with session_scope(w.engine) as s:
        summary = gae.run_exam(s, w.store, embedder, exam_id=exam.id, settings=w.settings)
        view = gae.exam_view(s, gae.get_exam(s, exam.id))
    u = summary["uavs"][0]
    assert (u["score"], u["questions"], u["unanswered"], u["qom"]) == (6, 6, 6, 1.0)
    assert all(not r["answered"] and r["evidence"] == [] for r in view["uavs"][0]["records"])


def test_unknown_round_or_uav_is_not_found(world: World) -> None:
    with pytest.raises(NotFound, match="round 9"), session_scope(world.engine) as s:
        gae.create_exam(s, data=ExamCreate(round_id=9, uav_ids=["uav-a"]), settings=world.settings)
    with pytest.raises(NotFound, match="uav-zz"), session_scope(world.engine) as s:
        gae.create_exam(s, data=ExamCreate(round_id=1, uav_ids=["uav-zz"]), settings=world.settings)
    with pytest.raises(NotFound, match="no stored pilot"), session_scope(world.engine) as s:
        gae.create_exam(s, data=ExamCreate(round_id=1, uav_ids=["uav-m"]), settings=world.settings)


def test_total_budget_follows_the_prior(world: World) -> None:
    """L = 5 split by a given η (0.8 / 0.2) and by a rescue belief map over the routes."""
    exam_id = _create_total(world, eta_prior={"uav-a": 0.8, "uav-b": 0.2})
    summary = _run(world, exam_id)
    by = {u["uav_id"]: u for u in summary["uavs"]}
    assert (by["uav-a"]["questions"], by["uav-b"]["questions"]) == (4, 1)
    assert by["uav-a"]["eta"] == pytest.approx(0.8)
    # buildings along uav-a's street (x in 0..400 m), open land around uav-b (x >= 5000 m)
    belief = {
        "kind": "rescue",
        "extent_m": [-100.0, 6000.0, -500.0, 500.0],
        "shape": [10, 61],
        "buildings_xy_m": [[0.0, 0.0], [200.0, 0.0], [400.0, 0.0]],
    }
    summary = _run(world, _create_total(world, belief_map=belief))
    by = {u["uav_id"]: u for u in summary["uavs"]}
    assert by["uav-b"]["eta"] > by["uav-a"]["eta"]
    assert by["uav-b"]["questions"] > by["uav-a"]["questions"]


def _create_total(world: World, **kw) -> str:
    data = ExamCreate(round_id=1, uav_ids=["uav-a", "uav-b"], total_questions=5, **kw)
    with session_scope(world.engine) as s:
        exam, _ = gae.create_exam(s, data=data, settings=world.settings)
        return exam.id
