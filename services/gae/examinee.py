"""The examinee (§III-A, step 3): M0 sits the exam through the deployed QA agent.

It is the very code path ``/ask`` uses (:func:`services.qa.agent.answer_question`), given a
retriever restricted to the global memory at the version fixed when the exam started, so frames
merged later are invisible to it. It may not guess: an answer with no supporting evidence id is
*unanswered* (a knowledge gap of M0, so it counts towards Score_k). A model reply that stays
malformed after the agent's own repair attempts is an *invalid run*: it is retried up to a cap and,
if still invalid, recorded as invalid and left out of L_k — never scored as incorrect.
Each valid answer keeps where, when and by whom its supporting frames were taken (as stored in
the memory) so :func:`services.gae.scoring.judge_exam` can judge it by content.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from services.errors import AppError, BackendUnavailable
from services.gae.examiner import ExamQuestion
from services.gae.scoring import CORRECT_VERDICTS, QuestionRecord, judge_exam

AnswerFn = Callable[[str], Any]  # question text -> services.qa.agent.AgentResult


@dataclass(frozen=True)
class RunOutcome:
    """One valid answering run, reduced to what scoring needs."""

    answer: dict[str, Any] | None
    evidence: list[int]
    rounds: int


class InvalidRun(Exception):
    """The answering model produced no usable output for this question."""


def _is_invalid_output(exc: BaseException) -> bool:
    return isinstance(exc, AppError) and type(exc).__name__ in ("InvalidLLMOutput", "InvalidOutput")


def outcome_from_agent(result: Any) -> RunOutcome:
    """Map an ``AgentResult`` to (answer fields, evidence ids, retrieval rounds).

    Raises :class:`InvalidRun` when the agent reports that the model never gave a valid answer.
    """
    trace = getattr(result, "trace", []) or []
    if any(isinstance(s, dict) and s.get("reason") == "no valid model answer" for s in trace):
        raise InvalidRun("the answering model gave no valid JSON answer")
    evidence = [int(i) for i in (getattr(result, "supporting_ids", None) or [])]
    rounds = int(getattr(result, "rounds", 0) or 0)
    if not evidence or getattr(result, "type", "unknown") in ("unknown", "text"):
        return RunOutcome(answer=None, evidence=evidence, rounds=rounds)
    answer = {
        "yes_no": getattr(result, "yes_no", None),
        "position": getattr(result, "position", None),
        "uav_ids": list(getattr(result, "uav_ids", []) or []),
        "time": getattr(result, "time", None),
        "text": getattr(result, "answer", ""),
        "match": _match_grade(trace),
        "support": _support(result, evidence, checked=_corroboration(trace), views=_views(trace)),
    }
    return RunOutcome(answer=answer, evidence=evidence, rounds=rounds)


def _corroboration(trace: Sequence[Any]) -> dict[int, str] | None:
    """The agent's verdict per sighting it checked against its neighbours, or None when it
    checked none (every sighting vouched for by another, or no corroboration step)."""
    out: dict[int, str] = {}
    seen = False
    for step in trace:
        if isinstance(step, dict) and step.get("step") == "corroboration":
            seen = True
            for c in step.get("checked") or []:
                if isinstance(c, dict) and "id" in c:
                    out[int(c["id"])] = str(c.get("verdict"))
    return out if seen else None


def _views(trace: Sequence[Any]) -> dict[int, int] | None:
    """Independent views per supporting sighting (:mod:`services.gae.support`), if counted."""
    for step in trace:
        if isinstance(step, dict) and step.get("step") == "independent_views":
            return {int(k): int(v) for k, v in (step.get("views") or {}).items()}
    return None


def _match_grade(trace: Sequence[Any]) -> str | None:
    """How well the evidence named the asked entity ("strong" / "weak"), when the agent says."""
    for step in reversed(trace):
        if isinstance(step, dict) and step.get("step") == "answer":
            return step.get("match")
    return None


def _support(
    result: Any,
    ids: Sequence[int],
    *,
    checked: dict[int, str] | None = None,
    views: dict[int, int] | None = None,
) -> list[dict[str, Any]]:
    """Where, when and by whom the supporting frames were taken (from the memory, not the model),
    and whether each sighting is *verified*.

    The judge needs them to tell "M0 knows this thing at this place" from "M0 knows another
    one" without trusting a position or time the answering model wrote. Verified (the exam's
    "verified facts" standard, applied to M0 as the examiner applies it to the pilots): the
    agent's corroboration confirmed it or found nothing that could contradict it, or another
    supporting frame saw the same spot (within ``NEIGHBOUR_RADIUS_M``). The agent checks at
    most a few sightings against their neighbours; when it refuted those and answered from the
    unchecked rest, a lone unchecked sighting is as likely a caption error as the ones it
    refuted, and is not verified. On top of that, when ``views`` were counted, a sighting is
    verified only with ``MIN_VIEWS`` independent views (:mod:`services.gae.support`): frames of
    one flight segment vouch for each other as readily for a persistent hallucination as for a
    real thing. ``corroborated`` keeps the verdict without that standard, ``views`` the count.
    """
    from services.gae.sightings import NEIGHBOUR_RADIUS_M
    from services.gae.support import MIN_VIEWS

    wanted = set(ids)
    out = []
    for ev in getattr(result, "evidence", None) or []:
        mid = getattr(ev, "memory_id", None)
        if mid in wanted:
            pose = getattr(ev, "pose", (0.0, 0.0))
            out.append(
                {
                    "id": int(mid),
                    "uav_id": str(getattr(ev, "uav_id", "")),
                    "xy": [float(pose[0]), float(pose[1])],
                    "time": float(getattr(ev, "time", 0.0)),
                }
            )
    for s in out:
        vouched = any(
            o is not s
            and math.hypot(o["xy"][0] - s["xy"][0], o["xy"][1] - s["xy"][1]) <= NEIGHBOUR_RADIUS_M
            for o in out
        )
        verdict = None if checked is None else checked.get(s["id"])
        s["corroborated"] = checked is None or verdict in ("confirmed", "uncontradicted") or vouched
        s["verified"] = s["corroborated"]
        if views is not None:
            s["views"] = views.get(s["id"], 1)
            s["verified"] = s["corroborated"] and s["views"] >= MIN_VIEWS
    return out


def answer_one(
    question: ExamQuestion, answer_fn: AnswerFn, *, max_invalid_runs: int = 2
) -> QuestionRecord:
    """Sit one question: retry invalid runs up to ``max_invalid_runs`` extra times, then judge."""
    rec = QuestionRecord(
        uav_id=question.uav_id,
        position=question.position,
        qtype=question.qtype,
        question=question.question,
        expected=question.expected,
        pilot_frame_id=question.pilot_frame_id,
    )
    start = time.perf_counter()
    rounds = 0
    for _ in range(max_invalid_runs + 1):
        result: Any = None
        try:
            result = answer_fn(question.question)
            outcome = outcome_from_agent(result)
        except BackendUnavailable:
            raise  # transient: the job fails or is retried as a whole, nothing is scored
        except InvalidRun:
            rec.invalid_runs += 1
            rounds += int(getattr(result, "rounds", 0) or 0)
            continue
        except AppError as exc:
            if not _is_invalid_output(exc):
                raise
            rec.invalid_runs += 1
            continue
        rec.rounds = rounds + outcome.rounds
        rec.evidence = outcome.evidence
        rec.answer = outcome.answer
        rec.answered = outcome.answer is not None
        rec.verdict = judge_exam(question.qtype, question.expected, outcome.answer)
        rec.correct = rec.verdict in CORRECT_VERDICTS
        if rec.answer is not None:
            rec.answer["verdict"] = rec.verdict
        break
    else:
        rec.invalid = True
        rec.rounds = rounds
    rec.latency_s = time.perf_counter() - start
    return rec


class PrefetchedEncoder:
    """An embedder front that answers ``encode_one`` from one batched pass over known queries.

    The agent embeds each query alone; an exam knows all its questions up front, and one batch
    of a few hundred short texts costs about as much as a handful of single calls. Unknown
    texts fall through to the real embedder.
    """

    def __init__(self, embedder: Any) -> None:
        self.embedder = embedder
        self.dim = embedder.dim
        self._cache: dict[str, Any] = {}

    def prefetch(self, texts: Sequence[str]) -> None:
        todo = list(dict.fromkeys(t for t in texts if t and t not in self._cache))
        if todo:
            for text, vec in zip(todo, self.embedder.encode(todo), strict=True):
                self._cache[text] = vec

    def encode_one(self, text: str) -> Any:
        vec = self._cache.get(text)
        return vec if vec is not None else self.embedder.encode_one(text)

    def encode(self, texts: Sequence[str]) -> Any:
        return self.embedder.encode(texts)


def likely_queries(questions: Sequence[str]) -> list[str]:
    """The text queries the extractive agent will issue for these questions (best effort)."""
    out = list(questions)
    try:
        from services.qa.agent import text_queries
        from services.qa.parser import parse_question

        for q in questions:
            out += text_queries(parse_question(q))
    except (ImportError, AttributeError):  # the agent changed: fall back to the questions
        pass
    return out


def agent_answer_fn(
    store: Any,
    embedder: Any,
    *,
    memory_version: int,
    prefetch: Sequence[str] = (),
    backend: str = "extractive",
    llm: Any = None,
    top_k: int = 5,
    max_rounds: int = 3,
    timeout_s: float = 30.0,
    max_attempts: int = 2,
    llm_max_tokens: int | None = None,
) -> AnswerFn:
    """The deployed QA agent over the global memory with ``round <= memory_version`` only.

    ``llm_max_tokens`` is each model call's reply budget, as for ``/ask``
    (``qa_llm_max_tokens``; None: the backend's own budget).
    """
    from services.gae.support import independent_views
    from services.memory.retriever import MemoryRetriever
    from services.memory.schemas import MemoryFilter
    from services.qa.agent import answer_question

    encoder = PrefetchedEncoder(embedder)
    encoder.prefetch(likely_queries(prefetch))
    retriever = MemoryRetriever(
        store, encoder, collection="global", base_filter=MemoryFilter(max_round=memory_version)
    )

    def answer(text: str) -> Any:
        result = answer_question(
            retriever,
            text,
            backend=backend,  # type: ignore[arg-type]
            llm=llm,
            top_k=top_k,
            max_rounds=max_rounds,
            timeout_s=timeout_s,
            max_attempts=max_attempts,
            llm_max_tokens=llm_max_tokens,
        )
        views = independent_views(retriever, text, result)
        if views:
            result.trace.append({"step": "independent_views", "views": views})
        return result

    return answer


def sit_exam(
    questions: Sequence[ExamQuestion],
    answer_fn: AnswerFn,
    *,
    max_invalid_runs: int = 2,
    n_inf: int = 1,
    on_record: Callable[[QuestionRecord], None] | None = None,
) -> list[QuestionRecord]:
    """Answer every question, ``n_inf`` at a time (the backend's concurrent inference slots)."""
    if n_inf <= 1 or len(questions) <= 1:
        out = []
        for q in questions:
            rec = answer_one(q, answer_fn, max_invalid_runs=max_invalid_runs)
            if on_record:
                on_record(rec)
            out.append(rec)
        return out
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=n_inf) as pool:
        futures = [
            pool.submit(answer_one, q, answer_fn, max_invalid_runs=max_invalid_runs)
            for q in questions
        ]
        out = []
        for fut in futures:  # in question order, so progress and rows stay deterministic
            rec = fut.result()
            if on_record:
                on_record(rec)
            out.append(rec)
        return out
