"""GAE exams end to end: create (validate, row + job), run (idempotent, resumable), read.

``run_exam`` is what the Celery task calls. It is deterministic for a given exam row (seeded
pilot sampling, deterministic examiner, memory version fixed at creation), writes one
``exam_records`` row per question under a unique key, skips questions already recorded (a
re-queued job resumes where the dead worker stopped) and returns the stored summary when the
exam already succeeded. Results are cached by (pilot set hashes, M0 version and size, exam
settings): a second exam with the same key copies the first one's records instead of re-running.
"""

from __future__ import annotations

import hashlib
import json
import time
import uuid
import zlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from services.config import Settings
from services.db.models import Frame, Pilot, Round, Uav
from services.errors import InvalidInput, NotFound
from services.gae import priors
from services.gae.examinee import AnswerFn, agent_answer_fn, sit_exam
from services.gae.examiner import ExamQuestion, extractive_exam, llm_exam
from services.gae.models import Exam, ExamRecord
from services.gae.overhead import account
from services.gae.pilots import CandidateFrame, pilot_payload_bits, pilot_set_hash, sample_pilots
from services.gae.schemas import DEFAULT_QUESTIONS_PER_UAV, ExamCreate
from services.gae.scoring import QuestionRecord, score_uav
from services.jobs import service as jobs
from services.jobs.service import utcnow
from services.qa import confidence

JOB_KIND = "gae_exam"
CACHE_VERSION = 4  # 2: content-judged verdicts, things-first examiner; 3: verified M0 sightings;
# 4: M0 sightings need independent views (services.gae.support)
ProgressFn = Callable[[int, int], None]


# --- create ------------------------------------------------------------------------------------
def candidate_frames(session: Session, *, round_id: int, uav_id: str) -> list[CandidateFrame]:
    """The candidate (pilot) frames a UAV uploaded for a round, stored and captioned."""
    rows = session.execute(
        select(Frame)
        .join(Pilot, Pilot.frame_id == Frame.id)
        .where(Pilot.round_id == round_id, Frame.uav_id == uav_id, Frame.status == "stored")
        .order_by(Frame.index, Frame.id)
    ).scalars()
    return [
        CandidateFrame(
            frame_id=f.id,
            uav_id=f.uav_id,
            index=f.index,
            time=f.time,
            pose=(f.x, f.y, f.z, f.roll, f.pitch, f.yaw),
            caption=f.caption or "",
            payload_bits=int(f.payload_bits or 0),
        )
        for f in rows
    ]


def _check_targets(session: Session, data: ExamCreate) -> None:
    has_round = session.get(Round, data.round_id) is not None
    if not has_round:
        has_round = (
            session.execute(
                select(Pilot.frame_id).where(Pilot.round_id == data.round_id).limit(1)
            ).first()
            is not None
        )
    if not has_round:
        raise NotFound(f"unknown round {data.round_id}", details={"field": "round_id"})
    known = set(session.execute(select(Uav.id).where(Uav.id.in_(data.uav_ids))).scalars())
    missing = [u for u in data.uav_ids if u not in known]
    if missing:
        raise NotFound(
            f"unknown UAV(s): {', '.join(missing)}",
            details={"field": "uav_ids", "missing": missing},
        )
    without = [
        u
        for u in data.uav_ids
        if session.execute(
            select(Frame.id)
            .join(Pilot, Pilot.frame_id == Frame.id)
            .where(Pilot.round_id == data.round_id, Frame.uav_id == u, Frame.status == "stored")
            .limit(1)
        ).first()
        is None
    ]
    if without:
        raise NotFound(
            f"no stored pilot frames in round {data.round_id} for UAV(s): {', '.join(without)}",
            details={"field": "uav_ids", "missing": without},
        )
    if isinstance(data.eta_prior, dict):
        priors.given_prior(data.eta_prior, data.uav_ids)


def create_exam(session: Session, *, data: ExamCreate, settings: Settings) -> tuple[Exam, Any]:
    """Validate targets (404 for an unknown round or UAV), then add the exam and its job."""
    _check_targets(session, data)
    params = data.model_dump(mode="json")
    params["backend"] = data.backend or settings.llm_backend
    if data.questions_per_uav is None and data.total_questions is None:
        params["questions_per_uav"] = DEFAULT_QUESTIONS_PER_UAV
    exam_id = uuid.uuid4().hex
    expected_total = (
        params["questions_per_uav"] * len(data.uav_ids)
        if params.get("questions_per_uav")
        else params["total_questions"]
    )
    job = jobs.create_job(session, kind=JOB_KIND, params={"exam_id": exam_id}, total=expected_total)
    exam = Exam(
        id=exam_id,
        job_id=job.id,
        round_id=data.round_id,
        memory_version=data.round_id - 1 if data.memory_version is None else data.memory_version,
        uav_ids=list(data.uav_ids),
        params=params,
        state="queued",
        created_at=utcnow(),
    )
    session.add(exam)
    session.flush()
    return exam, job


def get_exam(session: Session, exam_id: str) -> Exam:
    exam = session.get(Exam, exam_id, populate_existing=True)
    if exam is None:
        raise NotFound(f"unknown exam '{exam_id}'", details={"exam_id": exam_id})
    return exam


# --- run ---------------------------------------------------------------------------------------
def _uav_seed(seed: int, uav_id: str) -> int:
    return (int(seed) * 1_000_003 + zlib.crc32(uav_id.encode())) % (2**32)


def _eta(
    params: dict[str, Any], uav_ids: Sequence[str], frames: dict[str, list[CandidateFrame]]
) -> dict[str, float]:
    if isinstance(params.get("eta_prior"), dict):
        return priors.given_prior(params["eta_prior"], uav_ids)
    bm = params.get("belief_map")
    if bm:
        extent = tuple(bm["extent_m"])
        if bm["kind"] == "grid":
            grid = np.asarray(bm["grid"], dtype=np.float64)
        else:
            make = (
                priors.rescue_belief_map
                if bm["kind"] == "rescue"
                else (priors.inspection_belief_map)
            )
            grid = make(
                np.asarray(bm["buildings_xy_m"]).reshape(-1, 2),
                extent_m=extent,  # type: ignore[arg-type]
                shape=tuple(bm["shape"]),  # type: ignore[arg-type]
            )
        routes = {u: np.array([f.pose[:2] for f in frames[u]]).reshape(-1, 2) for u in uav_ids}
        return priors.belief_map_prior(
            routes,
            grid,
            extent_m=extent,
            footprint_m=bm.get("footprint_m", 0.0),  # type: ignore[arg-type]
        )
    # data-size prior: the candidate frames each UAV offers (identical sampling density)
    return priors.data_size_prior({u: float(len(frames[u])) for u in uav_ids})


def _budget(params: dict[str, Any], eta: dict[str, float]) -> dict[str, int]:
    if params.get("total_questions"):
        return priors.split_budget(int(params["total_questions"]), eta)
    return {u: int(params.get("questions_per_uav") or DEFAULT_QUESTIONS_PER_UAV) for u in eta}


def exam_pilots(
    params: dict[str, Any], uav_id: str, frames: list[CandidateFrame], embedder: Any
) -> list[CandidateFrame]:
    """The pilots an exam with ``params`` reads from a UAV's candidate frames (seeded)."""
    ratio, count = params.get("pilot_ratio"), params.get("pilot_count")
    if ratio is None and count is None:
        return list(frames)  # the UAV already sent just its pilots
    emb = None
    if params.get("sampling") == "keyframe":
        emb = embedder.encode([f.caption for f in frames])
    return sample_pilots(
        frames,
        sampling=params.get("sampling", "random"),
        ratio=ratio,
        count=count,
        seed=_uav_seed(int(params.get("seed", 0)), uav_id),
        embeddings=emb,
    )


_pilots = exam_pilots  # the old name: benchmarks/gae_table1.py imports it until its owner switches


def exam_cache_key(
    *,
    pilot_hashes: dict[str, str],
    budget: dict[str, int],
    memory_version: int,
    m0_rows: int,
    params: dict[str, Any],
    settings: Settings,
) -> str:
    """Key of (pilot set hash, M0 version, settings): equal keys give equal exams."""
    material = {
        "v": CACHE_VERSION,
        "pilots": pilot_hashes,
        "budget": budget,
        "memory_version": memory_version,
        "m0_rows": m0_rows,
        "seed": params.get("seed", 0),
        "examiner": params.get("examiner"),
        "backend": params.get("backend"),
        "settings": {
            "embedding_model": settings.embedding_model,
            "llm_model": settings.llm_model if params.get("backend") != "extractive" else None,
            "qa_top_k": settings.qa_top_k,
            "qa_max_rounds": settings.qa_max_rounds,
            "milvus_prefix": settings.milvus_collection_prefix,
        },
        "qa_calibration": confidence.table_digest(),
    }
    return hashlib.sha256(json.dumps(material, sort_keys=True).encode()).hexdigest()


def _record_row(exam_id: str, rec: QuestionRecord) -> ExamRecord:
    return ExamRecord(
        exam_id=exam_id,
        uav_id=rec.uav_id,
        position=rec.position,
        qtype=rec.qtype,
        question=rec.question,
        expected=rec.expected,
        pilot_frame_id=rec.pilot_frame_id,
        answer=rec.answer,
        evidence=list(rec.evidence),
        answered=rec.answered,
        correct=rec.correct,
        invalid=rec.invalid,
        invalid_runs=rec.invalid_runs,
        rounds=rec.rounds,
        latency_s=rec.latency_s,
    )


def _as_record(row: ExamRecord) -> QuestionRecord:
    return QuestionRecord(
        uav_id=row.uav_id,
        position=row.position,
        qtype=row.qtype,
        question=row.question,
        expected=row.expected,
        pilot_frame_id=row.pilot_frame_id,
        answer=row.answer,
        evidence=list(row.evidence or []),
        answered=row.answered,
        correct=row.correct,
        invalid=row.invalid,
        invalid_runs=row.invalid_runs,
        rounds=row.rounds,
        latency_s=row.latency_s,
        verdict=None
        if row.invalid
        else ((row.answer or {}).get("verdict") if row.answered else "unanswered"),
    )


def _stored_records(session: Session, exam_id: str) -> dict[tuple[str, int], ExamRecord]:
    rows = session.execute(select(ExamRecord).where(ExamRecord.exam_id == exam_id)).scalars()
    return {(r.uav_id, r.position): r for r in rows}


def _write_exam(
    llm: Any, params: dict[str, Any], pilots: list[CandidateFrame], n: int, seed: int
) -> tuple[list[ExamQuestion], float]:
    start = time.perf_counter()
    if params.get("examiner") == "llm":
        if llm is None:
            raise InvalidInput("examiner 'llm' needs an LLM backend", details={"field": "examiner"})
        questions = llm_exam(llm, pilots, n, seed=seed).questions
    else:
        questions = extractive_exam(pilots, n, seed=seed)
    return questions, time.perf_counter() - start


def _copy_cached(session: Session, exam: Exam, key: str) -> Exam | None:
    """Copy the records of a succeeded exam with the same key into ``exam`` (if there is one)."""
    cached_from = session.execute(
        select(Exam)
        .where(Exam.cache_key == key, Exam.state == "succeeded", Exam.id != exam.id)
        .order_by(Exam.finished_at)
        .limit(1)
    ).scalar_one_or_none()
    if cached_from is not None:
        for row in _stored_records(session, cached_from.id).values():
            session.add(_record_row(exam.id, _as_record(row)))
        session.flush()
    return cached_from


def _default_answer_fn(
    store: Any, embedder: Any, exam: Exam, todo: list[ExamQuestion], llm: Any, settings: Settings
) -> AnswerFn:
    return agent_answer_fn(
        store,
        embedder,
        memory_version=exam.memory_version,
        prefetch=[q.question for q in todo],
        backend=exam.params.get("backend", "extractive"),
        llm=llm,
        top_k=settings.qa_top_k,
        max_rounds=settings.qa_max_rounds,
        timeout_s=settings.qa_timeout_s,
        max_attempts=settings.llm_max_attempts,
        llm_max_tokens=settings.qa_llm_max_tokens,
    )


def _uav_result(
    u: str,
    records: dict[str, list[QuestionRecord]],
    eta: dict[str, float],
    pilots: dict[str, list[CandidateFrame]],
    frames: dict[str, list[CandidateFrame]],
    budget: dict[str, int],
) -> dict[str, Any]:
    """UAV ``u``'s exam result: Score_k and QoM_k over its budget L_k (``score_uav``)."""
    s = score_uav(u, records[u], budget[u])
    return {
        "uav_id": u,
        "score": s.score,
        "qom": s.qom,
        "questions": s.questions,
        "invalid": s.invalid,
        "unanswered": s.unanswered,
        "eta": eta[u],
        "pilot_bits": pilot_payload_bits(pilots[u]),
        "pilot_frames": len(pilots[u]),
        "candidate_frames": len(frames[u]),
    }


def run_exam(
    session: Session,
    store: Any,
    embedder: Any,
    *,
    exam_id: str,
    settings: Settings,
    answer_fn: AnswerFn | None = None,
    llm: Any = None,
    on_progress: ProgressFn | None = None,
    use_cache: bool = True,
) -> dict[str, Any]:
    """Run (or finish, or return) one exam; safe to call any number of times.

    ``use_cache=False`` answers every question afresh even when an equal exam already ran.

    ``on_progress(done, total)`` is called after every recorded question, once the record is
    flushed: the worker commits there and heartbeats, so a killed run loses at most one answer.
    """
    exam = get_exam(session, exam_id)
    if exam.state == "succeeded" and exam.summary is not None:
        return exam.summary
    t_start = time.perf_counter()
    params = exam.params
    from services.memory.schemas import MemoryFilter

    frames = {u: candidate_frames(session, round_id=exam.round_id, uav_id=u) for u in exam.uav_ids}
    eta = _eta(params, exam.uav_ids, frames)
    budget = _budget(params, eta)
    pilots = {u: exam_pilots(params, u, frames[u], embedder) for u in exam.uav_ids}
    m0_rows = store.count("global", MemoryFilter(max_round=exam.memory_version))
    key = exam_cache_key(
        pilot_hashes={u: pilot_set_hash(p) for u, p in pilots.items()},
        budget=budget,
        memory_version=exam.memory_version,
        m0_rows=m0_rows,
        params=params,
        settings=settings,
    )
    exam.cache_key = key
    exam.state = "running"
    session.flush()

    stored = _stored_records(session, exam.id)
    cached_from = _copy_cached(session, exam, key) if not stored and use_cache else None
    if cached_from is not None:
        stored = _stored_records(session, exam.id)

    written = {
        u: _write_exam(llm, params, pilots[u], budget[u], _uav_seed(params.get("seed", 0), u))
        for u in exam.uav_ids
    }
    questions = {u: qs for u, (qs, _) in written.items()}
    total = sum(len(q) for q in questions.values())
    done = sum(1 for u in questions for q in questions[u] if (u, q.position) in stored)
    if on_progress:
        on_progress(done, total)

    todo = [q for u in exam.uav_ids for q in questions[u] if (u, q.position) not in stored]
    if todo:

        def record(rec: QuestionRecord) -> None:
            nonlocal done
            session.add(_record_row(exam.id, rec))
            session.flush()
            done += 1
            if on_progress:
                on_progress(done, total)

        sit_exam(
            todo,
            answer_fn or _default_answer_fn(store, embedder, exam, todo, llm, settings),
            max_invalid_runs=settings.llm_max_attempts - 1,
            n_inf=settings.llm_concurrency,
            on_record=record,
        )

    stored = _stored_records(session, exam.id)
    records = {u: [_as_record(stored[(u, q.position)]) for q in questions[u]] for u in questions}
    uavs = [_uav_result(u, records, eta, pilots, frames, budget) for u in exam.uav_ids]
    all_records = [r for u in exam.uav_ids for r in records[u]]
    overheads = account(
        rounds_per_question=[r.rounds for r in all_records],
        gen_latencies_s=[dt for _, dt in written.values()],
        answer_latencies_s=[r.latency_s for r in all_records],
        k=len(exam.uav_ids),
        n_inf=settings.llm_concurrency,
        t_cap_s=0.0,  # captions arrive with the pilots (provided/onboard) in this deployment
        t_comp_measured_s=time.perf_counter() - t_start,
        pilot_bits=sum(x["pilot_bits"] for x in uavs),
        invalid_runs=sum(r.invalid_runs for r in all_records),
    ).as_dict()
    cached_id = cached_from.id if cached_from is not None else None
    summary = {"uavs": uavs, "overheads": overheads, "cache_key": key}
    summary |= {"cached_from": cached_id, "m0_rows": m0_rows}
    exam.summary = summary
    exam.state = "succeeded"
    exam.finished_at = utcnow()
    session.flush()
    return summary


def mark_exam(session: Session, exam_id: str, state: str) -> None:
    """Mirror a terminal job state (failed / cancelled) on the exam row."""
    exam = session.get(Exam, exam_id)
    if exam is not None and exam.state != "succeeded":
        exam.state = state
        exam.finished_at = utcnow()
        session.flush()


# --- read --------------------------------------------------------------------------------------
def exam_view(session: Session, exam: Exam) -> dict[str, Any]:
    """The ``GET /exams/{id}`` body: per-UAV scores with their records, and the overheads."""
    summary = exam.summary or {}
    stored = _stored_records(session, exam.id)
    by_uav: dict[str, list[ExamRecord]] = {}
    for (u, _), row in sorted(stored.items()):
        by_uav.setdefault(u, []).append(row)
    uavs = []
    for item in summary.get("uavs", []):
        recs = by_uav.get(item["uav_id"], [])
        uavs.append(
            {
                **item,
                "records": [
                    {
                        "position": r.position,
                        "qtype": r.qtype,
                        "question": r.question,
                        "expected": r.expected,
                        "pilot_frame_id": r.pilot_frame_id,
                        "answer": r.answer,
                        "evidence": r.evidence or [],
                        "answered": r.answered,
                        "correct": r.correct,
                        "invalid": r.invalid,
                        "invalid_runs": r.invalid_runs,
                        "rounds": r.rounds,
                    }
                    for r in recs
                ],
            }
        )
    return {
        "id": exam.id,
        "job_id": exam.job_id,
        "round_id": exam.round_id,
        "memory_version": exam.memory_version,
        "state": exam.state,
        "cached": bool(summary.get("cached_from")),
        "uavs": uavs,
        "overheads": summary.get("overheads"),
    }
