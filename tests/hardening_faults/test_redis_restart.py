"""Redis, the Celery broker, restarts while a GAE exam runs: every exam finishes, once.

A private ``redis-server`` on a free port (restarting the shared one at 6379 would cut every
other test's broker) without persistence, so a restart loses what it held, as a crashed cache
node does: the running exam's unacknowledged message and the next exam's queued one. A real
Celery worker (solo pool) runs exam A; mid-exam Redis is killed with SIGKILL and started
again on the same port. A must finish in the run that holds it, and B, whose message died
with Redis, must be sent again from the jobs table (the reaper's ``unsent_queued``) and run
once: each exam has exactly its questions' records.

The worker runs as ``laqa up`` and compose run it, under a supervisor that restarts it when it
exits. It normally reconnects; but kombu can drop its transport while it tears the broken
connection down (``_connparams`` then reads ``None.hostname``), and the worker exits on that
"unrecoverable error". Either way every exam must finish once; one restart is allowed and
the test prints which path it took.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select

from services.db.session import session_scope
from services.gae import service as gae
from services.gae.models import ExamRecord
from services.gae.schemas import ExamCreate
from services.jobs import service as jobs
from services.memory.server import free_port, port_open
from tests.gae.world import M0_CAPTIONS, make_world
from tests.hardening_faults.conftest import wait_until
from tests.stepping import freeze_when
from tests.workers.conftest import spawn_worker, worker_env
from tests.workers.test_fault import MANY_CAPTIONS
from workers.celery_app import send_exam_job

pytestmark = pytest.mark.fault

QUESTIONS_A = 40  # the worker is frozen mid-exam for the kill (below)
QUESTIONS_B = 3


@dataclass
class PrivateRedis:
    """One ``redis-server`` without persistence on a free loopback port."""

    root: Path
    port: int
    process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> PrivateRedis:
        exe = shutil.which("redis-server")
        if exe is None:
            pytest.fail("redis-server is not installed (apt-get install redis-server)")
        cmd = [exe, "--port", str(self.port), "--bind", "127.0.0.1", "--save", ""]
        cmd += ["--appendonly", "no", "--dir", str(self.root)]
        log = open(self.root / "redis.log", "ab")  # noqa: SIM115 - the child owns it
        try:
            self.process = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)  # noqa: S603
        finally:
            log.close()
        wait_until(lambda: port_open("127.0.0.1", self.port), timeout_s=30, what="redis-server")
        return self

    def kill(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=10)
        self.process = None


@pytest.fixture
def private_redis(tmp_path: Path) -> Iterator[PrivateRedis]:
    redis = PrivateRedis(tmp_path, free_port()).start()
    try:
        yield redis
    finally:
        redis.kill()


def _records(engine: Any, exam_id: str) -> int:
    with session_scope(engine) as s:
        return s.execute(
            select(func.count()).select_from(ExamRecord).where(ExamRecord.exam_id == exam_id)
        ).scalar_one()


def test_redis_restart_mid_exam_finishes_every_exam_once(
    settings: Any, embedder: Any, private_redis: PrivateRedis, tmp_path: Path
) -> None:
    tag = os.urandom(4).hex()
    s = settings.model_copy(
        update={
            "broker_url": private_redis.url,
            "result_backend": private_redis.url,
            "gae_queue": f"laqa-gae-{tag}",
            # a stale claim is reaped after 8 s (a queued job re-sent after 32 s): short enough
            # for the test, long enough that a loaded machine's slow heartbeat is no "death"
            "job_heartbeat_s": 0.5,
            "job_stale_after_s": 8.0,
        }
    )
    w = make_world(s, embedder)
    for u in ("uav-m", "uav-x"):
        w.add_uav(u)
    w.ingest("uav-m", M0_CAPTIONS, target="global", round_id=0)
    w.ingest("uav-x", MANY_CAPTIONS, target="candidate", round_id=1, x0=3000.0)
    made = []
    for n in (QUESTIONS_A, QUESTIONS_B):
        data = ExamCreate(round_id=1, uav_ids=["uav-x"], questions_per_uav=n)
        with session_scope(w.engine) as sess:
            exam, job = gae.create_exam(sess, data=data, settings=s)
        made.append((exam.id, job.id, n))
    for _, job_id, _ in made:
        send_exam_job(s, job_id)  # after the commit, as the API does
    (exam_a, job_a, _), (exam_b, job_b, _) = made

    env = worker_env(s, {"LAQA_GAE_QUEUE": s.gae_queue, "LAQA_BROKER_KEY_PREFIX": ""})

    def start_worker() -> subprocess.Popen[bytes]:
        return spawn_worker(env, f"w-{tag}", tmp_path / "worker.log")

    worker = start_worker()
    restarts: list[int | None] = []

    def supervised() -> None:
        """Restart an exited worker, as the supervisor of ``laqa up`` does."""
        nonlocal worker
        if worker.poll() is not None:
            restarts.append(worker.returncode)
            worker = start_worker()

    def job(job_id: str) -> Any:
        with session_scope(w.engine) as sess:
            return jobs.get_job(sess, job_id)

    def both_done() -> bool:
        supervised()
        return job(job_a).state == "succeeded" and job(job_b).state == "succeeded"

    try:
        # Stepped in short slices until A has 2 committed answers, then frozen (SIGSTOP), so
        # however fast this machine answers, the kill lands while A runs (polling a running
        # worker, then stopping it, lost that race on quiet machines). Records are counted,
        # not the job's progress, which is written at most every 0.25 s.
        freeze_when(
            worker.pid, lambda: _records(w.engine, exam_a) >= 2, timeout_s=180,
            what="exam A to start",
        )  # fmt: skip
        try:
            private_redis.kill()  # the running message (unacked) and B's queued one are gone
            a = job(job_a)
            assert a.state == "running" and a.progress_done < QUESTIONS_A, (
                a.state,
                a.progress_done,
            )
            assert job(job_b).state == "queued"
        finally:
            os.killpg(worker.pid, signal.SIGCONT)
        time.sleep(1.0)  # down for a moment: the running worker's connection sees the loss
        private_redis.start()

        wait_until(both_done, timeout_s=240, what="both exams to finish after the restart")
        assert len(restarts) <= 1, f"the worker exited {len(restarts)} times: {restarts}"
        print(f"worker restarts after the broker restart: {len(restarts)} (exit codes {restarts})")
    finally:
        if worker.poll() is None:
            os.killpg(worker.pid, signal.SIGKILL)
        worker.wait(timeout=10)
    worker_log = (tmp_path / "worker.log").read_text(errors="replace")
    for job_id, exam_id, n in ((job_a, exam_a, QUESTIONS_A), (job_b, exam_b, QUESTIONS_B)):
        j = job(job_id)
        assert j.attempts == 1 and j.progress_done == n, (job_id, j.attempts, j.progress_done)
        assert _records(w.engine, exam_id) == n, worker_log[-3000:]
    assert "re-queueing job " + job_b in worker_log  # B came back from the jobs table
