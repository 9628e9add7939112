"""kill -9 of a Celery worker mid-exam, on both brokers: the exam completes once, unchanged."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from sqlalchemy import func, select

from services.db.session import session_scope
from services.gae import service as gae
from services.gae.models import ExamRecord
from services.gae.schemas import ExamCreate
from services.jobs import service as jobs
from tests.gae.world import M0_CAPTIONS, make_world
from tests.stepping import freeze_when
from tests.workers.conftest import broker_settings, worker_env
from workers.celery_app import send_exam_job

# Many distinct entities -> many questions, so the exam is still running when the worker dies.
MANY_CAPTIONS = [
    "A purple car and a grey motorcycle near a fountain.",
    "A yellow taxi beside a green bicycle and a statue.",
    "An orange traffic cone by a fire hydrant and a white tent.",
    "A pedestrian next to an ambulance and a blue tractor.",
    "A red fire truck at a gas station with a crane.",
    "A black police car near a church and a playground.",
    "A silver boat under a bridge by a swimming pool.",
    "A firefighter and a cyclist near a tennis court.",
    "Smoke rising from a warehouse beside a solar panel.",
    "A crowd near a basketball court and a brown excavator.",
]
QUESTIONS = 40


def _wait(pred, timeout_s: float, what: str, poll_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        out = pred()
        if out:
            return out
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s}s waiting for {what}")


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_worker_killed_mid_exam_completes_once(
    settings, embedder, broker, queue_env, start_worker, tmp_path: Path
) -> None:
    s = broker_settings(settings, broker, tmp_path)
    w = make_world(s, embedder)
    for u in ("uav-m", "uav-x"):
        w.add_uav(u)
    w.ingest("uav-m", M0_CAPTIONS, target="global", round_id=0)
    w.ingest("uav-x", MANY_CAPTIONS, target="candidate", round_id=1, x0=3000.0)
    data = ExamCreate(round_id=1, uav_ids=["uav-x"], questions_per_uav=QUESTIONS)
    with session_scope(w.engine) as sess:
        exam, job = gae.create_exam(sess, data=data, settings=s)
    exam_id, job_id = exam.id, job.id
    send_exam_job(s, job_id)  # after the commit, as the API does

    env = worker_env(s, queue_env)
    first = start_worker(env, "w1")

    def progress() -> tuple[str, int, int]:
        with session_scope(w.engine) as sess:
            j = jobs.get_job(sess, job_id)
            return j.state, j.progress_done, j.progress_total

    def records() -> int:
        with session_scope(w.engine) as sess:
            return sess.execute(
                select(func.count()).select_from(ExamRecord).where(ExamRecord.exam_id == exam_id)
            ).scalar_one()

    # Stepped in short slices until 3 answers are committed, then left frozen (SIGSTOP), so
    # the kill lands mid-exam however fast this machine answers (stop 28: polling a running
    # worker saw all 40 before the third). Records are counted, not the throttled progress.
    freeze_when(first.pid, lambda: records() >= 3, timeout_s=90, what="3 committed answers")
    state, done, total = progress()
    n_before = records()
    os.killpg(first.pid, signal.SIGKILL)
    first.wait(timeout=10)
    assert state == "running" and 3 <= n_before < total == QUESTIONS, (state, n_before, total)
    assert done <= n_before, (done, n_before)

    start_worker(env, "w2")
    _wait(lambda: progress()[0] == "succeeded", 90, "the re-queued exam to finish", 0.2)

    with session_scope(w.engine) as sess:
        j = jobs.get_job(sess, job_id)
        assert j.attempts == 2 and j.progress_done == QUESTIONS
        n = sess.execute(
            select(func.count()).select_from(ExamRecord).where(ExamRecord.exam_id == exam_id)
        ).scalar_one()
        faulted = gae.exam_view(sess, gae.get_exam(sess, exam_id))
    assert n == QUESTIONS

    # an undisturbed run of the same exam, in-process, without the cache
    with session_scope(w.engine) as sess:
        clean, _ = gae.create_exam(sess, data=data, settings=s)
    with session_scope(w.engine) as sess:
        gae.run_exam(sess, w.store, embedder, exam_id=clean.id, settings=s, use_cache=False)
        baseline = gae.exam_view(sess, gae.get_exam(sess, clean.id))

    def essence(view: dict) -> list:
        return [
            (u["uav_id"], u["score"], u["qom"], u["questions"])
            + tuple(
                (r["question"], r["answered"], r["correct"], r["evidence"]) for r in u["records"]
            )
            for u in view["uavs"]
        ]

    assert essence(faulted) == essence(baseline)
