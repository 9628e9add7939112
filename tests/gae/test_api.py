"""The GAE routes: 202 + job, job states, cancel, results; 404 / 422 with the one error shape."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from api import deps
from api.gae import app, get_enqueue
from services.db.session import session_scope
from services.jobs import service as jobs
from tests.gae.world import World
from workers.gae import execute_job


@pytest.fixture
def client(world: World) -> Iterator[tuple[TestClient, list[str]]]:
    sent: list[str] = []

    def enqueue(job_id: str) -> None:
        with session_scope(world.engine) as s:  # committed before it is sent
            assert jobs.get_job(s, job_id).state == "queued"
        sent.append(job_id)

    app.dependency_overrides[deps.get_settings] = lambda: world.settings
    app.dependency_overrides[deps.get_embedder] = lambda: world.embedder
    app.dependency_overrides[get_enqueue] = lambda: enqueue
    with TestClient(app) as c:
        yield c, sent
    app.dependency_overrides.clear()


def test_exam_lifecycle_over_http(client, world: World) -> None:
    c, sent = client
    r = c.post(
        "/exams", json={"round_id": 1, "uav_ids": ["uav-a", "uav-b"], "questions_per_uav": 3}
    )
    assert r.status_code == 202, r.text
    exam_id, job_id = r.json()["exam_id"], r.json()["job_id"]
    assert sent == [job_id]
    job = c.get(f"/jobs/{job_id}").json()
    assert job["state"] == "queued" and job["progress"] == {"done": 0, "total": 6}
    assert c.get(f"/exams/{exam_id}").json()["uavs"] == []

    assert execute_job(job_id, world.settings) == "succeeded"
    assert execute_job(job_id, world.settings) == "skipped"  # a redelivery is a no-op
    job = c.get(f"/jobs/{job_id}").json()
    assert job["state"] == "succeeded" and job["progress"] == {"done": 6, "total": 6}
    assert job["result_url"] == f"/exams/{exam_id}"
    exam = c.get(job["result_url"]).json()
    assert exam["memory_version"] == 0 and exam["state"] == "succeeded"
    by = {u["uav_id"]: u for u in exam["uavs"]}
    assert by["uav-b"]["score"] == 3 and by["uav-b"]["qom"] == 1.0
    assert len(by["uav-a"]["records"]) == 3
    assert exam["overheads"]["n_llm"] == 2 + exam["overheads"]["n_ret"]
    assert c.post(f"/jobs/{job_id}/cancel").status_code == 409


def test_cancel_a_queued_job(client) -> None:
    c, _ = client
    r = c.post("/exams", json={"round_id": 1, "uav_ids": ["uav-b"]})
    job_id, exam_id = r.json()["job_id"], r.json()["exam_id"]
    assert c.post(f"/jobs/{job_id}/cancel").json()["state"] == "cancelled"
    assert c.get(f"/exams/{exam_id}").json()["state"] == "cancelled"


BAD_REQUESTS = [
    ({"round_id": 7, "uav_ids": ["uav-a"]}, 404, "round 7"),
    ({"round_id": 1, "uav_ids": ["uav-a", "uav-nope"]}, 404, "uav-nope"),
    ({"round_id": 1, "uav_ids": ["uav-a"], "questions_per_uav": 0}, 422, "questions_per_uav"),
    ({"round_id": 1, "uav_ids": ["uav-a"], "questions_per_uav": -3}, 422, "questions_per_uav"),
    ({"round_id": 1, "uav_ids": ["uav-a"], "questions_per_uav": 10**6}, 422, "questions_per"),
    ({"round_id": 1, "uav_ids": ["uav-a", "uav-b"], "total_questions": 1}, 422, "at least"),
    ({"round_id": 1, "uav_ids": ["uav-a"], "pilot_ratio": 0}, 422, "pilot_ratio"),
    ({"round_id": 1, "uav_ids": ["uav-a"], "pilot_ratio": 1.5}, 422, "pilot_ratio"),
    ({"round_id": 1, "uav_ids": ["uav-a", "uav-a"]}, 422, "repeat"),
    ({"round_id": 1, "uav_ids": []}, 422, "uav_ids"),
    ({"round_id": 1, "uav_ids": ["uav-a"], "memory_version": 1}, 422, "memory_version"),
    ({"round_id": 1, "uav_ids": ["uav-a"], "eta_prior": {"uav-a": -1}}, 422, "eta_prior"),
    ({"round_id": 1, "uav_ids": ["uav-a"], "eta_prior": {"uav-q": 1}}, 422, "eta_prior"),
    ({"round_id": 1, "uav_ids": ["uav-a"], "sampling": "psychic"}, 422, "sampling"),
]


def test_bad_requests(client, world: World) -> None:
    """One world for every case (building one per case would dominate the run time)."""
    from sqlalchemy import func, select

    from services.gae.models import Exam, Job

    c, sent = client
    for body, status, needle in BAD_REQUESTS:
        r = c.post("/exams", json=body)
        assert r.status_code == status, (body, r.text)
        err = r.json()["error"]
        assert needle in err["message"] or needle in str(err["details"]), (body, err)
    assert sent == []  # nothing enqueued, nothing half-stored
    with session_scope(world.engine) as s:
        assert s.execute(select(func.count()).select_from(Exam)).scalar_one() == 0
        assert s.execute(select(func.count()).select_from(Job)).scalar_one() == 0


def test_unknown_ids_are_404(client) -> None:
    c, _ = client
    for path in ("/jobs/nope", "/exams/nope"):
        r = c.get(path)
        assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"
    assert c.post("/jobs/nope/cancel").status_code == 404
