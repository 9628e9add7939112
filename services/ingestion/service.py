"""The ingestion write path and its reads.

Order of work, chosen so nothing is half-stored and nothing is lost:

1. validate every frame of the request (pose, numbers, images, captions, duplicates) before
   writing anything, so bad input is refused whole;
2. write the SQL rows (status ``pending``) and the image blobs, and **commit**: from here on the
   frame exists and a failure later can only leave it ``pending`` / ``failed``, never dropped;
3. caption the frames that came without one, embed the captions and upsert the vectors in
   overlapped chunks (``services.ingestion.pipeline``; id = SQL frame id, so a repeat overwrites,
   never doubles), each collection sealed once;
4. mark the frames ``stored`` (or ``failed`` with the error and an attempt count) and commit.

:func:`retry_pending` runs step 3–4 again for frames left behind (Milvus down, captioner down,
process killed); it is called on each batch upload, at ``laqa up`` start and by
``POST /frames/retry-pending``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
from sqlalchemy import func, insert, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value

from services.blobs import BlobStore, sha256_hex
from services.config import Settings
from services.db.models import Frame, Memory, Pilot, Uav
from services.errors import Conflict, InvalidInput, NotFound, PayloadTooLarge
from services.ingestion.captions import caption_missing
from services.ingestion.images import check_image
from services.ingestion.keyframes import fold_observations, keyframe_policy
from services.ingestion.pipeline import budget_for, sealer_for, write_vectors
from services.ingestion.schemas import FrameMeta, UavCreate
from services.memory.schemas import MAX_CAPTION_BYTES, MemoryFilter, MemoryHit, MemoryRecord
from services.objects.index import on_frames_stored

log = logging.getLogger(__name__)

Target = Literal["global", "candidate"]
MAX_ATTEMPTS = 10
RETRY_CHUNK = 500
DONE = ("stored", "folded")  # a folded frame is stored as an observation of its keyframe


class Encoder(Protocol):
    dim: int

    def encode(self, texts: Sequence[str]) -> np.ndarray: ...


@dataclass
class IngestContext:
    """The backends one ingestion call writes through (built once per process by the API)."""

    store: Any  # services.memory.store.MemoryStore
    embedder: Encoder
    blobs: BlobStore
    settings: Settings
    captioner: Any = None  # services.captioning Captioner; None: captions must be provided
    keyframes: bool | None = None  # keyframe policy for this context; None: the settings'


@dataclass
class FrameInput:
    """One validated-to-be frame: its metadata and the raw image bytes, if any."""

    meta: FrameMeta
    image: bytes | None = None
    field: str = "frame"  # how error messages name it ("frames[3]", "metadata")


@dataclass
class FrameOutcome:
    frame: Frame
    created: bool


@dataclass
class RetryReport:
    attempted: int = 0
    stored: int = 0
    failed: int = 0
    errors: list[str] = field(default_factory=list)


# --- UAVs ------------------------------------------------------------------------------------
def upsert_uav(session: Session, *, data: UavCreate) -> tuple[Uav, bool]:
    """Register a UAV or update its platform / camera profile; returns ``(uav, created)``."""
    uav = session.get(Uav, data.id)
    if uav is None:
        uav = Uav(id=data.id, platform=data.platform, camera_profile=data.camera_profile)
        session.add(uav)
        try:
            session.flush()
        except IntegrityError:  # registered concurrently: fall through to the update
            session.rollback()
            uav = session.get(Uav, data.id)
            if uav is None:
                raise
        else:
            return uav, True
    uav.platform = data.platform
    uav.camera_profile = data.camera_profile
    session.flush()
    return uav, False


def get_uav(session: Session, uav_id: str) -> Uav:
    uav = session.get(Uav, uav_id)
    if uav is None:
        raise NotFound(
            f"unknown UAV {uav_id!r}: register it with POST /uavs first",
            details={"field": "uav_id", "uav_id": uav_id},
        )
    return uav


def list_uavs(session: Session) -> list[Uav]:
    return list(session.scalars(select(Uav).order_by(Uav.id)))


# --- validation ------------------------------------------------------------------------------
def validate_frames(items: Sequence[FrameInput], settings: Settings) -> list[str | None]:
    """Refuse the whole request on the first bad frame; returns each frame's image sha256."""
    if len(items) > settings.max_batch_frames:
        raise PayloadTooLarge(
            f"frames has {len(items)} entries, over the limit of {settings.max_batch_frames}",
            details={"field": "frames", "max_batch_frames": settings.max_batch_frames},
        )
    seen: dict[int, str] = {}
    shas: list[str | None] = []
    for item in items:
        meta, where = item.meta, item.field
        if meta.index in seen:
            raise InvalidInput(
                f"{where}.index {meta.index} repeats {seen[meta.index]}",
                details={"field": f"{where}.index"},
            )
        seen[meta.index] = where
        if meta.caption is not None and len(meta.caption.encode("utf-8")) > MAX_CAPTION_BYTES:
            raise InvalidInput(
                f"{where}.caption is longer than {MAX_CAPTION_BYTES} UTF-8 bytes",
                details={"field": f"{where}.caption"},
            )
        if meta.caption is None:
            if settings.caption_backend == "provided":
                raise InvalidInput(
                    f"{where}.caption is required: caption_backend is 'provided'",
                    details={"field": f"{where}.caption"},
                )
            if item.image is None:
                raise InvalidInput(
                    f"{where} needs a caption or an image to caption",
                    details={"field": f"{where}.caption"},
                )
        if item.image is not None:
            check_image(item.image, max_bytes=settings.max_image_bytes, field=f"{where}.image")
            shas.append(sha256_hex(item.image))
        else:
            shas.append(None)
    return shas


def _differences(frame: Frame, meta: FrameMeta, image_sha: str | None) -> list[str]:
    """Fields in which a re-sent frame disagrees with the stored one (empty: same frame)."""
    diff = []
    if frame.time != meta.time:
        diff.append("time")
    if frame.pose != list(meta.pose):
        diff.append("pose")
    if image_sha is not None and frame.image_sha256 not in (None, image_sha):
        diff.append("image")
    if (
        meta.caption is not None
        and frame.caption_source == "provided"
        and frame.caption != meta.caption
    ):
        diff.append("caption")
    if meta.payload_bits is not None and frame.payload_bits not in (None, meta.payload_bits):
        diff.append("payload_bits")
    return diff


# --- the write path --------------------------------------------------------------------------
def _already_sent(
    session: Session,
    *,
    uav_id: str,
    items: Sequence[FrameInput],
    shas: Sequence[str | None],
    idempotency_key: str | None,
) -> dict[int, Frame]:
    """The stored frames these items re-send, by index; a re-send that disagrees is a 409."""
    if idempotency_key is not None:
        keyed = session.scalars(
            select(Frame).where(Frame.idempotency_key == idempotency_key)
        ).first()
        if keyed is not None:
            item = items[0]
            diff = _differences(keyed, item.meta, shas[0])
            if keyed.uav_id != uav_id or keyed.index != item.meta.index or diff or len(items) != 1:
                raise Conflict(
                    f"Idempotency-Key {idempotency_key!r} was used for another request "
                    f"(frame {keyed.id}: {keyed.uav_id} #{keyed.index})",
                    details={"field": "Idempotency-Key", "frame_id": keyed.id, "differs": diff},
                )

    indexes = [it.meta.index for it in items]
    existing: dict[int, Frame] = {}
    for start in range(0, len(indexes), 900):
        chunk = indexes[start : start + 900]
        rows = session.scalars(select(Frame).where(Frame.uav_id == uav_id, Frame.index.in_(chunk)))
        existing.update({f.index: f for f in rows})
    for item, sha in zip(items, shas, strict=True):
        old = existing.get(item.meta.index)
        if old is not None and (diff := _differences(old, item.meta, sha)):
            raise Conflict(
                f"{item.field}: frame {uav_id} #{item.meta.index} was already uploaded with a "
                f"different {', '.join(diff)} (frame {old.id})",
                details={"field": f"{item.field}.index", "frame_id": old.id, "differs": diff},
            )
    return existing


def ingest_frames(
    session: Session,
    ctx: IngestContext,
    *,
    uav_id: str,
    items: Sequence[FrameInput],
    target: Target = "global",
    round_id: int = 0,
    idempotency_key: str | None = None,
) -> list[FrameOutcome]:
    """Store frames of one UAV into the global memory or as candidate (pilot) frames.

    Re-sent frames (same ``(uav_id, index)`` or ``idempotency_key``) are answered with the stored
    row (``created=False``); one that disagrees with it is a 409. Commits twice (see the module
    docstring): the caller's commit at the edge then has nothing left to do. Waits for room in
    the process's frame budget (``ingest_max_inflight_frames``), else 503 + ``Retry-After``.
    """
    s = ctx.settings
    with budget_for(s.ingest_max_inflight_frames).hold(len(items), wait_s=s.ingest_wait_s):
        return _ingest_frames(
            session,
            ctx,
            uav_id=uav_id,
            items=items,
            target=target,
            round_id=round_id,
            idempotency_key=idempotency_key,
        )


def _ingest_frames(
    session: Session,
    ctx: IngestContext,
    *,
    uav_id: str,
    items: Sequence[FrameInput],
    target: Target,
    round_id: int,
    idempotency_key: str | None,
) -> list[FrameOutcome]:
    uav = get_uav(session, uav_id)
    shas = validate_frames(items, ctx.settings)
    ground = _ground_detections(uav, items)  # boxes projected before anything is written

    existing = _already_sent(
        session, uav_id=uav_id, items=items, shas=shas, idempotency_key=idempotency_key
    )

    # Everything is valid: write blobs (content-addressed, harmless if the SQL write fails).
    for item, sha in zip(items, shas, strict=True):
        if item.image is not None and sha is not None and not ctx.blobs.exists(sha):
            ctx.blobs.put(item.image)

    rows: list[dict[str, Any]] = []  # the new frames' SQL rows, inserted in one statement
    for item, sha, dets in zip(items, shas, ground, strict=True):
        if item.meta.index in existing:
            continue
        meta = item.meta
        payload = meta.payload_bits
        if payload is None and item.image is not None:
            payload = 8 * len(item.image)
        x, y, z, roll, pitch, yaw = meta.pose
        rows.append(
            {
                "uav_id": uav_id,
                "index": meta.index,
                "time": meta.time,
                "x": x,
                "y": y,
                "z": z,
                "roll": roll,
                "pitch": pitch,
                "yaw": yaw,
                "payload_bits": payload,
                "image_sha256": sha,
                "caption": meta.caption,
                "caption_source": "provided" if meta.caption is not None else None,
                "status": "pending",
                "attempts": 0,
                "idempotency_key": idempotency_key if len(items) == 1 else None,
                "detections": dets or None,
            }
        )
    new_frames = _insert_frames(session, uav_id, rows)
    made = iter(new_frames)
    outcomes = [
        FrameOutcome(existing[it.meta.index], False)
        if it.meta.index in existing
        else FrameOutcome(next(made), True)
        for it in items
    ]

    to_write = _add_membership(session, [o.frame for o in outcomes], target, round_id)
    # Frames already known but left pending / failed by an earlier failure: finish them too.
    for o in outcomes:
        if not o.created and o.frame.status not in DONE and o.frame not in to_write:
            to_write.append(o.frame)
    session.commit()  # durable intent before touching Milvus
    if to_write:
        _complete(session, ctx, to_write, new_ids={f.id for f in new_frames})
    return outcomes


def _insert_frames(session: Session, uav_id: str, rows: list[dict[str, Any]]) -> list[Frame]:
    """Insert the new frames' rows in one bulk statement; returns them as ``Frame`` objects in
    the order of ``rows`` (an ORM unit-of-work flush of 1000 objects cost most of an upload's
    SQL time). A concurrent upload of the same frames is a 409: send again."""
    if not rows:
        return []
    stmt = insert(Frame).returning(Frame, sort_by_parameter_order=True)
    try:
        return list(session.scalars(stmt, rows))
    except IntegrityError as exc:
        session.rollback()
        raise Conflict(
            f"frames of {uav_id} were uploaded concurrently by another request: send again",
            details={"field": "frames"},
        ) from exc


def _ground_detections(uav: Uav, items: Sequence[FrameInput]) -> list[list[dict[str, Any]]]:
    """Each frame's detections with ground positions (boxes projected with the UAV's camera).

    They travel to the vector store with the frame's record (the memory the QA agent reads).
    Raises InvalidInput naming the frame when a box cannot be projected.
    """
    from services.qa.projection import camera_intrinsics, ground_detections

    out: list[list[dict[str, Any]]] = []
    for item in items:
        dets = [d.model_dump() for d in item.meta.detections or ()]
        needs_camera = any(d.get("box") is not None for d in dets)
        intrinsics = camera_intrinsics(uav.camera_profile) if needs_camera else None
        where = f"{item.field}.detections"
        out.append(ground_detections(dets, item.meta.pose, intrinsics, field=where))
    return out


def _add_membership(
    session: Session, frames: Sequence[Frame], target: Target, round_id: int
) -> list[Frame]:
    """Record that ``frames`` belong in ``target``; returns the ones that need a vector write."""
    ids = [f.id for f in frames]
    table: Any = Memory if target == "global" else Pilot
    have: set[int] = set()
    for start in range(0, len(ids), 900):
        chunk = ids[start : start + 900]
        stmt = select(table.frame_id).where(table.frame_id.in_(chunk))
        if target != "global":
            stmt = stmt.where(Pilot.round_id == round_id)
        have.update(session.scalars(stmt))
    need = [f for f in frames if f.id not in have]
    if need:  # one bulk statement, not a unit-of-work flush per object
        session.execute(insert(table), [{"frame_id": f.id, "round_id": round_id} for f in need])
    for f in need:
        if f.status != "pending":
            f.status = "pending"
    session.flush()
    return need


def memberships(session: Session, ids: Sequence[int]) -> tuple[dict[int, int], dict[int, int]]:
    """``(global round by frame id, latest pilot round by frame id)``."""
    global_round = dict(
        session.execute(select(Memory.frame_id, Memory.round_id).where(Memory.frame_id.in_(ids)))
        .tuples()
        .all()
    )
    pilot_round = dict(
        session.execute(
            select(Pilot.frame_id, func.max(Pilot.round_id))
            .where(Pilot.frame_id.in_(ids))
            .group_by(Pilot.frame_id)
        )
        .tuples()
        .all()
    )
    return global_round, pilot_round


def _complete(
    session: Session,
    ctx: IngestContext,
    frames: Sequence[Frame],
    *,
    new_ids: set[int] | frozenset[int] = frozenset(),
) -> RetryReport:
    """Caption, embed and upsert ``frames``; record success or the error on each; commit.

    Detections come from the SQL row too, so every later write of a frame's vector (a retry,
    a new membership, a repair) carries them. ``new_ids``: frames whose SQL row the calling
    request inserted (their vectors are inserted; a retry upserts, see ``pipeline``).
    """
    report = RetryReport(attempted=len(frames))
    ids = [f.id for f in frames]
    global_round, pilot_round = memberships(session, ids)
    errors = caption_missing(ctx.captioner, ctx.blobs, frames)
    ready = [f for f in frames if f.id not in errors]
    folded: set[int] = set()
    regrown: list[Frame] = []  # earlier keyframes whose interval this call extends
    embedder: Any = ctx.embedder
    if ready and _keyframes_on(ctx):
        try:
            policy = keyframe_policy(ctx.settings)
            ready, folded, regrown, embedder = fold_observations(
                session, policy, ctx.embedder, ready, global_round, pilot_round
            )
        except Exception as exc:  # noqa: BLE001 - the embedder failed: retried later
            msg = f"embedding: {type(exc).__name__}: {exc}"
            errors |= {f.id: msg for f in ready}
            ready = []
        if regrown:
            g, p = memberships(session, [f.id for f in regrown])
            global_round |= g
            pilot_round |= p
    if ready:

        def records_for(part: Sequence[Frame], vecs: np.ndarray) -> dict[str, list[MemoryRecord]]:
            out: dict[str, list[MemoryRecord]] = {"global": [], "candidate": []}
            for f, vec in zip(part, vecs, strict=True):
                for target, rounds in (("global", global_round), ("candidate", pilot_round)):
                    if f.id in rounds:
                        out[target].append(_record(f, rounds[f.id], vec))
            return out

        s = ctx.settings
        errors |= write_vectors(
            ctx.store,
            embedder,
            ready,
            records_for=records_for,
            chunk=s.ingest_chunk_frames,
            depth=s.ingest_pipeline_depth,
            new_ids=new_ids,
            sealer=sealer_for(ctx.store, seal_rows=s.ingest_seal_rows, idle_s=s.ingest_seal_idle_s),
        )
    outcome = [
        {
            "id": f.id,
            "attempts": (f.attempts or 0) + 1,
            "status": "failed" if f.id in errors else "folded" if f.id in folded else "stored",
            "error": errors[f.id][:2000] if f.id in errors else None,
        }
        for f in frames
    ]
    _set_outcome(session, frames, outcome)
    report.failed = sum(o["status"] == "failed" for o in outcome)
    report.stored = len(frames) - report.failed
    for f in regrown:  # its vector still has the old interval: rewrite it on retry
        if f.id in errors:
            f.status, f.error = "failed", errors[f.id][:2000]
    report.errors = sorted(set(errors.values()))[:5]
    session.commit()
    if ctx.settings.object_index_on_ingest:
        stored = [f.id for f in frames if f.status == "stored"]
        on_frames_stored(session, store=ctx.store, embedder=ctx.embedder, frame_ids=stored)
    return report


def _set_outcome(session: Session, frames: Sequence[Frame], rows: list[dict[str, Any]]) -> None:
    """Write each frame's status, error and attempts in one bulk UPDATE by primary key and
    show them on the loaded objects (the ORM's flush of 1000 dirty objects cost more)."""
    if rows:
        session.execute(update(Frame), rows)
    for f, row in zip(frames, rows, strict=True):
        for key in ("attempts", "status", "error"):
            set_committed_value(f, key, row[key])


def _record(frame: Frame, round_no: int, vec: np.ndarray) -> MemoryRecord:
    return MemoryRecord(
        id=frame.id,
        uav_id=frame.uav_id,
        round=round_no,
        frame_index=frame.index,
        time=frame.time,
        x=frame.x,
        y=frame.y,
        z=frame.z,
        roll=frame.roll,
        pitch=frame.pitch,
        yaw=frame.yaw,
        caption=frame.caption or "",
        embedding=vec,
        detections=frame.detections or (),
        time_end=frame.time_end,
    )


def _keyframes_on(ctx: IngestContext) -> bool:
    return ctx.settings.keyframe_policy if ctx.keyframes is None else ctx.keyframes


def retry_pending(
    session: Session,
    ctx: IngestContext,
    *,
    statuses: Sequence[str] = ("pending", "failed"),
    max_attempts: int = MAX_ATTEMPTS,
    limit: int | None = None,
) -> RetryReport:
    """Finish frames left ``pending`` / ``failed``; idempotent (upserts by frame id).

    Stops early when a whole chunk fails (the backend is still down) instead of burning the
    attempts of every queued frame.
    """
    total = RetryReport()
    last_id = 0
    while limit is None or total.attempted < limit:
        n = RETRY_CHUNK if limit is None else min(RETRY_CHUNK, limit - total.attempted)
        frames = list(
            session.scalars(
                select(Frame)
                .where(
                    Frame.status.in_(list(statuses)),
                    Frame.attempts < max_attempts,
                    Frame.id > last_id,
                )
                .order_by(Frame.id)
                .limit(n)
            )
        )
        if not frames:
            break
        last_id = frames[-1].id
        rep = _complete(session, ctx, frames)
        total.attempted += rep.attempted
        total.stored += rep.stored
        total.failed += rep.failed
        total.errors = sorted(set(total.errors) | set(rep.errors))[:5]
        if rep.stored == 0:
            break
    return total


def count_unfinished(session: Session) -> int:
    return int(
        session.scalar(
            select(func.count()).select_from(Frame).where(Frame.status.in_(["pending", "failed"]))
        )
        or 0
    )


# --- reads -----------------------------------------------------------------------------------
def get_frame(session: Session, frame_id: int) -> Frame:
    frame = session.get(Frame, frame_id)
    if frame is None:
        raise NotFound(f"unknown frame id {frame_id}", details={"field": "frame_id"})
    return frame


def list_frames(
    session: Session,
    *,
    uav_id: str,
    status: str | None = None,
    offset: int = 0,
    limit: int = 100,
) -> list[Frame]:
    get_uav(session, uav_id)
    stmt = select(Frame).where(Frame.uav_id == uav_id)
    if status is not None:
        stmt = stmt.where(Frame.status == status)
    return list(session.scalars(stmt.order_by(Frame.index).offset(offset).limit(limit)))


def frame_views(session: Session, frames: Sequence[Frame]) -> list[dict[str, Any]]:
    """Frames as ``FrameRead`` dicts, with their memory round and pilot rounds."""
    ids = [f.id for f in frames]
    memory_round: dict[int, int] = {}
    pilots: dict[int, list[int]] = {}
    if ids:
        memory_round = dict(
            session.execute(
                select(Memory.frame_id, Memory.round_id).where(Memory.frame_id.in_(ids))
            )
            .tuples()
            .all()
        )
        for fid, rid in session.execute(
            select(Pilot.frame_id, Pilot.round_id)
            .where(Pilot.frame_id.in_(ids))
            .order_by(Pilot.round_id)
        ).tuples():
            pilots.setdefault(fid, []).append(rid)
    return [
        {
            "id": f.id,
            "uav_id": f.uav_id,
            "index": f.index,
            "time": f.time,
            "pose": f.pose,
            "payload_bits": f.payload_bits,
            "image_sha256": f.image_sha256,
            "caption": f.caption,
            "caption_source": f.caption_source,
            "status": f.status,
            "error": f.error,
            "attempts": f.attempts,
            "memory_round": memory_round.get(f.id),
            "pilot_rounds": pilots.get(f.id, []),
            "created_at": f.created_at,
        }
        for f in frames
    ]


def search_memories(
    store: Any,
    embedder: Any,
    *,
    q: str | None = None,
    uav_id: str | None = None,
    t0: float | None = None,
    t1: float | None = None,
    max_round: int | None = None,
    k: int = 5,
    collection: Target = "global",
) -> list[MemoryHit]:
    """Text search when ``q`` is given, else the frames of the time window, else a listing."""
    window = None
    if t0 is not None or t1 is not None:
        window = (-1e300 if t0 is None else t0, 1e300 if t1 is None else t1)
    filters = MemoryFilter(
        uav_ids=[uav_id] if uav_id else None, time_window=window, max_round=max_round
    )
    if q is not None:
        if not q.strip():
            raise InvalidInput("q must not be blank", details={"field": "q"})
        vec = embedder.encode_one(q)
        return store.search_text(collection, vec, k=k, filters=filters)
    if window is not None:
        return store.search_time(collection, window[0], window[1], k=k, filters=filters)
    records = store.query(collection, filters, limit=k)
    return [
        MemoryHit(
            **{n: getattr(r, n) for n in ("id", "uav_id", "round", "frame_index", "time")},
            **{n: getattr(r, n) for n in ("x", "y", "z", "roll", "pitch", "yaw", "caption")},
            score=0.0,
            source="time",
        )
        for r in records
    ]
