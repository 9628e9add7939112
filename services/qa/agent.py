"""The memory-retrieval agent behind ``/ask`` and the GAE examinee (one code path for both).

ReMEmbR-style: the agent calls text, position and time retrieval tools over the memory for a
bounded number of rounds, stops as soon as the evidence suffices, and answers with the ids of the
evidence it used. The ``extractive`` backend plans its rounds itself (question, then entity-only
query, then synonyms; a position round to corroborate a location) and reads presence and
location answers with :mod:`services.qa.reader`; every family about things (which UAVs, when, how
many, what colour, how long, which first, spatial relations, what a UAV saw, and any question
with a time, UAV or relation restriction) is read from object instances by
:mod:`services.qa.families`. Every answer then gets its calibrated confidence
(:mod:`services.qa.confidence`), ``unknown`` below the threshold. The ``openai`` /
``transformers`` backends (:mod:`services.qa.llm_agent`) let a language model drive the tools.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any, Literal

from services.errors import BackendUnavailable
from services.memory.schemas import MemoryFilter
from services.qa import confidence as conf
from services.qa.agent_base import (
    AgentResult,
    JsonLLM,
    Retriever,
    _Pool,
    _timed_tool,
    evidence_from_hit,
    order_evidence,
)
from services.qa.families import read_family
from services.qa.instances import FrameInstances, ObjectSource
from services.qa.lexicon import Lexicon, default_lexicon
from services.qa.parser import ParsedQuestion, parse_question
from services.qa.reader import Evidence, ReaderAnswer, mentioning, read

__all__ = ["AgentResult", "Retriever", "JsonLLM", "answer_question", "evidence_from_hit"]

Backend = Literal["extractive", "openai", "transformers"]
POSITION_ROUND_RADIUS_M = 60.0
CORROBORATION_WINDOW_S = 2.0  # the same pass of the same UAV (a later pass may see a change)
# Half the narrowest nadir footprint we expect, per metre of height: a 30° horizontal FOV at
# 16:9 covers ±0.15·h along track. A frame whose camera centre lies this close to the
# sighting's looked at (almost) the same ground, so it should show the object too; a frame
# farther away may not, and cannot contradict the sighting.
FOOTPRINT_REACH_PER_M = 0.15
MIN_REACH_M = 1.0  # a UAV on the ground (z ≈ 0) still "covers" the spot it stands on
MIN_REFUTERS = 2  # frames of the same ground that must all miss the object to reject it
MAX_CORROBORATION_CALLS = 3
NEIGHBOUR_K = 32  # per window, on the one-query-per-sighting path
NEIGHBOUR_LIMIT = 200  # rows per window on the batched path: ±2 s at up to 50 frames/s
MAX_QUERY_ROWS = 16384  # Milvus' cap on a query's limit
FRAME_FAMILIES = frozenset({"yes_no", "where", "unknown"})


def answer_question(
    retriever: Retriever,
    question: str,
    *,
    backend: Backend = "extractive",
    llm: JsonLLM | None = None,
    top_k: int = 5,
    max_rounds: int = 3,
    timeout_s: float = 30.0,
    max_attempts: int = 2,
    lexicon: Lexicon | None = None,
    corroborate: bool = True,
    llm_max_tokens: int | None = None,
    objects: ObjectSource | None = None,
    unknown_below: float | None = None,
) -> AgentResult:
    """Answer one question from the memory behind ``retriever``.

    The retriever already carries the caller's restrictions (UAVs, time window, memory
    version), so the agent can only see what the caller allows. ``objects`` is where instances
    come from (``/ask`` passes the object index or frame fusion). Without one the paper's four
    families keep reading frames (the GAE examinee's contract: corroboration, match grades,
    supporting frames) and confidence is reported but never turned into ``unknown``; the
    other families fuse instances from the retriever's frames.
    ``llm`` is required for the ``openai`` and ``transformers`` backends. Raises
    ``BackendUnavailable`` when Milvus or the model server cannot be reached; an unparsable
    question or an empty memory gives an ``unknown`` answer, not an error. ``llm_max_tokens``
    is the reply budget of each model call (``/ask`` passes its ``qa_llm_max_tokens`` setting);
    None means the backend's own budget.
    ``unknown_below`` overrides the calibrated threshold (None: the calibration's).
    """
    start = time.perf_counter()
    deadline = time.monotonic() + timeout_s
    lex = lexicon or default_lexicon()
    parsed = parse_question(question, lexicon=lex)
    legacy = objects is None  # a bare retriever: the paper's frame reading (GAE examinee)
    source = objects if objects is not None else FrameInstances(retriever, lex)
    if legacy and unknown_below is None:
        unknown_below = 0.0  # confidence reported, never withheld: the exam judges the answer

    def extractive() -> AgentResult:
        return _extractive(
            retriever, parsed, top_k, max_rounds, deadline, lex, corroborate, source,
            unknown_below, legacy,
        )  # fmt: skip

    if backend == "extractive":
        result = extractive()
    else:
        if llm is None:
            raise BackendUnavailable(
                f"backend {backend!r} needs a language model and none is configured",
                details={"backend": backend},
            )
        from services.qa.llm_agent import llm_answer

        result = llm_answer(
            retriever, parsed, llm, source, top_k=top_k, max_rounds=max_rounds,
            deadline=deadline, max_attempts=max_attempts, max_tokens=llm_max_tokens,
            extractive=extractive,
        )  # fmt: skip
        result.backend = backend
    result.parsed = parsed.as_dict()
    result.latency_ms = round((time.perf_counter() - start) * 1000, 2)
    return result


def from_reader(
    ans: ReaderAnswer,
    pool: _Pool,
    rounds: int,
    trace: list,
    extra: Sequence[Evidence] = (),
    best_guess: dict[str, Any] | None = None,
) -> AgentResult:
    """The agent result for a reader answer (typed fields, evidence supporting frames first)."""
    return AgentResult(
        type=ans.type,
        answer=ans.answer,
        yes_no=ans.yes_no,
        position=ans.position,
        position_source=ans.position_source,
        time=ans.time,
        uav_ids=ans.uav_ids,
        evidence=order_evidence(pool, ans.supporting_ids, extra),
        supporting_ids=ans.supporting_ids,
        rounds=rounds,
        trace=trace,
        count=ans.count,
        objects=ans.objects,
        intervals=ans.intervals,
        attribute=ans.attribute,
        duration_s=ans.duration_s,
        confidence=ans.confidence,
        best_guess=best_guess or {},
    )


def uses_frames(parsed: ParsedQuestion, legacy: bool = False) -> bool:
    """Plain presence and location questions read frames (with corroboration); the rest things.

    ``legacy``: which / when too (the paper's four families, as the GAE examinee reads them).
    """
    families = FRAME_FAMILIES | ({"which", "when"} if legacy else set())
    return parsed.family in families and (
        parsed.family == "unknown"
        or (
            parsed.relation is None
            and parsed.time.is_empty
            and not parsed.uav_refs
            and not parsed.negated
        )
    )


def _family_answer(
    parsed: ParsedQuestion, source: ObjectSource, rounds: int, unknown_below: float | None
) -> AgentResult:
    trace: list[dict[str, Any]] = [{"step": "parse", **parsed.as_dict()}]
    ans = read_family(parsed, source)
    trace.extend({"round": 1, **t} for t in getattr(source, "trace", []))
    ans, guess = conf.finalise(ans, threshold=unknown_below, family=parsed.family)
    trace.append({"step": "answer", "type": ans.type, "confidence": ans.confidence,
                  "supporting": ans.supporting_ids[:50], **({"best_guess": guess} if guess
                                                            else {})})  # fmt: skip
    return from_reader(ans, _Pool(), max(1, rounds), trace, source.frames(), guess)


def _frame_confidence(ans: ReaderAnswer, pool: _Pool) -> float:
    """Raw confidence of a frame-read answer: supporting frames, or a read memory for "no"."""
    if ans.type == "unknown":
        return 0.0
    if ans.type == "yes_no" and not ans.yes_no:  # nothing read: no evidence either way
        return 0.8 if pool.items else 0.0
    n = len(ans.supporting_ids)
    weak = 0.7 if ans.match == "weak" else 1.0
    return (1.0 - math.exp(-n / 2.0)) * weak


def text_queries(parsed: ParsedQuestion) -> list[str]:
    """The question itself, then the entity alone, then its synonyms: each a fresh angle."""
    queries = [parsed.question]
    if parsed.entity is not None:
        queries.append(parsed.target_text)
        colour = f"{parsed.colour} " if parsed.colour else ""
        for syn in parsed.entity.synonyms[:3]:
            queries.append(f"{colour}{syn}")
    return list(dict.fromkeys(q for q in queries if q.strip()))


def _extractive(
    retriever: Retriever,
    parsed: ParsedQuestion,
    top_k: int,
    max_rounds: int,
    deadline: float,
    lex: Lexicon,
    corroborate: bool = True,
    source: ObjectSource | None = None,
    unknown_below: float | None = None,
    legacy: bool = False,
) -> AgentResult:
    if not uses_frames(parsed, legacy) and source is not None:
        return _family_answer(parsed, source, max_rounds, unknown_below)
    pool = _Pool()
    trace: list[dict[str, Any]] = [{"step": "parse", **parsed.as_dict()}]
    queries = text_queries(parsed)
    _prefetch(retriever, queries[:max_rounds], trace, deadline)
    rounds = 0
    position_done = False
    while rounds < max_rounds:
        if time.monotonic() > deadline:
            trace.append({"step": "timeout", "round": rounds})
            break
        found, grade = mentioning(parsed, pool.all(), lexicon=lex)
        if found and grade == "weak" and queries:
            found = []  # a colourless mention of a coloured target: look for a better one
        if found and parsed.family in ("yes_no", "which", "when"):
            break
        if found and parsed.family == "where":
            if position_done or len(found) >= 3:
                break
            # corroborate: what else was seen around the first sighting (ReMEmbR position tool)
            centre = list(found[0].pose[:3])
            rounds += 1
            hits = _timed_tool(
                trace,
                rounds,
                "search_position",
                {"xyz": centre, "k": top_k, "radius_m": POSITION_ROUND_RADIUS_M},
                lambda c=centre: retriever.search_position(
                    c, k=top_k, radius_m=POSITION_ROUND_RADIUS_M
                ),
            )
            trace[-1]["new"] = pool.add(hits)
            position_done = True
            continue
        if not queries or (parsed.family == "unknown" and rounds >= 1):
            break
        query = queries.pop(0)
        rounds += 1
        hits = _timed_tool(  # searched only now: most questions stop after the first round
            trace,
            rounds,
            "search_text",
            {"query": query, "k": top_k},
            lambda q=query: retriever.search_text(q, k=top_k),
        )
        trace[-1]["new"] = pool.add(hits)
        if not hits:  # an empty memory (or filter) will not fill up on a rephrase
            break
    rejected = _corroborate(retriever, parsed, pool, trace, deadline, lex) if corroborate else set()
    usable = [ev for ev in pool.all() if ev.memory_id not in rejected]
    ans = read(parsed, usable, lexicon=lex)
    ans.confidence = _frame_confidence(ans, pool)
    ans, guess = conf.finalise(ans, threshold=unknown_below, family=parsed.family)
    trace.append(
        {"step": "answer", "type": ans.type, "match": ans.match, "supporting": ans.supporting_ids,
         "confidence": ans.confidence, **({"best_guess": guess} if guess else {})}
    )  # fmt: skip
    return from_reader(ans, pool, rounds, trace, best_guess=guess)


def _prefetch(
    retriever: Retriever,
    planned: list[str],
    trace: list[dict[str, Any]],
    deadline: float,
) -> None:
    """Every text query the rounds may need embedded in one batch; each searched in its round.

    Each round's query is fixed before any hit is seen (question, entity, synonyms), so the
    model embeds them together (one forward pass) and the rounds' searches reuse the vectors.
    The searches themselves are not batched: on Milvus Lite a search of three vectors costs
    about twice one of one (measured over 10⁵ rows, top-5: 101 against 47 server CPU-ms;
    ``benchmarks/lite_batch_cost.py``), and most questions stop after the first round, so
    searching the later rounds' queries up front would pay for vectors the answer never reads.
    Retrievers without ``embed_many`` (and single-query plans) embed round by round.
    """
    embed = getattr(retriever, "embed_many", None)
    if embed is None or len(planned) < 2 or time.monotonic() > deadline:
        return
    t0 = time.perf_counter()
    embed(planned)
    trace.append(
        {
            "round": 1,
            "tool": "embed_many",
            "args": {"queries": planned},
            "ms": round((time.perf_counter() - t0) * 1000, 2),
        }
    )


def corroboration_reach_m(ev: Evidence) -> float:
    """How close (x–y, metres) another frame's camera must be to re-see ``ev``'s ground.

    Scales with the height (pose z, taken as height above the ground as in
    :mod:`services.qa.projection`): the footprint grows with it. The memory does not hold the
    camera profile, so the narrowest view we expect is assumed: with a wider camera fewer frames
    are asked than could be, so the guess errs towards keeping a sighting, not rejecting it.
    """
    return max(MIN_REACH_M, FOOTPRINT_REACH_PER_M * max(float(ev.pose[2]), 0.0))


def _ground_distance_m(a: Evidence, b: Evidence) -> float:
    return math.hypot(a.pose[0] - b.pose[0], a.pose[1] - b.pose[1])


def same_ground(ev: Evidence, frames: Sequence[Evidence]) -> list[Evidence]:
    """The frames of ``ev``'s UAV, within the pass window, whose camera saw ``ev``'s ground."""
    reach = corroboration_reach_m(ev)
    return [
        o
        for o in frames
        if o.uav_id == ev.uav_id
        and o.memory_id != ev.memory_id
        and abs(o.time - ev.time) <= CORROBORATION_WINDOW_S
        and _ground_distance_m(o, ev) <= reach
    ]


def _corroborate(
    retriever: Retriever,
    parsed: ParsedQuestion,
    pool: _Pool,
    trace: list[dict[str, Any]],
    deadline: float,
    lex: Lexicon,
) -> set[int]:
    """Ids of sightings that the same UAV's frames of the same ground contradict.

    A real object stays in view while the camera looks at its ground; a caption error
    (hallucination, wrong colour) is a lone frame. Which frames looked at the same ground
    depends on how far the UAV moved, not on a fixed time: a slow or hovering UAV re-sees a
    spot for many frames, a fast one flying over at a low frame rate sees it once. So the
    neighbours that can contradict a sighting are the same UAV's frames within
    ``CORROBORATION_WINDOW_S`` (the same pass) whose camera centre lies within
    :func:`corroboration_reach_m` of the sighting's. It is rejected only when at least
    ``MIN_REFUTERS`` such frames exist and none mentions the target; with fewer (a fast UAV, a
    sparse capture) nothing contradicts it and it counts.

    At most ``MAX_CORROBORATION_CALLS`` sightings are checked, all in one time query (the
    ReMEmbR time tool) when the retriever offers ``search_time_windows``, else one query each.
    """
    found, _ = mentioning(parsed, pool.all(), lexicon=lex)
    if not found:
        return set()
    by_uav: dict[str, list[Evidence]] = {}
    for ev in found:
        by_uav.setdefault(ev.uav_id, []).append(ev)
    todo: list[Evidence] = []  # sightings no other pool sighting vouches for, most-seen UAV first
    for _, sightings in sorted(by_uav.items(), key=lambda kv: -len(kv[1])):
        for ev in sightings:
            if same_ground(ev, sightings):
                continue  # another sighting of the same ground in the pool vouches for it
            todo.append(ev)
    todo = todo[:MAX_CORROBORATION_CALLS]  # the rest stay unchecked: kept
    if not todo or time.monotonic() > deadline:
        return set()
    w = CORROBORATION_WINDOW_S
    windows = [(ev.uav_id, ev.time - w, ev.time + w) for ev in todo]
    # only the frames that can have seen the same ground (same_ground re-checks the circle)
    boxes = [(ev.pose[0], ev.pose[1], corroboration_reach_m(ev)) for ev in todo]
    truncated = False
    if hasattr(retriever, "search_time_windows"):  # one query for every window
        limit = min(NEIGHBOUR_LIMIT * len(windows), MAX_QUERY_ROWS)
        hits = _timed_tool(
            trace,
            0,
            "search_time",
            {"windows": [list(x) for x in windows], "near": [list(x) for x in boxes], "k": limit},
            lambda: retriever.search_time_windows(  # type: ignore[attr-defined]
                windows, limit=limit, near=boxes
            ),
        )
        trace[-1]["step"] = "corroborate"
        truncated = len(hits) >= limit
        near = [evidence_from_hit(h) for h in hits]
        around = {ev.memory_id: same_ground(ev, near) for ev in todo}
    else:
        around = {}
        for ev in todo:
            if time.monotonic() > deadline:
                break
            flt = MemoryFilter(uav_ids=[ev.uav_id])
            hits = _timed_tool(
                trace,
                0,
                "search_time",
                {"t0": ev.time - w, "t1": ev.time + w, "k": NEIGHBOUR_K, "uav_ids": [ev.uav_id]},
                lambda ev=ev, flt=flt: retriever.search_time(
                    ev.time - w, ev.time + w, k=NEIGHBOUR_K, filters=flt
                ),
            )
            trace[-1]["step"] = "corroborate"
            around[ev.memory_id] = same_ground(ev, [evidence_from_hit(h) for h in hits])
    rejected: set[int] = set()
    checked: list[dict[str, Any]] = []
    for ev in todo:
        neighbours = around.get(ev.memory_id, [])
        confirmed, _ = mentioning(parsed, neighbours, lexicon=lex) if neighbours else ([], None)
        verdict = "confirmed" if confirmed else "uncontradicted"
        if not confirmed and len(neighbours) >= MIN_REFUTERS:
            rejected.add(ev.memory_id)
            verdict = "refuted"
        checked.append(
            {
                "id": ev.memory_id,
                "reach_m": round(corroboration_reach_m(ev), 2),
                "same_ground": len(neighbours),
                "verdict": verdict,
            }
        )
    trace.append({"step": "corroboration", "checked": checked, "truncated": truncated})
    if rejected:
        trace.append({"step": "uncorroborated", "ignored": sorted(rejected)})
    return rejected
