"""Stages ``allocated → uploads_requested → uploads_ingested``: the decision, then the uploads.

A simulated fleet flies (one channel update per realised snapshot) and uploads what its rates
deliver by the deadline; an external fleet uploads by itself and the round waits the window out.
"""

from __future__ import annotations

import math
from datetime import UTC, timedelta
from typing import Any

from sqlalchemy import func, select

from services.db.session import session_scope
from services.orchestrator.fleet import frame_body
from services.orchestrator.models import RoundChannelUpdate, RoundEvent, RoundUav
from services.orchestrator.rounds.channel import deliverable_bits, update_channel
from services.orchestrator.rounds.context import RATE_SLACK, Context, crash_point
from services.orchestrator.rounds.store import load, now, uavs_of


def step_request_uploads(ctx: Context) -> dict[str, Any]:
    """allocated → uploads_requested: publish the decision (GET /rounds/{id}/decision)."""
    budgets = ctx.params["budgets"]
    with session_scope(ctx.engine) as s:
        _, det = load(s, ctx.round_id)
        det.upload_deadline_s = float(budgets["deadline_s"])
        n = sum(u.selected for u in uavs_of(s, ctx.round_id))
    return {"selected": n, "decision_version": det.decision_version}


def fly(ctx: Context) -> int:
    """The fast timescale of a simulated flight: one channel update per realised snapshot.

    A scenario fleet on a dynamic channel plays its UAVs' CSI reports: at each 1-s snapshot
    of the flight (mission time 0 = the end of the pilot phase, as the planned channel
    assumes) the round re-allocates power with the set fixed (:func:`update_channel`, real
    ``/allocate/power`` calls), so what each upload delivers by the deadline comes from the
    realised channel, blockage included. Resumable: snapshots already posted are skipped.
    Returns the number of updates posted now.
    """
    ch = ctx.channel
    if ctx.fleet is None or ch.get("source") != "scenario":
        return 0
    with session_scope(ctx.engine) as s:
        _, det = load(s, ctx.round_id)
        pilot_time_s = float((det.decision or {}).get("pilot_time_s") or 0.0)
        uavs = uavs_of(s, ctx.round_id)
        ids = [u.uav_id for u in uavs]
        if not any(u.selected for u in uavs):
            return 0
        done = s.scalar(
            select(func.max(RoundChannelUpdate.at_s)).where(
                RoundChannelUpdate.round_id == ctx.round_id
            )
        )
    series = ctx.fleet.channel_series(ids)
    if series is None:
        return 0
    deadline_s = float(ctx.params["budgets"]["deadline_s"])
    posted = 0
    times = series[0]
    for i, t in enumerate(times):
        at = pilot_time_s + float(t)
        if at > deadline_s:
            break
        if done is not None and at <= float(done) + 1e-9:
            continue
        update_channel(
            ctx.engine,
            ctx.round_id,
            clients=ctx.clients,
            channel={"source": "scenario", "receiver": ch.get("receiver", "mrc")},
            at_s=at,
            fleet=ctx.fleet,
        )
        posted += 1
        if i % 20 == 0:
            ctx.report("uploads_requested", event="flight", at_s=at, snapshots=len(times))
    return posted


def _frame_limit(ctx: Context, u: RoundUav, n_frames: int, pilot_time_s: float) -> int:
    """How many of ``u``'s frames its rates deliver by the deadline (all, within the slack)."""
    if u.payload_bits <= 0:
        return n_frames
    bits = deliverable_bits(
        ctx.engine,
        ctx.round_id,
        u,
        deadline_s=float(ctx.params["budgets"]["deadline_s"]),
        pilot_time_s=pilot_time_s,
    )
    frac = min(1.0, bits / max(u.payload_bits - u.pilot_bits, 1.0))
    return int(math.floor(frac * n_frames)) if frac < 1.0 - RATE_SLACK else n_frames


def post_frames(ctx: Context, uav_id: str, frames: list) -> int:
    """Send frames to ingestion; returns how many it kept (``stored``, or ``folded`` into a
    keyframe by the keyframe policy: received, an observation of a stored frame)."""
    res = ctx.clients.ingestion.post_frames(
        uav_id, [frame_body(f) for f in frames], round_id=ctx.round_id
    )
    return sum(1 for r in res if r.get("status") in ("stored", "folded"))


def _upload(ctx: Context, u: RoundUav, frames: list, limit: int, batch: int) -> int:
    """Upload ``frames[u.frames_uploaded:limit]`` in committed batches; returns frames sent."""
    uploaded = 0
    for i in range(u.frames_uploaded, limit, batch):
        chunk = frames[i : min(i + batch, limit)]
        stored = post_frames(ctx, u.uav_id, chunk)
        with session_scope(ctx.engine) as s:
            row = s.get(RoundUav, (ctx.round_id, u.uav_id))
            row.frames_uploaded = i + len(chunk)
            row.frames_stored = min(row.frames_stored + stored, row.frames_uploaded)
            row.upload_status = "uploading"
        uploaded += len(chunk)
        ctx.batch_counter[0] += 1
        ctx.report("uploads_requested", event="batch", uav_id=u.uav_id, done=i + len(chunk))
        crash_point(f"upload_batch:{ctx.batch_counter[0]}")
    return uploaded


def step_ingest_uploads(ctx: Context) -> dict[str, Any]:
    """uploads_requested → uploads_ingested: the selected UAVs upload their memories.

    Each committed batch advances ``frames_uploaded``, so a resume continues where the killed
    driver stopped (re-sending one batch at most, which ingestion deduplicates). A UAV whose
    rates under the channel updates cannot deliver its payload by the deadline uploads only the
    frames that fit and is reported ``incomplete``.
    """
    if ctx.fleet is None:
        return _external_summary(ctx)
    flown = fly(ctx)
    batch = int((ctx.params.get("fleet") or {}).get("upload_batch", 500))
    with session_scope(ctx.engine) as s:
        _, det = load(s, ctx.round_id)
        pilot_time_s = float((det.decision or {}).get("pilot_time_s") or 0.0)
        todo = [u for u in uavs_of(s, ctx.round_id) if u.selected]
    uploaded = 0
    for u in todo:
        frames = ctx.fleet.frames(u.uav_id)
        limit = _frame_limit(ctx, u, len(frames), pilot_time_s)
        uploaded += _upload(ctx, u, frames, limit, batch)
        with session_scope(ctx.engine) as s:
            row = s.get(RoundUav, (ctx.round_id, u.uav_id))
            row.frames_uploaded = max(row.frames_uploaded, limit)
            row.upload_status = "complete" if limit >= len(frames) else "incomplete"
            if row.payload_bits:
                row.delivered_bits = row.pilot_bits + (row.payload_bits - row.pilot_bits) * (
                    limit / max(len(frames), 1)
                )
    return {"frames_uploaded": uploaded, "channel_updates": flown}


def external_uploads_done(ctx: Context) -> bool:
    """External fleets upload by themselves; the round waits for its deadline to pass."""
    with session_scope(ctx.engine) as s:
        load(s, ctx.round_id)
        entered = s.scalars(
            select(RoundEvent.at).where(
                RoundEvent.round_id == ctx.round_id, RoundEvent.to_state == "uploads_requested"
            )
        ).first()
    if entered is None:
        return False
    if entered.tzinfo is None:
        entered = entered.replace(tzinfo=UTC)
    wait_s = float(
        ctx.params.get("fleet", {}).get("upload_wait_s") or ctx.params["budgets"]["deadline_s"]
    )
    return now() >= entered + timedelta(seconds=wait_s)


def _external_summary(ctx: Context) -> dict[str, Any]:
    with session_scope(ctx.engine) as s:
        for u in uavs_of(s, ctx.round_id):
            if u.selected and u.upload_status in ("pending", "uploading"):
                u.upload_status = (
                    "complete" if u.frames_uploaded >= u.frames_total else "incomplete"
                )
    return {}
