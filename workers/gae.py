"""GAE tasks: run one exam job, and reap jobs whose worker died.

Tasks take a job id and re-fetch everything inside. ``execute_job`` claims the job (only one
run can), heartbeats from a side thread while the exam runs, commits after every answered
question (so a re-queued job resumes instead of restarting), and records the outcome in the
jobs table. The database going away mid-exam is waited out (``services.db.outage``), then the
exam resumes from its last committed record. The reaper runs as a periodic task (``celery
beat``) and, unless ``LAQA_WORKER_REAPER=0``, in a thread of every worker, so a worker started
after a crash picks up the dead worker's job by itself.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from typing import Any

from celery.signals import worker_ready, worker_shutdown

from services.config import Settings, get_settings
from services.db.outage import DATABASE_DOWN, outage_retrying
from services.db.session import get_engine, session_factory, session_scope
from services.errors import AppError
from services.gae import service as gae
from services.jobs import service as jobs
from services.observability import metrics as obs_metrics
from workers.celery_app import celery_app, gae_queue

log = logging.getLogger(__name__)
PROGRESS_WRITE_S = 0.25


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


_backends: dict[tuple[str, str, str], tuple[Any, Any]] = {}
_backends_lock = threading.Lock()


def backends(settings: Settings) -> tuple[Any, Any]:
    """The process-wide (store, embedder) for these settings, built on first use."""
    key = (settings.milvus_uri, settings.milvus_collection_prefix, settings.embedding_model)
    with _backends_lock:
        if key not in _backends:
            from services.embedding import get_embedder
            from services.memory.client import open_store

            embedder = get_embedder(settings)
            _backends[key] = (open_store(settings, dim=embedder.dim), embedder)
        return _backends[key]


def llm_for(settings: Settings, backend: str) -> Any:
    """The LLM behind a non-extractive backend, through ``services.llm``."""
    if backend == "extractive":
        return None
    from services import llm as llm_pkg

    factory = getattr(llm_pkg, "get_llm", None) or getattr(llm_pkg, "make_llm", None)
    if factory is None:
        raise AppError(f"no LLM factory in services.llm for backend {backend!r}")
    return factory(settings, backend=backend)


class Heartbeat:
    """Keeps a claim alive from a side thread and carries progress; notices loss of the job."""

    def __init__(self, engine: Any, claim: jobs.Claim, interval_s: float) -> None:
        self.engine = engine
        self.claim = claim
        self.interval_s = interval_s
        self.lost = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._last_write = 0.0
        self.done: int | None = None
        self.total: int | None = None
        self._thread = threading.Thread(target=self._run, name="laqa-heartbeat", daemon=True)

    def __enter__(self) -> Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def beat(self) -> None:
        with self._lock:
            try:
                with session_scope(self.engine) as s:
                    jobs.heartbeat(s, self.claim, done=self.done, total=self.total)
                self._last_write = time.monotonic()
            except jobs.JobLost:
                self.lost.set()
            except DATABASE_DOWN as exc:  # the exam waits the outage out; beat again next tick
                log.warning("heartbeat of job %s not written: %s", self.claim.job_id, exc)

    def progress(self, done: int, total: int) -> None:
        """Called after each committed record; raises JobLost once the job is gone."""
        self.done, self.total = done, total
        if time.monotonic() - self._last_write >= PROGRESS_WRITE_S or done == total:
            self.beat()
        if self.lost.is_set():
            raise jobs.JobLost(self.claim.job_id)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.beat()


def execute_job(job_id: str, settings: Settings | None = None) -> str:
    """Run one exam job to its end; returns what happened (for logs and tests)."""
    s = settings or get_settings()
    engine = get_engine(s)
    with session_scope(engine) as sess:
        claim = jobs.claim_job(sess, job_id, worker=worker_name())
        if claim is None:
            return "skipped"
        exam_id = str(jobs.get_job(sess, job_id).params["exam_id"])
    session = session_factory(engine)()
    # the database down mid-exam: roll back the question in flight, wait, resume from the last
    # committed record (run_exam skips answered questions); only a long outage fails the job
    outage = outage_retrying(f"exam job {job_id}")
    try:
        with Heartbeat(engine, claim, s.job_heartbeat_s) as hb:

            def on_progress(done: int, total: int) -> None:
                session.commit()
                hb.progress(done, total)

            def sit() -> None:
                session.rollback()
                store, embedder = backends(s)
                exam = gae.get_exam(session, exam_id)
                llm = llm_for(s, exam.params.get("backend", "extractive"))
                gae.run_exam(
                    session,
                    store,
                    embedder,
                    exam_id=exam_id,
                    settings=s,
                    llm=llm,
                    on_progress=on_progress,
                )
                session.commit()

            try:
                outage(sit)
            except jobs.JobLost:
                session.rollback()
                return "lost"
            except Exception as exc:  # recorded on the job; the task itself must not loop
                session.rollback()
                msg = exc.message if isinstance(exc, AppError) else f"{type(exc).__name__}: {exc}"
                log.exception("exam job %s failed", job_id)
                with session_scope(engine) as s2:
                    if jobs.fail_job(s2, claim, error=msg):
                        gae.mark_exam(s2, exam_id, "failed")
                return "failed"

        def finish() -> bool:
            with session_scope(engine) as s2:
                return jobs.finish_job(
                    s2, claim, result={"exam_id": exam_id, "result_url": f"/exams/{exam_id}"}
                )

        return "succeeded" if outage(finish) else "lost"
    finally:
        session.close()


@celery_app.task(name="laqa.gae.run_exam", acks_late=True, reject_on_worker_lost=True)
def run_exam_task(job_id: str) -> str:
    t0 = time.perf_counter()
    outcome = execute_job(job_id)
    if outcome != "skipped":  # a redelivery of a job another run owns did no exam
        obs_metrics.observe_job("exam", outcome, time.perf_counter() - t0)
    return outcome


def enqueue(job_id: str) -> None:
    """Send a job to the workers (after the commit that created or re-queued it)."""
    run_exam_task.apply_async(args=[job_id], queue=gae_queue())


def reap_and_requeue(settings: Settings | None = None) -> list[str]:
    """Re-queue jobs with a stale heartbeat, re-send queued jobs nobody picked up; returns ids."""
    s = settings or get_settings()
    with session_scope(get_engine(s)) as sess:
        ids = jobs.reap_stale(sess, stale_after_s=s.job_stale_after_s, kinds=(gae.JOB_KIND,))
        ids += jobs.unsent_queued(sess, older_than_s=4 * s.job_stale_after_s, kinds=(gae.JOB_KIND,))
    for job_id in ids:
        log.warning("re-queueing job %s", job_id)
        enqueue(job_id)
    return ids


@celery_app.task(name="laqa.gae.reap", acks_late=False)
def reap_task() -> list[str]:
    return reap_and_requeue()


_reaper_stop = threading.Event()


def _reaper_loop(interval_s: float) -> None:
    while not _reaper_stop.wait(interval_s):
        try:
            reap_and_requeue()
        except DATABASE_DOWN as exc:  # an outage: no traceback every tick, try again next one
            log.warning("reaper sweep skipped, the database is unavailable: %s", exc)
        except Exception:  # a broker hiccup: try again next tick
            log.exception("reaper sweep failed")


def _warm_up() -> None:
    try:
        import torch

        # one query embedding at a time: extra intra-op threads only contend for the cores
        torch.set_num_threads(get_settings().torch_threads)
        backends(get_settings())
    except Exception:  # the first task will report it properly
        log.exception("warm-up of the embedder / Milvus store failed")


@worker_ready.connect
def _start_reaper(**_: Any) -> None:
    """Warm the model up (a re-queued job should not wait for imports) and start the reaper."""
    threading.Thread(target=_warm_up, name="laqa-warmup", daemon=True).start()
    if not get_settings().worker_reaper:
        return
    interval = max(0.5, get_settings().job_heartbeat_s)
    threading.Thread(target=_reaper_loop, args=(interval,), name="laqa-reaper", daemon=True).start()


@worker_shutdown.connect
def _stop_reaper(**_: Any) -> None:
    _reaper_stop.set()
