"""Read-only views of the SQL tables for the dashboard page (``api/dashboard.py``).

Each section reads one domain's tables and degrades to an empty section when that domain is not
installed or its migration has not run: the page must load on a half-built stack. Every section
runs in its own savepoint-free try block with a rollback, because on PostgreSQL one failed
statement poisons the rest of the transaction.
"""

from __future__ import annotations

import importlib
import logging
from datetime import datetime
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

log = logging.getLogger("laqa.dashboard")

MAX_ROUTE_POINTS = 300
THUMBNAIL_URL = "/dashboard/api/frames/{frame_id}/thumbnail"


def _model(module: str, name: str) -> Any | None:
    """An ORM class, or None when its domain is not in this checkout."""
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        return None


def _iso(value: datetime | None) -> str | None:
    return value.isoformat() if value is not None else None


def _section(session: Session, name: str, default: Any, read: Any) -> Any:
    try:
        return read()
    except SQLAlchemyError as exc:
        session.rollback()
        log.info("dashboard section %s unavailable: %s", name, type(exc).__name__)
        return default


def overview(session: Session) -> dict[str, Any]:
    """Row counts: how much the stack holds (UAVs, frames by status, memories, asks, jobs)."""
    out: dict[str, Any] = {}
    for key, module, name in (
        ("uavs", "services.db.models", "Uav"),
        ("memories", "services.db.models", "Memory"),
        ("rounds", "services.db.models", "Round"),
        ("asks", "services.qa.models", "Ask"),
        ("exams", "services.gae.models", "Exam"),
    ):
        model = _model(module, name)
        if model is not None:
            out[key] = _section(
                session,
                key,
                None,
                lambda m=model: session.scalar(select(func.count()).select_from(m)),
            )
    frame = _model("services.db.models", "Frame")
    if frame is not None:
        out["frames"] = _section(
            session,
            "frames",
            {},
            lambda: {
                s: n
                for s, n in session.execute(
                    select(frame.status, func.count()).group_by(frame.status)
                ).all()
            },
        )
    job = _model("services.jobs.models", "Job")
    if job is not None:
        out["jobs"] = _section(
            session,
            "jobs",
            {},
            lambda: {
                s: n
                for s, n in session.execute(
                    select(job.state, func.count()).group_by(job.state)
                ).all()
            },
        )
    return out


def list_rounds(session: Session, *, limit: int = 20) -> list[dict[str, Any]]:
    model = _model("services.db.models", "Round")
    if model is None:
        return []

    def read() -> list[dict[str, Any]]:
        rows = session.scalars(select(model).order_by(model.id.desc()).limit(limit)).all()
        return [
            {
                "id": r.id,
                "state": r.state,
                "created_at": _iso(r.created_at),
                "updated_at": _iso(r.updated_at),
                "error": r.error,
            }
            for r in rows
        ]

    return _section(session, "rounds", [], read)


def _subsample(points: list[list[float]], cap: int = MAX_ROUTE_POINTS) -> list[list[float]]:
    if len(points) <= cap:
        return points
    step = (len(points) - 1) / (cap - 1)
    return [points[round(i * step)] for i in range(cap)]


def _routes(session: Session, uav_ids: list[str]) -> dict[str, list[list[float]]]:
    """Each UAV's flown track ``[[x, y, t], ...]`` from its frames, in time order."""
    frame = _model("services.db.models", "Frame")
    if frame is None or not uav_ids:
        return {}

    def read() -> dict[str, list[list[float]]]:
        out: dict[str, list[list[float]]] = {u: [] for u in uav_ids}
        rows = session.execute(
            select(frame.uav_id, frame.x, frame.y, frame.time)
            .where(frame.uav_id.in_(uav_ids))
            .order_by(frame.uav_id, frame.time)
        ).all()
        for uav_id, x, y, t in rows:
            out[uav_id].append([float(x), float(y), float(t)])
        return {u: _subsample(p) for u, p in out.items()}

    return _section(session, "routes", {}, read)


def round_view(session: Session, round_id: int | None = None) -> dict[str, Any] | None:
    """One round (the latest when ``round_id`` is None) with its UAVs, decision and tracks.

    UAV rows come from the orchestrator's ``round_uavs`` (selection, power, QoM, upload
    progress); without them, every registered UAV is listed as a non-selected candidate.
    """
    rnd = _model("services.db.models", "Round")
    if rnd is None:
        return None

    def read_round() -> Any:
        if round_id is None:
            return session.scalars(select(rnd).order_by(rnd.id.desc()).limit(1)).first()
        return session.get(rnd, round_id)

    row = _section(session, "round", None, read_round)
    if row is None:
        return None
    view: dict[str, Any] = {
        "id": row.id,
        "state": row.state,
        "created_at": _iso(row.created_at),
        "updated_at": _iso(row.updated_at),
        "error": row.error,
        "params": row.params or {},
        "detail": None,
        "uavs": [],
        "events": [],
    }
    detail = _model("services.orchestrator.models", "RoundDetail")
    if detail is not None:
        d = _section(session, "round_detail", None, lambda: session.get(detail, row.id))
        if d is not None:
            view["detail"] = {
                "exam_id": d.exam_id,
                "exam_job_id": d.exam_job_id,
                "decision": d.decision,
                "upload_deadline_s": d.upload_deadline_s,
                "closed_at": _iso(d.closed_at),
            }
    ruav = _model("services.orchestrator.models", "RoundUav")
    uavs: list[dict[str, Any]] = []
    if ruav is not None:

        def read_uavs() -> list[dict[str, Any]]:
            rows = session.scalars(
                select(ruav).where(ruav.round_id == row.id).order_by(ruav.position, ruav.uav_id)
            ).all()
            return [
                {
                    "uav_id": u.uav_id,
                    "selected": bool(u.selected),
                    "power_w": u.power_w,
                    "qom": u.qom,
                    "score": u.score,
                    "eta": u.eta,
                    "rate_bps": u.rate_bps,
                    "payload_bits": u.payload_bits,
                    "upload_status": u.upload_status,
                    "frames_total": u.frames_total,
                    "frames_uploaded": u.frames_uploaded,
                    "frames_stored": u.frames_stored,
                    "pilots_sent": u.pilots_sent,
                }
                for u in rows
            ]

        uavs = _section(session, "round_uavs", [], read_uavs)
    if not uavs:
        uav = _model("services.db.models", "Uav")
        if uav is not None:
            ids = _section(
                session, "uavs", [], lambda: list(session.scalars(select(uav.id).order_by(uav.id)))
            )
            uavs = [{"uav_id": u, "selected": False, "power_w": None, "qom": None} for u in ids]
    routes = _routes(session, [u["uav_id"] for u in uavs])
    for u in uavs:
        u["route"] = routes.get(u["uav_id"], [])
    view["uavs"] = uavs
    event = _model("services.orchestrator.models", "RoundEvent")
    if event is not None:
        view["events"] = _section(
            session,
            "round_events",
            [],
            lambda: [
                {"seq": e.seq, "from": e.from_state, "to": e.to_state, "at": _iso(e.at)}
                for e in session.scalars(
                    select(event).where(event.round_id == row.id).order_by(event.seq)
                )
            ],
        )
    return view


def recent_asks(session: Session, *, limit: int = 10) -> list[dict[str, Any]]:
    """The latest answered questions with their evidence (and thumbnails where frames have
    images; evidence ``memory_id`` is the SQL frame id, see docs/architecture.md)."""
    ask = _model("services.qa.models", "Ask")
    if ask is None:
        return []

    def read() -> list[dict[str, Any]]:
        rows = session.scalars(select(ask).order_by(ask.created_at.desc()).limit(limit)).all()
        out = []
        for a in rows:
            resp = a.response or {}
            evidence = [dict(e) for e in resp.get("evidence") or [] if isinstance(e, dict)]
            out.append(
                {
                    "id": a.id,
                    "question": a.question,
                    "answer": resp.get("answer", ""),
                    "type": resp.get("type", a.answer_type),
                    "yes_no": resp.get("yes_no"),
                    "position": resp.get("position"),
                    "uav_ids": resp.get("uav_ids") or [],
                    "backend": a.backend,
                    "latency_ms": a.latency_ms,
                    "created_at": _iso(a.created_at),
                    "evidence": evidence,
                }
            )
        return out

    asks = _section(session, "asks", [], read)
    ids = {int(e["memory_id"]) for a in asks for e in a["evidence"] if _is_int(e.get("memory_id"))}
    images = _frame_images(session, ids)
    for a in asks:
        for e in a["evidence"]:
            fid = int(e["memory_id"]) if _is_int(e.get("memory_id")) else None
            e["thumbnail_url"] = (
                THUMBNAIL_URL.format(frame_id=fid) if fid is not None and fid in images else None
            )
    return asks


def _is_int(value: Any) -> bool:
    try:
        int(value)
    except (TypeError, ValueError):
        return False
    return not isinstance(value, bool)


def _frame_images(session: Session, frame_ids: set[int]) -> set[int]:
    frame = _model("services.db.models", "Frame")
    if frame is None or not frame_ids:
        return set()
    return _section(
        session,
        "frame_images",
        set(),
        lambda: set(
            session.scalars(
                select(frame.id).where(frame.id.in_(frame_ids), frame.image_sha256.is_not(None))
            )
        ),
    )


def frame_image_sha256(session: Session, frame_id: int) -> str | None:
    frame = _model("services.db.models", "Frame")
    if frame is None:
        return None
    return _section(
        session,
        "frame_image",
        None,
        lambda: session.scalar(select(frame.image_sha256).where(frame.id == frame_id)),
    )


def recent_jobs(session: Session, *, limit: int = 20) -> list[dict[str, Any]]:
    """The latest jobs with their progress (``done / total``), newest first."""
    job = _model("services.jobs.models", "Job")
    if job is None:
        return []

    def read() -> list[dict[str, Any]]:
        rows = session.scalars(select(job).order_by(job.updated_at.desc()).limit(limit)).all()
        return [
            {
                "id": j.id,
                "kind": j.kind,
                "state": j.state,
                "progress": {"done": j.progress_done, "total": j.progress_total},
                "attempts": j.attempts,
                "error": j.error,
                "created_at": _iso(j.created_at),
                "updated_at": _iso(j.updated_at),
                "finished_at": _iso(j.finished_at),
            }
            for j in rows
        ]

    return _section(session, "jobs", [], read)


def make_thumbnail(data: bytes, *, max_px: int = 192) -> tuple[bytes, str]:
    """A JPEG (or PNG when the image has transparency) no larger than ``max_px`` per side.

    Returns ``(bytes, media_type)``. Raises ``ValueError`` when ``data`` is not an image.
    """
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        img = Image.open(io.BytesIO(data))
        img.thumbnail((max_px, max_px))
    except (UnidentifiedImageError, OSError) as exc:
        raise ValueError(f"not a readable image: {exc}") from exc
    buf = io.BytesIO()
    if img.mode in ("RGBA", "LA", "P"):
        img.save(buf, format="PNG")
        return buf.getvalue(), "image/png"
    img.convert("RGB").save(buf, format="JPEG", quality=80)
    return buf.getvalue(), "image/jpeg"
