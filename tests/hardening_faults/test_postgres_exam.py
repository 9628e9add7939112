"""PostgreSQL crashes and comes back while a Celery worker runs a GAE exam: it finishes, once.

A real worker (solo pool, SQLite broker) runs an exam whose records live on a private
PostgreSQL cluster (``conftest.py``: never the shared server). Once a few questions are
recorded, PostgreSQL is stopped the hard way (``pg_ctl -m immediate``), held down a few
seconds, and started again. The worker must ride it out in the same run: the question in flight
is rolled back, the exam resumes from its last committed record, and the exam ends with exactly
one record per question, in its first attempt, the worker still alive.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select

from services.db.session import session_scope
from services.gae import service as gae
from services.gae.models import ExamRecord
from services.gae.schemas import ExamCreate
from services.jobs import service as jobs
from tests.gae.world import M0_CAPTIONS, make_world
from tests.hardening_faults.conftest import PrivatePostgres, wait_until
from tests.stepping import freeze_when
from tests.workers.conftest import spawn_worker, worker_env
from tests.workers.test_fault import MANY_CAPTIONS
from workers.celery_app import send_exam_job

pytestmark = pytest.mark.fault

QUESTIONS = 30
DOWN_S = 4.0  # shorter than the stale-claim limit below: the worker's own run must resume


def test_postgres_restart_mid_exam_finishes_it_once(
    settings: Any, embedder: Any, private_pg: PrivatePostgres, tmp_path: Path
) -> None:
    db_url = private_pg.create_database("laqa_e_")
    s = settings.model_copy(
        update={
            "database_url": db_url,
            "broker_url": f"sqla+sqlite:///{tmp_path / 'broker.db'}",
            "result_backend": f"db+sqlite:///{tmp_path / 'results.db'}",
            "gae_queue": f"laqa-gae-{os.urandom(4).hex()}",
            "job_heartbeat_s": 0.5,
            "job_stale_after_s": 60.0,  # no reaping during the outage: the same run resumes
        }
    )
    w = make_world(s, embedder)
    for u in ("uav-m", "uav-x"):
        w.add_uav(u)
    w.ingest("uav-m", M0_CAPTIONS, target="global", round_id=0)
    w.ingest("uav-x", MANY_CAPTIONS, target="candidate", round_id=1, x0=3000.0)
    data = ExamCreate(round_id=1, uav_ids=["uav-x"], questions_per_uav=QUESTIONS)
    with session_scope(w.engine) as sess:
        exam, job_row = gae.create_exam(sess, data=data, settings=s)
        exam_id, job_id = exam.id, job_row.id
    send_exam_job(s, job_id)

    env = worker_env(s, {"LAQA_GAE_QUEUE": s.gae_queue, "LAQA_BROKER_KEY_PREFIX": ""})
    worker = spawn_worker(env, f"w-{exam_id[:8]}", tmp_path / "worker.log")

    def job() -> Any:
        with session_scope(w.engine) as sess:
            return jobs.get_job(sess, job_id)

    def records() -> int:
        with session_scope(w.engine) as sess:
            return sess.execute(
                select(func.count()).select_from(ExamRecord).where(ExamRecord.exam_id == exam_id)
            ).scalar_one()

    try:
        # Stepped in short slices until 3 answers are committed, then frozen (SIGSTOP) while
        # the server goes down, so the outage lands mid-exam however fast this machine
        # answers. Records are counted, not the job's progress (written at most every 0.25 s).
        freeze_when(worker.pid, lambda: records() >= 3, timeout_s=240, what="the exam to start")
        try:
            private_pg.stop("immediate")
        finally:
            os.killpg(worker.pid, signal.SIGCONT)
        try:
            time.sleep(DOWN_S)  # the outage itself: what the worker must ride out
        finally:
            private_pg.start()
        w.engine.dispose()  # this process's pooled connections died with the server
        assert job().progress_done < QUESTIONS, "the exam ended before the outage: no test"
        wait_until(lambda: job().state != "running", timeout_s=300, what="the exam to end")
        assert worker.poll() is None, "the worker exited during the outage"
    finally:
        if worker.poll() is None:
            os.killpg(worker.pid, signal.SIGKILL)
        worker.wait(timeout=10)
    worker_log = (tmp_path / "worker.log").read_text(errors="replace")
    j = job()
    assert j.state == "succeeded", (j.state, j.error, worker_log[-3000:])
    assert j.attempts == 1 and j.progress_done == QUESTIONS, (j.attempts, j.progress_done)
    assert records() == QUESTIONS, worker_log[-3000:]
    assert "database unavailable, exam job" in worker_log  # it waited, rather than failing
