"""Ingestion service: register UAVs, upload frames and pilots, read frames, search the memory.

Thin: each route validates its input, builds an ``IngestContext`` from the shared dependencies
and calls one function of ``services.ingestion.service``.
"""

from __future__ import annotations

import json
from typing import Annotated, Literal

from fastapi import APIRouter, File, Form, Header, Path, Query, Response, UploadFile
from pydantic import ValidationError
from sqlalchemy import text

from api.app_factory import create_app
from api.deps import (
    BlobStoreDep,
    CaptionerDep,
    EmbedderDep,
    MemoryStoreDep,
    SessionDep,
    SettingsDep,
    memory_store_for,
)
from api.errors import error_responses
from api.limits import body_limit
from api.security import OwnUavPath, PrincipalDep, require_roles
from services.auth.roles import check_uav_scope
from services.errors import AppError, BackendUnavailable, InvalidInput, PayloadTooLarge
from services.ingestion import service
from services.ingestion.images import decode_base64_image
from services.ingestion.schemas import (
    FRAME_UPLOAD_OPENAPI_EXTRA,
    BatchFrame,
    FrameBatchCreate,
    FrameBatchResult,
    FrameRead,
    FrameResult,
    FrameUploadMeta,
    MemoryHitRead,
    MemorySearchResult,
    PilotBatchCreate,
    RetryResult,
    UavCreate,
    UavRead,
)
from services.observability import metrics as obs_metrics
from services.observability.schemas import IngestionReadiness
from services.types import Int32, RowId, Seconds, Text, UavId

router = APIRouter(tags=["ingestion"])

# Who may call what (docs/security.md): a uav key uploads only as its own UAV.
UPLOADERS = [require_roles("uav", "fleet"), OwnUavPath]
READERS = [require_roles("robot", "fleet")]

UavIdPath = Annotated[UavId, Path(description="The UAV's id.")]
FrameIdPath = Annotated[RowId, Path(description="The frame's id.")]
MAX_METADATA_CHARS = 1_000_000  # a frame's JSON: caption, pose and up to 100 detections

IdempotencyKey = Annotated[
    str | None,
    Header(alias="Idempotency-Key", max_length=200, description="Replays return the same frame."),
]


def _context(store, embedder, blobs, settings, captioner) -> service.IngestContext:  # noqa: ANN001
    return service.IngestContext(
        store=store, embedder=embedder, blobs=blobs, settings=settings, captioner=captioner
    )


def _batch_items(frames: list[BatchFrame], max_bytes: int) -> list[service.FrameInput]:
    items = []
    for i, f in enumerate(frames):
        image = None
        if f.image_base64 is not None:
            image = decode_base64_image(f.image_base64, max_bytes=max_bytes, field=f"frames[{i}]")
        items.append(service.FrameInput(meta=f, image=image, field=f"frames[{i}]"))
    return items


def _results(outcomes: list[service.FrameOutcome]) -> FrameBatchResult:
    obs_metrics.record_ingested(outcomes)  # every batch route answers through here
    return FrameBatchResult(
        frames=[
            FrameResult(
                id=o.frame.id,
                index=o.frame.index,
                status=o.frame.status,
                created=o.created,
                error=o.frame.error,
            )
            for o in outcomes
        ]
    )


@router.post(
    "/uavs",
    response_model=UavRead,
    status_code=201,
    summary="Register a UAV (idempotent: 200 when it already exists)",
    responses={200: {"model": UavRead, "description": "Already registered"}} | error_responses(422),
    dependencies=UPLOADERS,
)
def register_uav(
    body: UavCreate, session: SessionDep, response: Response, principal: PrincipalDep
) -> UavRead:
    check_uav_scope(principal, body.id)
    uav, created = service.upsert_uav(session, data=body)
    if not created:
        response.status_code = 200
    return UavRead.model_validate(uav)


@router.get(
    "/uavs", response_model=list[UavRead], summary="List registered UAVs", dependencies=READERS
)
def list_uavs(session: SessionDep) -> list[UavRead]:
    return [UavRead.model_validate(u) for u in service.list_uavs(session)]


@router.get(
    "/uavs/{uav_id}", response_model=UavRead, responses=error_responses(404), dependencies=READERS
)
def get_uav(uav_id: UavIdPath, session: SessionDep) -> UavRead:
    return UavRead.model_validate(service.get_uav(session, uav_id))


@router.post(
    "/uavs/{uav_id}/frames",
    response_model=FrameRead,
    status_code=201,
    summary="Upload one frame (multipart: JSON `metadata` + optional `image`) to the global memory",
    responses={200: {"model": FrameRead, "description": "Already stored (idempotent replay)"}}
    | error_responses(404, 409, 413, 415, 422, 503),
    openapi_extra=body_limit("frame", FRAME_UPLOAD_OPENAPI_EXTRA),
    dependencies=UPLOADERS,
)
async def upload_frame(
    uav_id: UavIdPath,
    session: SessionDep,
    settings: SettingsDep,
    store: MemoryStoreDep,
    embedder: EmbedderDep,
    blobs: BlobStoreDep,
    captioner: CaptionerDep,
    response: Response,
    metadata: Annotated[
        Text,
        Form(
            max_length=MAX_METADATA_CHARS,
            description='JSON: {"index", "time", "pose": [6], "caption"?, ...}',
        ),
    ],
    image: Annotated[UploadFile | None, File(description="PNG, JPEG or WebP")] = None,
    idempotency_key: IdempotencyKey = None,
) -> FrameRead:
    try:
        meta = FrameUploadMeta.model_validate(json.loads(metadata))
    except json.JSONDecodeError as exc:
        raise InvalidInput(
            f"metadata is not valid JSON: {exc}", details={"field": "metadata"}
        ) from exc
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        raise InvalidInput(
            f"metadata.{where}: {err['msg']}", details={"field": f"metadata.{where}"}
        ) from exc
    data = None
    if image is not None:
        data = await image.read(settings.max_image_bytes + 1)
        if len(data) > settings.max_image_bytes:
            raise PayloadTooLarge(
                f"image is over the limit of {settings.max_image_bytes} bytes",
                details={"field": "image", "max_bytes": settings.max_image_bytes},
            )
    item = service.FrameInput(
        meta=meta,
        image=data,
        field="metadata",
    )
    ctx = _context(store, embedder, blobs, settings, captioner)
    from starlette.concurrency import run_in_threadpool

    outcomes = await run_in_threadpool(
        service.ingest_frames,
        session,
        ctx,
        uav_id=uav_id,
        items=[item],
        target="global",
        round_id=meta.round_id,
        idempotency_key=idempotency_key,
    )
    obs_metrics.record_ingested(outcomes)
    if not outcomes[0].created:
        response.status_code = 200
    return FrameRead(**service.frame_views(session, [outcomes[0].frame])[0])


# A batch whose every frame was already stored answers 200 with the existing frames.
_REPLAYED_BATCH: dict[int | str, dict] = {
    200: {"model": FrameBatchResult, "description": "Every frame already stored (replay)"}
}


@router.post(
    "/uavs/{uav_id}/frames/batch",
    response_model=FrameBatchResult,
    status_code=201,
    summary="Upload many frames (JSON, images as base64) to the global memory",
    responses=_REPLAYED_BATCH | error_responses(404, 409, 413, 415, 422, 503),
    openapi_extra=body_limit("upload"),
    dependencies=UPLOADERS,
)
def upload_frames_batch(
    uav_id: UavIdPath,
    body: FrameBatchCreate,
    session: SessionDep,
    settings: SettingsDep,
    store: MemoryStoreDep,
    embedder: EmbedderDep,
    blobs: BlobStoreDep,
    captioner: CaptionerDep,
    response: Response,
) -> FrameBatchResult:
    ctx = _context(store, embedder, blobs, settings, captioner)
    items = _batch_items(body.frames, settings.max_image_bytes)
    outcomes = service.ingest_frames(
        session, ctx, uav_id=uav_id, items=items, target="global", round_id=body.round_id
    )
    if all(o.frame.status in ("stored", "folded") for o in outcomes):
        # Milvus answers again: finish what earlier failures left behind.
        service.retry_pending(session, ctx, statuses=("failed",), limit=settings.max_batch_frames)
    if not any(o.created for o in outcomes):
        response.status_code = 200
    return _results(outcomes)


@router.post(
    "/uavs/{uav_id}/pilots",
    response_model=FrameBatchResult,
    status_code=201,
    summary="Upload a round's pilot frames (candidate memory, not the global memory)",
    responses=_REPLAYED_BATCH | error_responses(404, 409, 413, 415, 422, 503),
    openapi_extra=body_limit("upload"),
    dependencies=UPLOADERS,
)
def upload_pilots(
    uav_id: UavIdPath,
    body: PilotBatchCreate,
    session: SessionDep,
    settings: SettingsDep,
    store: MemoryStoreDep,
    embedder: EmbedderDep,
    blobs: BlobStoreDep,
    captioner: CaptionerDep,
    response: Response,
) -> FrameBatchResult:
    ctx = _context(store, embedder, blobs, settings, captioner)
    items = _batch_items(body.frames, settings.max_image_bytes)
    outcomes = service.ingest_frames(
        session, ctx, uav_id=uav_id, items=items, target="candidate", round_id=body.round_id
    )
    if not any(o.created for o in outcomes):
        response.status_code = 200
    return _results(outcomes)


@router.post(
    "/frames/retry-pending",
    response_model=RetryResult,
    summary="Finish frames left pending or failed (Milvus or captioner was down)",
    responses=error_responses(503),
    dependencies=[require_roles("fleet")],
)
def retry_pending_frames(
    session: SessionDep,
    settings: SettingsDep,
    store: MemoryStoreDep,
    embedder: EmbedderDep,
    blobs: BlobStoreDep,
    captioner: CaptionerDep,
    max_attempts: Annotated[int, Query(ge=1, le=1000)] = service.MAX_ATTEMPTS,
) -> RetryResult:
    ctx = _context(store, embedder, blobs, settings, captioner)
    rep = service.retry_pending(session, ctx, max_attempts=max_attempts)
    return RetryResult(attempted=rep.attempted, stored=rep.stored, failed=rep.failed)


@router.get(
    "/frames/{frame_id}",
    response_model=FrameRead,
    responses=error_responses(404),
    dependencies=READERS,
)
def get_frame(frame_id: FrameIdPath, session: SessionDep) -> FrameRead:
    frame = service.get_frame(session, frame_id)
    return FrameRead(**service.frame_views(session, [frame])[0])


_BINARY = {"schema": {"type": "string", "format": "binary"}}
_IMAGE_TYPES = ("image/png", "image/jpeg", "image/webp")


@router.get(
    "/frames/{frame_id}/image",
    response_class=Response,
    # binary content on every type, and application/octet-stream (what generators map to a
    # file); the image type is the stored format, octet-stream when only that is accepted
    responses={
        200: {
            "description": "The image bytes",
            "content": {t: _BINARY for t in (*_IMAGE_TYPES, "application/octet-stream")},
        }
    }
    | error_responses(404),
    summary="The frame's image bytes",
    dependencies=READERS,
)
def get_frame_image(
    frame_id: FrameIdPath,
    session: SessionDep,
    blobs: BlobStoreDep,
    accept: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> Response:
    from services.ingestion.images import IMAGE_FORMATS, sniff_format

    frame = service.get_frame(session, frame_id)
    if frame.image_sha256 is None:
        raise service.NotFound(f"frame {frame_id} has no image", details={"field": "frame_id"})
    data = blobs.get(frame.image_sha256)
    media_type = IMAGE_FORMATS.get(sniff_format(data) or "", "image/png")
    if _only_octet_stream(accept):
        media_type = "application/octet-stream"
    return Response(data, media_type=media_type)


def _only_octet_stream(accept: str | None) -> bool:
    """The client accepts ``application/octet-stream`` and no image type (nor ``*/*``)."""
    types = {part.split(";", 1)[0].strip().lower() for part in (accept or "").split(",")}
    return "application/octet-stream" in types and not types & {*_IMAGE_TYPES, "image/*", "*/*"}


@router.get(
    "/uavs/{uav_id}/frames",
    response_model=list[FrameRead],
    responses=error_responses(404),
    dependencies=READERS,
)
def list_uav_frames(
    uav_id: UavIdPath,
    session: SessionDep,
    status: Literal["pending", "stored", "failed", "folded"] | None = None,
    offset: Annotated[Int32, Query()] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[FrameRead]:
    frames = service.list_frames(session, uav_id=uav_id, status=status, offset=offset, limit=limit)
    return [FrameRead(**v) for v in service.frame_views(session, frames)]


@router.get(
    "/memories",
    response_model=MemorySearchResult,
    summary="Search the memory: text (q), time window (t0, t1), UAV, memory version",
    responses=error_responses(422, 503),
    dependencies=READERS,
)
def search_memories(
    store: MemoryStoreDep,
    embedder: EmbedderDep,
    q: Annotated[Text | None, Query(max_length=1000)] = None,
    uav_id: UavId | None = None,
    t0: Seconds | None = None,
    t1: Seconds | None = None,
    max_round: Int32 | None = None,
    k: Annotated[int, Query(ge=1, le=1000)] = 5,
    collection: Literal["global", "candidate"] = "global",
) -> MemorySearchResult:
    if t0 is not None and t1 is not None and t1 < t0:
        raise InvalidInput("t1 must be >= t0", details={"field": "t1"})
    hits = service.search_memories(
        store,
        embedder,
        q=q,
        uav_id=uav_id,
        t0=t0,
        t1=t1,
        max_round=max_round,
        k=k,
        collection=collection,
    )
    return MemorySearchResult(
        hits=[
            MemoryHitRead(
                id=h.id,
                score=h.score,
                uav_id=h.uav_id,
                round=h.round,
                frame_index=h.frame_index,
                time=h.time,
                pose=h.pose,
                caption=h.caption,
            )
            for h in hits
        ]
    )


@router.get(
    "/readyz",
    summary="Readiness: the database and Milvus answer",
    response_model=IngestionReadiness,
    responses=error_responses(503),
)
def readyz(session: SessionDep, settings: SettingsDep, embedder: EmbedderDep) -> IngestionReadiness:
    checks: dict[str, str] = {}
    try:
        session.execute(text("SELECT 1"))
        checks["database"] = "ok"
    except Exception as exc:  # noqa: BLE001 - reported, not raised
        checks["database"] = f"error: {exc}"
    try:
        store = memory_store_for(settings, embedder.dim)
        store.client.list_collections(timeout=5)
        checks["milvus"] = "ok"
    except (AppError, Exception) as exc:  # noqa: BLE001
        checks["milvus"] = f"error: {getattr(exc, 'message', exc)}"
    if any(v != "ok" for v in checks.values()):
        raise BackendUnavailable(
            "not ready: " + "; ".join(f"{k} {v}" for k, v in checks.items()), details=checks
        )
    return IngestionReadiness(checks=checks)


app = create_app(
    "LAQA ingestion",
    [router],
    description="UAV frames and pilots → captions → embeddings → the Milvus memory.",
)
