"""The jobs table lifecycle on real SQLite and PostgreSQL: one owner at a time, reaper, cancel."""

from __future__ import annotations

import time

import pytest
from sqlalchemy import update

from services.db.migrate import upgrade
from services.db.session import make_engine, session_scope
from services.errors import Conflict, NotFound
from services.jobs import service as jobs
from services.jobs.models import Job


@pytest.fixture
def engine(db_url: str):
    upgrade(db_url)
    eng = make_engine(db_url)
    yield eng
    eng.dispose()


def _new(engine, **kw) -> str:
    with session_scope(engine) as s:
        return jobs.create_job(s, kind="gae_exam", params={"exam_id": "e1"}, total=4, **kw).id


def test_claim_is_exclusive_and_heartbeat_needs_the_lease(engine) -> None:
    job_id = _new(engine)
    with session_scope(engine) as s:
        first = jobs.claim_job(s, job_id, worker="w1")
    with session_scope(engine) as s:
        second = jobs.claim_job(s, job_id, worker="w2")
    assert first is not None and first.attempt == 1
    assert second is None
    with session_scope(engine) as s:
        jobs.heartbeat(s, first, done=2)
    with session_scope(engine) as s:
        job = jobs.get_job(s, job_id)
        assert (job.state, job.progress_done, job.progress_total) == ("running", 2, 4)
    stranger = jobs.Claim(job_id=job_id, lease="not-the-lease", attempt=1)
    with pytest.raises(jobs.JobLost), session_scope(engine) as s:
        jobs.heartbeat(s, stranger)
    with session_scope(engine) as s:
        assert not jobs.finish_job(s, stranger, result={"x": 1})
        assert jobs.finish_job(s, first, result={"x": 2})
    with session_scope(engine) as s:
        job = jobs.get_job(s, job_id)
        assert job.state == "succeeded" and job.result == {"x": 2} and job.progress_done == 4
        view = jobs.job_view(job, result_url="/exams/e1")
        assert view["progress"] == {"done": 4, "total": 4} and view["result_url"] == "/exams/e1"


def test_reaper_requeues_stale_then_gives_up(engine) -> None:
    job_id = _new(engine, max_attempts=2)
    with session_scope(engine) as s:
        claim = jobs.claim_job(s, job_id)
    with session_scope(engine) as s:  # a fresh heartbeat is not reaped
        assert jobs.reap_stale(s, stale_after_s=60) == []
    time.sleep(0.3)
    with session_scope(engine) as s:
        assert jobs.reap_stale(s, stale_after_s=0.1) == [job_id]
    with session_scope(engine) as s:  # the lost run cannot come back and finish
        assert not jobs.finish_job(s, claim, result={})
        assert jobs.get_job(s, job_id).state == "queued"
        again = jobs.claim_job(s, job_id)
    assert again is not None and again.attempt == 2
    time.sleep(0.3)
    with session_scope(engine) as s:
        assert jobs.reap_stale(s, stale_after_s=0.1) == []
    with session_scope(engine) as s:
        job = jobs.get_job(s, job_id)
        assert job.state == "failed" and "max_attempts=2" in (job.error or "")


def test_cancel_stops_a_running_job(engine) -> None:
    job_id = _new(engine)
    with session_scope(engine) as s:
        claim = jobs.claim_job(s, job_id)
    with session_scope(engine) as s:
        assert jobs.cancel_job(s, job_id).state == "cancelled"
    with pytest.raises(jobs.JobLost), session_scope(engine) as s:
        jobs.heartbeat(s, claim)
    with session_scope(engine) as s:  # cancelling twice is fine; a finished job is a conflict
        assert jobs.cancel_job(s, job_id).state == "cancelled"
        done_id = jobs.create_job(s, kind="gae_exam").id
    with session_scope(engine) as s:
        c = jobs.claim_job(s, done_id)
        jobs.finish_job(s, c, result={})
    with pytest.raises(Conflict), session_scope(engine) as s:
        jobs.cancel_job(s, done_id)
    with pytest.raises(NotFound), session_scope(engine) as s:
        jobs.get_job(s, "nope")


def test_stale_queued_jobs_are_resent(engine) -> None:
    job_id = _new(engine)
    with session_scope(engine) as s:
        s.execute(update(Job).where(Job.id == job_id).values(updated_at=jobs.utcnow()))
    time.sleep(0.3)
    with session_scope(engine) as s:
        assert jobs.unsent_queued(s, older_than_s=0.1) == [job_id]
        assert jobs.unsent_queued(s, older_than_s=60) == []
