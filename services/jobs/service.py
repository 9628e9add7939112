"""Job lifecycle over the ``jobs`` table: create, get, claim, heartbeat, finish, fail, cancel, reap.

Every transition is one conditional ``UPDATE ... WHERE state = ... AND lease = ...`` so that two
workers (a redelivered message, a re-queued job, a worker that was presumed dead) can never both
own a job: the one whose update matched a row wins, the other sees ``False``/``None`` and stops.
Functions only flush; callers commit at their edge (request, task wrapper).
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from services.errors import Conflict, NotFound
from services.jobs.models import TERMINAL_STATES, Job
from services.timeutil import naive_utcnow as utcnow  # naive UTC, as the tables store it


class JobLost(Exception):
    """The running task no longer owns its job (cancelled, reaped, or finished by another run)."""


@dataclass(frozen=True)
class Claim:
    """Proof that one run owns a job until it finishes or its heartbeat goes stale."""

    job_id: str
    lease: str
    attempt: int


def create_job(
    session: Session,
    *,
    kind: str,
    params: dict[str, Any] | None = None,
    total: int = 0,
    max_attempts: int = 3,
    job_id: str | None = None,
) -> Job:
    now = utcnow()
    job = Job(
        id=job_id or uuid.uuid4().hex,
        kind=kind,
        state="queued",
        progress_done=0,
        progress_total=total,
        attempts=0,
        max_attempts=max_attempts,
        params=params or {},
        created_at=now,
        updated_at=now,
    )
    session.add(job)
    session.flush()
    return job


def get_job(session: Session, job_id: str) -> Job:
    job = session.get(Job, job_id, populate_existing=True)
    if job is None:
        raise NotFound(f"unknown job '{job_id}'", details={"job_id": job_id})
    return job


def claim_job(session: Session, job_id: str, *, worker: str = "") -> Claim | None:
    """Move a queued job to running under a fresh lease; ``None`` when someone else has it."""
    lease = uuid.uuid4().hex
    now = utcnow()
    res = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.state == "queued")
        .values(
            state="running",
            lease=lease,
            worker=worker[:200],
            attempts=Job.attempts + 1,
            heartbeat_at=now,
            started_at=now,
            updated_at=now,
            error=None,
        )
        .execution_options(synchronize_session=False)
    )
    if res.rowcount != 1:
        return None
    attempt = session.execute(select(Job.attempts).where(Job.id == job_id)).scalar_one()
    return Claim(job_id=job_id, lease=lease, attempt=int(attempt))


def heartbeat(
    session: Session, claim: Claim, *, done: int | None = None, total: int | None = None
) -> None:
    """Refresh the lease (and progress); raises :class:`JobLost` if this run no longer owns it."""
    now = utcnow()
    values: dict[str, Any] = {"heartbeat_at": now, "updated_at": now}
    if done is not None:
        values["progress_done"] = done
    if total is not None:
        values["progress_total"] = total
    res = session.execute(
        update(Job)
        .where(Job.id == claim.job_id, Job.state == "running", Job.lease == claim.lease)
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    if res.rowcount != 1:
        raise JobLost(claim.job_id)


def finish_job(session: Session, claim: Claim, *, result: dict[str, Any] | None = None) -> bool:
    """Mark succeeded; ``False`` when the lease was lost meanwhile (the result is then dropped)."""
    now = utcnow()
    res = session.execute(
        update(Job)
        .where(Job.id == claim.job_id, Job.state == "running", Job.lease == claim.lease)
        .values(
            state="succeeded",
            result=result,
            progress_done=Job.progress_total,
            finished_at=now,
            updated_at=now,
            heartbeat_at=now,
        )
        .execution_options(synchronize_session=False)
    )
    return res.rowcount == 1


def fail_job(session: Session, claim: Claim, *, error: str) -> bool:
    now = utcnow()
    res = session.execute(
        update(Job)
        .where(Job.id == claim.job_id, Job.state == "running", Job.lease == claim.lease)
        .values(state="failed", error=error[:4000], finished_at=now, updated_at=now)
        .execution_options(synchronize_session=False)
    )
    return res.rowcount == 1


def cancel_job(session: Session, job_id: str) -> Job:
    """Cancel a queued or running job (a running task stops at its next heartbeat)."""
    job = get_job(session, job_id)
    if job.state in TERMINAL_STATES:
        if job.state == "cancelled":
            return job
        raise Conflict(f"job '{job_id}' already {job.state}", details={"state": job.state})
    now = utcnow()
    session.execute(
        update(Job)
        .where(Job.id == job_id, Job.state.in_(("queued", "running")))
        .values(state="cancelled", lease=None, finished_at=now, updated_at=now)
        .execution_options(synchronize_session=False)
    )
    return get_job(session, job_id)


def reap_stale(
    session: Session, *, stale_after_s: float, kinds: tuple[str, ...] | None = None
) -> list[str]:
    """Re-queue running jobs whose heartbeat is older than ``stale_after_s``; returns their ids.

    A job that has used up ``max_attempts`` is failed instead. The caller commits, then enqueues
    the returned ids (a task that finds its job not ``queued`` any more simply exits).
    """
    now = utcnow()
    cutoff = now - timedelta(seconds=stale_after_s)
    stmt = select(Job.id, Job.lease, Job.attempts, Job.max_attempts).where(
        Job.state == "running", Job.heartbeat_at < cutoff
    )
    if kinds:
        stmt = stmt.where(Job.kind.in_(kinds))
    requeued: list[str] = []
    for job_id, lease, attempts, max_attempts in session.execute(stmt).all():
        exhausted = attempts >= max_attempts
        values: dict[str, Any] = {"lease": None, "updated_at": now}
        if exhausted:
            values.update(
                state="failed",
                finished_at=now,
                error=f"worker lost {attempts} time(s); gave up after max_attempts={max_attempts}",
            )
        else:
            values.update(state="queued", error=None)
        res = session.execute(
            update(Job)
            .where(Job.id == job_id, Job.state == "running", Job.lease == lease)
            .values(**values)
            .execution_options(synchronize_session=False)
        )
        if res.rowcount == 1 and not exhausted:
            requeued.append(job_id)
    return requeued


def job_view(job: Job, *, result_url: str | None = None) -> dict[str, Any]:
    """The ``GET /jobs/{id}`` body (docs/architecture.md)."""
    return {
        "id": job.id,
        "kind": job.kind,
        "state": job.state,
        "progress": {"done": job.progress_done, "total": job.progress_total},
        "attempts": job.attempts,
        "error": job.error,
        "result_url": result_url,
        "created_at": job.created_at,
        "updated_at": job.updated_at,
        "heartbeat_at": job.heartbeat_at,
    }


def unsent_queued(
    session: Session, *, older_than_s: float, kinds: tuple[str, ...] | None = None
) -> list[str]:
    """Ids of jobs still queued after ``older_than_s``: their message may never have been sent
    (broker down at enqueue time, or a broker that lost it). Re-sending is safe: only one run
    can claim a queued job, the others exit."""
    cutoff = utcnow() - timedelta(seconds=older_than_s)
    stmt = select(Job.id).where(Job.state == "queued", Job.updated_at < cutoff)
    if kinds:
        stmt = stmt.where(Job.kind.in_(kinds))
    ids = list(session.execute(stmt.order_by(Job.created_at)).scalars())
    if ids:  # push their clock so the next sweep does not resend them at once
        session.execute(
            update(Job)
            .where(Job.id.in_(ids), Job.state == "queued")
            .values(updated_at=utcnow())
            .execution_options(synchronize_session=False)
        )
    return ids
