"""QA service functions: answer a question, read past answers, manage coordinate frames.

Plain functions over a SQLAlchemy session (flush only; the caller commits) and a memory store,
so the API, the CLI and benchmarks share one path. The agent itself lives in
:mod:`services.qa.agent`; this module adds validation, memory views, frames and persistence.
"""

from __future__ import annotations

import uuid
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from services.config import Settings
from services.errors import AppError, BackendUnavailable, InvalidInput, NotFound
from services.memory.retriever import MemoryRetriever
from services.memory.schemas import MemoryFilter
from services.qa import encoder
from services.qa import frames as frames_mod
from services.qa.agent import AgentResult, answer_question
from services.qa.instances import EVIDENCE_K, FrameInstances, IndexObjects, index_available
from services.qa.lexicon import default_lexicon
from services.qa.models import Ask, CoordinateFrame
from services.qa.schemas import (
    AskRead,
    AskRequest,
    CoordinateFrameCreate,
    CoordinateFrameRead,
    DetectionRead,
    EvidenceRead,
    ObjectRead,
)


class _EmptyTolerantRetriever:
    """A request's retriever: a missing collection reads as an empty memory, and no read twice.

    A fresh stack whose memory was never written has no collections yet; a question to it
    deserves ``unknown``, not a 500. Within one request the same read (same tool, query and
    arguments; the filters are the request's) is answered from the first call's hits: the
    family readers ask a source for the same target more than once (to learn the mission end,
    then in the window; an anchor, then the subject), and on Milvus Lite each text search is a
    pass over every row. A read is reused only when its arguments are identical, never by
    truncating a wider one: tied scores (repeated captions) make a top-5 differ from the first
    five of a top-200.
    """

    def __init__(self, inner: MemoryRetriever) -> None:
        self.inner = inner
        self._seen: dict[tuple[Any, ...], list[Any]] = {}
        self.reused = 0  # reads answered from this request's earlier identical read

    def _safe(self, fn: Any, *args: Any, **kwargs: Any) -> list[Any]:
        try:
            return fn(*args, **kwargs)
        except BackendUnavailable:
            raise
        except AppError as exc:
            low = exc.message.lower()
            if "not found" in low or "not exist" in low or "can't find" in low:
                return []
            raise

    def _once(self, key: tuple[Any, ...], fn: Any, *args: Any, **kwargs: Any) -> list[Any]:
        if key in self._seen:
            self.reused += 1
        else:
            self._seen[key] = self._safe(fn, *args, **kwargs)
        return list(self._seen[key])

    def embed_many(self, queries: list[str]) -> None:
        self.inner.embed_many(queries)

    def search_text(self, query: str, *, k: int) -> list[Any]:
        return self._once(("text", query, k), self.inner.search_text, query, k=k)

    def search_text_many(self, queries: list[str], *, k: int) -> list[list[Any]]:
        key = ("text_many", tuple(queries), k)
        out = self._once(key, self.inner.search_text_many, queries, k=k)
        return [list(r) for r in out] or [[] for _ in queries]

    def search_time_windows(
        self,
        windows: list[tuple[str, float, float]],
        *,
        limit: int,
        near: list[tuple[float, float, float]] | None = None,
    ) -> list:
        key = ("time_windows", repr(windows), limit, repr(near))
        return self._once(key, self.inner.search_time_windows, windows, limit=limit, near=near)

    def search_position(self, xyz: Any, *, k: int, radius_m: float | None = None) -> list[Any]:
        key = ("position", repr(list(xyz)), k, radius_m)
        return self._once(key, self.inner.search_position, xyz, k=k, radius_m=radius_m)

    def search_time(
        self, t0: float, t1: float, *, k: int, filters: MemoryFilter | None = None
    ) -> list[Any]:
        key = ("time", t0, t1, k, repr(filters))
        return self._once(key, self.inner.search_time, t0, t1, k=k, filters=filters)


def memory_filter(request: AskRequest) -> MemoryFilter | None:
    """The memory view a request may read (UAVs, time window, memory version)."""
    window = tuple(request.time_window) if request.time_window is not None else None
    f = MemoryFilter(uav_ids=request.uav_ids, time_window=window, max_round=request.memory_version)
    return None if f.is_empty() else f


def object_source(
    session: Session, *, store: Any, embedder: Any, request: AskRequest, retriever: Any
) -> Any:
    """The object index when this build has one and it holds instances, else frame fusion.

    The index covers what ingestion stored; a memory written straight to Milvus (benchmarks,
    the GAE's own memory) has no instances there, so its instances are fused from frames.
    """
    frames = FrameInstances(retriever, default_lexicon())
    if not index_available():
        return frames
    window = tuple(request.time_window) if request.time_window else None
    evidence = FrameInstances(retriever, default_lexicon(), wide_k=EVIDENCE_K)
    index = IndexObjects(
        session, store=store, embedder=embedder, lexicon=default_lexicon(),
        max_round=request.memory_version, uav_ids=request.uav_ids,
        time_window=window, frames=evidence,
    )  # fmt: skip
    try:
        from services.objects.service import has_instances

        if not has_instances(session):
            return frames
    except (AppError, SQLAlchemyError):
        session.rollback()
        return frames
    return index


def get_transform(session: Session, name: str | None) -> tuple[str, frames_mod.RigidTransform]:
    """The transform to a named frame; unknown names are a 422 naming the field."""
    if name is None or name in frames_mod.IDENTITY_NAMES:
        return (name or frames_mod.MEMORY_FRAME), frames_mod.IDENTITY
    row = session.get(CoordinateFrame, name)
    if row is None:
        raise InvalidInput(
            f"coordinate_frame: unknown coordinate frame {name!r} (register it with "
            "POST /coordinate-frames)",
            details={"field": "coordinate_frame", "value": name},
        )
    return name, frames_mod.RigidTransform(
        np.asarray(row.rotation, dtype=float), np.asarray(row.translation, dtype=float)
    )


def _load_llm(settings: Settings, backend: str) -> Any:
    try:
        from services.llm import get_llm
    except ImportError as exc:
        raise BackendUnavailable(
            f"the {backend!r} backend is not installed in this build",
            details={"backend": backend},
        ) from exc
    return get_llm(settings.model_copy(update={"llm_backend": backend}))


def ask(
    session: Session,
    *,
    store: Any,
    embedder: Any,
    settings: Settings,
    request: AskRequest,
    llm: Any = None,
) -> AskRead:
    """Answer ``request`` from the global memory, store the answer and its trace, return it.

    Raises InvalidInput (422) for an over-long question or an unknown coordinate frame,
    BackendUnavailable (503) when Milvus or the model cannot be reached.
    """
    if len(request.question) > settings.max_question_chars:
        raise InvalidInput(
            f"question: longer than {settings.max_question_chars} characters "
            f"({len(request.question)})",
            details={"field": "question", "max_chars": settings.max_question_chars},
        )
    frame_name, transform = get_transform(session, request.coordinate_frame)
    backend = request.backend or settings.llm_backend
    if backend != "extractive" and llm is None:
        llm = _load_llm(settings, backend)
    embedder = encoder.cached(embedder)  # the rounds' queries recur: one forward pass each
    retriever = _EmptyTolerantRetriever(
        MemoryRetriever(store, embedder, collection="global", base_filter=memory_filter(request))
    )
    objects = object_source(session, store=store, embedder=embedder, request=request,
                            retriever=retriever)  # fmt: skip
    result = answer_question(
        retriever,
        request.question,
        backend=backend,  # type: ignore[arg-type]
        llm=llm,
        top_k=request.top_k or settings.qa_top_k,
        max_rounds=request.max_rounds or settings.qa_max_rounds,
        timeout_s=settings.qa_timeout_s,
        max_attempts=2,  # our own checks; the backend retries its schema itself
        llm_max_tokens=settings.qa_llm_max_tokens,
        objects=objects,
        unknown_below=request.min_confidence,
    )
    read = to_read(result, str(uuid.uuid4()), request.question, frame_name, transform)
    session.add(
        Ask(
            id=read.id,
            question=request.question,
            answer_type=read.type,
            backend=read.backend,
            request=request.model_dump(mode="json"),
            response=read.model_dump(mode="json"),
            trace=read.trace,
            latency_ms=read.latency_ms,
        )
    )
    session.flush()
    return read


def to_read(
    result: AgentResult,
    ask_id: str,
    question: str,
    frame_name: str = frames_mod.MEMORY_FRAME,
    transform: frames_mod.RigidTransform = frames_mod.IDENTITY,
) -> AskRead:
    """The response for an agent result, positions and poses expressed in ``frame_name``."""
    position = result.position
    if position is not None:
        position = frames_mod.transform_position(transform, position)
    evidence = [
        EvidenceRead(
            memory_id=ev.memory_id,
            caption=ev.caption,
            pose=frames_mod.transform_pose(transform, ev.pose),
            time=ev.time,
            uav_id=ev.uav_id,
            score=ev.score,
            detections=[
                DetectionRead(
                    label=str(d.get("label", "")),
                    position=frames_mod.transform_position(transform, d["position"]),
                    score=d.get("score"),
                )
                for d in ev.detections
                if d.get("position") is not None
            ],
        )
        for ev in result.evidence
    ]
    answer = result.answer
    if (
        position is not None
        and result.position is not None
        and transform is not frames_mod.IDENTITY
    ):
        answer = (
            f"{answer} In frame {frame_name!r}: [{position[0]:.2f}, {position[1]:.2f}, "
            f"{position[2]:.2f}]."
        )
    objects = [
        ObjectRead(**{**o, "position": frames_mod.transform_position(transform, o["position"])})
        for o in result.objects
    ]
    return AskRead(
        id=ask_id,
        question=question,
        answer=answer,
        type=result.type,  # type: ignore[arg-type]
        yes_no=result.yes_no,
        position=position,
        position_source=result.position_source,  # type: ignore[arg-type]
        coordinate_frame=frame_name,
        time=result.time,
        uav_ids=result.uav_ids,
        count=result.count,
        attribute=result.attribute,
        duration_s=result.duration_s,
        intervals=result.intervals,
        objects=objects,
        confidence=result.confidence,
        best_guess=_json_safe(result.best_guess),
        evidence=evidence,
        rounds=result.rounds,
        backend=result.backend,
        trace=_json_safe(result.trace),
        latency_ms=result.latency_ms,
    )


def _json_safe(value: Any) -> Any:
    """NaN / inf (an instance never seen in a window) as None, so the JSON column accepts it."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def get_ask(session: Session, ask_id: str) -> AskRead:
    row = session.get(Ask, ask_id)
    if row is None:
        raise NotFound(f"unknown ask id {ask_id!r}", details={"field": "id"})
    return AskRead.model_validate(row.response)


def create_frame(session: Session, body: CoordinateFrameCreate) -> tuple[CoordinateFrameRead, bool]:
    """Register (or replace) a named frame; returns it and whether it is new."""
    if body.name in frames_mod.IDENTITY_NAMES:
        raise InvalidInput(
            f"name: {body.name!r} is the memory's own frame and cannot be redefined",
            details={"field": "name"},
        )
    transform = frames_mod.make_transform(body.rotation, body.translation)
    row = session.get(CoordinateFrame, body.name)
    created = row is None
    rotation = [[float(v) for v in r] for r in transform.rotation]
    translation = [float(v) for v in transform.translation]
    if row is None:
        row = CoordinateFrame(
            name=body.name, rotation=rotation, translation=translation, description=body.description
        )
        session.add(row)
    else:
        row.rotation, row.translation, row.description = rotation, translation, body.description
    session.flush()
    return _frame_read(row), created


def get_frame(session: Session, name: str) -> CoordinateFrameRead:
    if name in frames_mod.IDENTITY_NAMES:
        return CoordinateFrameRead(
            name=name, rotation=np.eye(3).tolist(), translation=[0.0, 0.0, 0.0],
            description="the memory's own frame",
        )  # fmt: skip
    row = session.get(CoordinateFrame, name)
    if row is None:
        raise NotFound(f"unknown coordinate frame {name!r}", details={"field": "name"})
    return _frame_read(row)


def list_frames(session: Session) -> list[CoordinateFrameRead]:
    rows = session.scalars(select(CoordinateFrame).order_by(CoordinateFrame.name)).all()
    return [_frame_read(r) for r in rows]


def _frame_read(row: CoordinateFrame) -> CoordinateFrameRead:
    return CoordinateFrameRead(
        name=row.name,
        rotation=row.rotation,
        translation=row.translation,
        description=row.description or "",
    )
