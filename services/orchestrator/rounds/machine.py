"""The round's state machine: which step runs from which state, and the driver loop."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from sqlalchemy import Engine

from services.config import DEFAULT_FLEET_ADAPTERS
from services.db.outage import DATABASE_DOWN, MAX_OUTAGE_S, outage_retrying
from services.db.session import session_scope
from services.errors import AppError, BackendUnavailable, Conflict
from services.orchestrator.clients import Clients
from services.orchestrator.fleet import open_fleet
from services.orchestrator.rounds import aggregate, allocate, exams, pilots, report, upload
from services.orchestrator.rounds.context import Context, Progress, crash_point
from services.orchestrator.rounds.lease import acquire_lease, owner_id, release_lease, renew_lease
from services.orchestrator.rounds.store import load, transition

log = logging.getLogger(__name__)

STATES = ("created", "pilots_received", "exams_done", "allocated", "uploads_requested",
          "uploads_ingested", "memory_merged", "closed")  # fmt: skip
TERMINAL = frozenset({"closed", "failed"})
NEXT = dict(zip(STATES[:-1], STATES[1:], strict=True))
STEPS: dict[str, Callable[[Context], dict[str, Any] | None]] = {
    "created": pilots.step_collect_pilots,
    "pilots_received": exams.step_run_exam,
    "exams_done": allocate.step_allocate,
    "allocated": upload.step_request_uploads,
    "uploads_requested": upload.step_ingest_uploads,
    "uploads_ingested": aggregate.step_merge,
    "memory_merged": report.step_close,
}


def _waits(ctx: Context, state: str) -> bool:
    """The round stops here until someone acts: a manual close, or an external upload window."""
    if state == "memory_merged" and not ctx.params.get("auto_close", True):
        return True
    external = state == "uploads_requested" and ctx.fleet is None
    return external and not upload.external_uploads_done(ctx)


def drive(
    engine: Engine,
    round_id: int,
    *,
    clients: Clients,
    progress: Progress | None = None,
    max_transient_failures: int = 3,
    max_outage_s: float = MAX_OUTAGE_S,
    fleet_adapters: dict[str, str] = DEFAULT_FLEET_ADAPTERS,
) -> str:
    """Run the round from wherever it stands until it is closed, failed, or waiting for
    ``POST /rounds/{id}/close``; returns the state it stopped in.

    A transient failure (a service unavailable after the client's own retries) leaves the state
    unchanged, so a later ``drive`` resumes; a permanent one (bad input, unknown id) fails the
    round with the reason. The database itself down (restarting, failing over) is waited out
    for up to ``max_outage_s``: the round's state lives there, so nothing can be recorded, not
    even a failure, until it is back.
    """
    owner = owner_id()
    if not acquire_lease(engine, round_id, owner):
        raise Conflict(f"round {round_id} is being driven by another process")
    try:
        with session_scope(engine) as s:
            ctx = Context(engine, round_id, clients, dict(load(s, round_id)[0].params or {}))
        ctx.progress = progress
        if (ctx.params.get("fleet") or {}).get("kind") == "scenario":
            ctx.fleet = open_fleet(ctx.params["fleet"], adapters=fleet_adapters)
        transient = 0
        # the database down: nothing is lost, the step re-runs from the same state
        outage = outage_retrying(f"round {round_id}", max_outage_s=max_outage_s)
        while True:
            try:
                stopped = outage(_step_once, ctx, owner)
            except (BackendUnavailable, Conflict) as exc:  # transient, or someone advanced it
                transient += 1
                if transient > max_transient_failures:
                    fail(engine, round_id, f"{exc.message}")
                    return "failed"
                if isinstance(exc, BackendUnavailable):
                    time.sleep(min(2.0 * transient, 10.0))
                continue
            except AppError as exc:
                fail(engine, round_id, exc.message)
                return "failed"
            if stopped is not None:
                return stopped
            transient = 0  # a step went through: the services are back
    finally:
        try:
            release_lease(engine, round_id, owner)
        except DATABASE_DOWN:  # the lease lapses by itself (LEASE_S)
            log.warning("round %s: lease not released, the database is down", round_id)


def _step_once(ctx: Context, owner: str) -> str | None:
    """Run the step of the round's current state and record its transition; the state the
    driver stops in, or None to go on. A failing step raises with the state in its message."""
    engine, round_id = ctx.engine, ctx.round_id
    with session_scope(engine) as s:
        state = load(s, round_id)[0].state
    if state in TERMINAL or _waits(ctx, state):
        return state
    renew_lease(engine, round_id, owner)
    t0 = time.perf_counter()
    ctx.report(state, event="start")
    try:
        info = STEPS[state](ctx) or {}
    except AppError as exc:
        exc.message = f"{state}: {exc.message}"
        raise
    crash_point(f"work:{state}")
    with session_scope(engine) as s:
        try:
            transition(s, round_id, from_state=state, to_state=NEXT[state], detail=info)
        except Conflict:
            s.rollback()
            return None  # someone else advanced it: look again
    ctx.report(state, event="done", seconds=time.perf_counter() - t0, **info)
    crash_point(f"after:{NEXT[state]}")
    return None


def fail(engine: Engine, round_id: int, reason: str) -> None:
    """Move a live round to ``failed`` with the reason (no-op on a terminal one)."""
    with session_scope(engine) as s:
        rnd, _ = load(s, round_id)
        if rnd.state in TERMINAL:
            return
        transition(s, round_id, from_state=rnd.state, to_state="failed", error=reason[:2000])
