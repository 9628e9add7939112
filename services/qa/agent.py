"""The memory-retrieval agent behind ``/ask`` and the GAE examinee (one code path for both).

ReMEmbR-style: the agent calls text, position and time retrieval tools over the memory for a
bounded number of rounds, stops as soon as the evidence suffices, and answers with the ids of the
evidence it used. The ``extractive`` backend plans its rounds itself (question, then entity-only
query, then synonyms; a position round to corroborate a location) and reads answers with
:mod:`services.qa.reader`. The ``openai`` / ``transformers`` backends let a language model choose
the tool calls and write the final answer, both as JSON checked against a schema, with repair and
a retry cap; model output is only ever parsed as data, never executed.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from pydantic import BaseModel, Field, ValidationError, field_validator

from services.config import get_settings
from services.errors import AppError, BackendUnavailable
from services.memory.schemas import MemoryFilter
from services.qa.lexicon import Lexicon, default_lexicon
from services.qa.parser import ParsedQuestion, parse_question
from services.qa.reader import Evidence, ReaderAnswer, mentioning, read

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
MAX_EVIDENCE = 50


class Retriever(Protocol):
    """What the agent needs from memory (``services.memory.retriever.Retriever``)."""

    def search_text(self, query: str, *, k: int) -> list[Any]: ...

    def search_position(
        self, xyz: Sequence[float], *, k: int, radius_m: float | None = None
    ) -> list[Any]: ...

    def search_time(
        self, t0: float, t1: float, *, k: int, filters: MemoryFilter | None = None
    ) -> list[Any]: ...


class JsonLLM(Protocol):
    """What the agent needs from ``services.llm`` backends."""

    def complete_json(
        self,
        messages: list[dict[str, str]],
        *,
        schema: dict[str, Any],
        name: str,
        max_tokens: int = 512,
    ) -> Any: ...


@dataclass
class AgentResult:
    """An answer with everything needed to audit it: evidence, rounds and a step trace."""

    type: str
    answer: str
    yes_no: bool | None = None
    position: list[float] | None = None
    position_source: str | None = None
    time: float | None = None
    uav_ids: list[str] = field(default_factory=list)
    evidence: list[Evidence] = field(default_factory=list)
    supporting_ids: list[int] = field(default_factory=list)
    rounds: int = 0
    trace: list[dict[str, Any]] = field(default_factory=list)
    backend: str = "extractive"
    parsed: dict[str, Any] = field(default_factory=dict)
    latency_ms: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "answer": self.answer,
            "type": self.type,
            "yes_no": self.yes_no,
            "position": self.position,
            "position_source": self.position_source,
            "time": self.time,
            "uav_ids": list(self.uav_ids),
            "evidence": [ev.as_dict() for ev in self.evidence],
            "rounds": self.rounds,
            "trace": self.trace,
            "latency_ms": self.latency_ms,
        }


def evidence_from_hit(hit: Any) -> Evidence:
    """An Evidence from a ``MemoryHit`` (or any object / dict with the same fields)."""
    get = hit.get if isinstance(hit, dict) else lambda k, d=None: getattr(hit, k, d)
    pose = get("pose")
    if pose is None:
        pose = [get(k, 0.0) for k in ("x", "y", "z", "roll", "pitch", "yaw")]
    dets = get("detections", ()) or ()
    return Evidence(
        memory_id=int(get("id")),
        caption=str(get("caption", "")),
        pose=tuple(float(v) for v in pose),  # type: ignore[arg-type]
        time=float(get("time", 0.0)),
        uav_id=str(get("uav_id", "")),
        score=round(float(get("score", 0.0)), 6),
        detections=tuple(dets),
    )


class _Pool:
    """Evidence gathered over rounds, deduplicated by memory id (first score kept)."""

    def __init__(self) -> None:
        self.items: dict[int, Evidence] = {}

    def add(self, hits: Sequence[Any]) -> int:
        new = 0
        for hit in hits:
            ev = evidence_from_hit(hit)
            if ev.memory_id not in self.items:
                self.items[ev.memory_id] = ev
                new += 1
        return new

    def all(self) -> list[Evidence]:
        return list(self.items.values())


def _timed_tool(
    trace: list[dict[str, Any]], round_no: int, tool: str, args: dict[str, Any], fn: Callable
) -> list[Any]:
    t0 = time.perf_counter()
    hits = fn()
    trace.append(
        {
            "round": round_no,
            "tool": tool,
            "args": args,
            "hits": len(hits),
            "ms": round((time.perf_counter() - t0) * 1000, 2),
        }
    )
    return hits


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
) -> AgentResult:
    """Answer one question from the memory behind ``retriever``.

    The retriever already carries the caller's restrictions (UAVs, time window, memory
    version), so the agent can only see what the caller allows. ``llm`` is required for the
    ``openai`` and ``transformers`` backends. Raises ``BackendUnavailable`` when Milvus or the
    model server cannot be reached; an unparsable question or an empty memory gives an
    ``unknown`` answer, not an error. ``llm_max_tokens`` is the reply budget of each model
    call (a tool step, the final answer); None means the ``qa_llm_max_tokens`` setting.
    """
    start = time.perf_counter()
    deadline = time.monotonic() + timeout_s
    lex = lexicon or default_lexicon()
    parsed = parse_question(question, lexicon=lex)
    if backend == "extractive":
        result = _extractive(retriever, parsed, top_k, max_rounds, deadline, lex, corroborate)
    else:
        if llm is None:
            raise BackendUnavailable(
                f"backend {backend!r} needs a language model and none is configured",
                details={"backend": backend},
            )
        if llm_max_tokens is None:
            llm_max_tokens = get_settings().qa_llm_max_tokens
        result = _llm_agent(
            retriever, parsed, llm, top_k, max_rounds, deadline, max_attempts, llm_max_tokens
        )
        result.backend = backend
    result.parsed = parsed.as_dict()
    result.latency_ms = round((time.perf_counter() - start) * 1000, 2)
    return result


def _order_evidence(pool: _Pool, supporting: Sequence[int]) -> list[Evidence]:
    """Supporting frames first (best score first), then the rest, capped."""
    sup = set(supporting)
    first = sorted((e for e in pool.all() if e.memory_id in sup), key=lambda e: -e.score)
    rest = [e for e in pool.all() if e.memory_id not in sup]
    return (first + rest)[:MAX_EVIDENCE]


def _from_reader(ans: ReaderAnswer, pool: _Pool, rounds: int, trace: list) -> AgentResult:
    return AgentResult(
        type=ans.type,
        answer=ans.answer,
        yes_no=ans.yes_no,
        position=ans.position,
        position_source=ans.position_source,
        time=ans.time,
        uav_ids=ans.uav_ids,
        evidence=_order_evidence(pool, ans.supporting_ids),
        supporting_ids=ans.supporting_ids,
        rounds=rounds,
        trace=trace,
    )


def _text_queries(parsed: ParsedQuestion) -> list[str]:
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
) -> AgentResult:
    pool = _Pool()
    trace: list[dict[str, Any]] = [{"step": "parse", **parsed.as_dict()}]
    queries = _text_queries(parsed)
    prefetched = _prefetch(retriever, queries[:max_rounds], top_k, trace, deadline)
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
        if query in prefetched:  # answered by the batched call: no second round trip
            hits = prefetched.pop(query)
            trace.append(
                {
                    "round": rounds,
                    "tool": "search_text",
                    "args": {"query": query, "k": top_k},
                    "hits": len(hits),
                    "ms": 0.0,
                    "prefetched": True,
                }
            )
        else:
            hits = _timed_tool(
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
    trace.append(
        {"step": "answer", "type": ans.type, "match": ans.match, "supporting": ans.supporting_ids}
    )
    return _from_reader(ans, pool, rounds, trace)


def _prefetch(
    retriever: Retriever,
    planned: list[str],
    top_k: int,
    trace: list[dict[str, Any]],
    deadline: float,
) -> dict[str, list[Any]]:
    """Every text query the rounds may need, embedded and searched in one call.

    Each round's query is fixed before any hit is seen (question, entity, synonyms), so asking
    them together gives the very hits the rounds would get one by one, for the price of one
    search: on Milvus Lite a search costs a pass over the whole collection whatever the number
    of query vectors. Rounds that end early simply leave the rest unused. Retrievers without
    ``search_text_many`` (and single-query plans) keep the round-by-round path.
    """
    many = getattr(retriever, "search_text_many", None)
    if many is None or len(planned) < 2 or time.monotonic() > deadline:
        return {}
    t0 = time.perf_counter()
    results = many(planned, k=top_k)
    trace.append(
        {
            "round": 1,
            "tool": "search_text_many",
            "args": {"queries": planned, "k": top_k},
            "hits": sum(len(r) for r in results),
            "ms": round((time.perf_counter() - t0) * 1000, 2),
        }
    )
    return dict(zip(planned, results, strict=True))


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


# --- language-model backends ------------------------------------------------------------------


class ToolStep(BaseModel):
    """One step the model chooses: a retrieval tool call, or ``answer`` to stop searching."""

    action: Literal["search_text", "search_position", "search_time", "answer"]
    query: str | None = Field(default=None, max_length=500)
    position: list[float] | None = None
    radius_m: float | None = Field(default=None, ge=0, le=10_000)
    t0: float | None = None
    t1: float | None = None

    @field_validator("position")
    @classmethod
    def _xyz(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and (len(v) != 3 or not all(math.isfinite(x) for x in v)):
            raise ValueError("position must be 3 finite numbers")
        return v


class FinalAnswer(BaseModel):
    """The model's answer; every field it states must come from the evidence it was shown."""

    type: Literal["yes_no", "where", "which", "when", "text", "unknown"]
    answer: str = Field(min_length=1, max_length=2000)
    yes_no: bool | None = None
    position: list[float] | None = None
    time: float | None = None
    uav_ids: list[str] = Field(default_factory=list, max_length=100)
    evidence_ids: list[int] = Field(default_factory=list, max_length=100)

    @field_validator("position")
    @classmethod
    def _xyz(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and (len(v) != 3 or not all(math.isfinite(x) for x in v)):
            raise ValueError("position must be 3 finite numbers [x, y, z]")
        return v


def _schema(model: type[BaseModel]) -> dict[str, Any]:
    return model.model_json_schema()


_SYSTEM = (
    "You answer questions about what a fleet of drones saw, using ONLY the memory frames you "
    "retrieve. Each frame has an id, a caption, the drone's pose [x, y, z, roll, pitch, yaw] in "
    "metres/radians, a time in seconds and a drone id. Tools: search_text(query), "
    "search_position(position=[x,y,z], radius_m), search_time(t0, t1). Reply with JSON only."
)


def _evidence_block(evidence: Sequence[Evidence], limit: int = 15) -> str:
    rows = [
        {
            "id": e.memory_id,
            "caption": e.caption[:300],
            "pose": [round(v, 2) for v in e.pose],
            "time": round(e.time, 2),
            "uav_id": e.uav_id,
        }
        for e in evidence[:limit]
    ]
    return json.dumps(rows) if rows else "[] (nothing retrieved yet)"


def _ask_json(
    llm: JsonLLM,
    messages: list[dict[str, str]],
    model: type[BaseModel],
    name: str,
    max_attempts: int,
    trace: list[dict[str, Any]],
    round_no: int,
    max_tokens: int = 256,
) -> BaseModel | None:
    """Ask for JSON matching ``model``; on output that fails our checks, show why and ask again.

    The backend already parses, repairs and retries against the schema; when it gives up
    (``InvalidLLMOutput``) the step is invalid at once, so attempts never multiply. Our stricter
    checks (finite numbers, known enums) get up to ``max_attempts`` replies. Returns None for an
    invalid step; ``BackendUnavailable`` propagates (the caller answers 503).
    """
    msgs = list(messages)
    for attempt in range(1, max_attempts + 1):
        try:
            raw = llm.complete_json(msgs, schema=_schema(model), name=name, max_tokens=max_tokens)
        except BackendUnavailable:
            raise
        except AppError as exc:  # InvalidLLMOutput: the model's fault, an invalid run
            trace.append(
                {
                    "round": round_no,
                    "step": name,
                    "attempt": attempt,
                    "invalid": exc.message[:500],
                    "code": exc.code,
                }
            )
            return None
        try:
            if isinstance(raw, str):
                return model.model_validate_json(raw)
            return model.model_validate(raw)
        except ValidationError as exc:
            error = "; ".join(
                f"{'.'.join(map(str, e['loc'])) or 'reply'}: {e['msg']}" for e in exc.errors()
            )[:500]
            shown = json.dumps(raw, default=str)[:500]
        trace.append(
            {"round": round_no, "step": name, "attempt": attempt, "invalid": error, "reply": shown}
        )
        msgs = [
            *messages,
            {"role": "assistant", "content": shown},
            {
                "role": "user",
                "content": f"That reply was not valid ({error}). Reply again with only a JSON "
                f"object matching this schema: {json.dumps(_schema(model))}",
            },
        ]
    return None


def _llm_agent(
    retriever: Retriever,
    parsed: ParsedQuestion,
    llm: JsonLLM,
    top_k: int,
    max_rounds: int,
    deadline: float,
    max_attempts: int,
    max_tokens: int,
) -> AgentResult:
    pool = _Pool()
    trace: list[dict[str, Any]] = [{"step": "parse", **parsed.as_dict()}]
    rounds = 0
    question = parsed.question
    while rounds < max_rounds:
        if time.monotonic() > deadline:
            trace.append({"step": "timeout", "round": rounds})
            break
        messages = [
            {"role": "system", "content": _SYSTEM},
            {
                "role": "user",
                "content": f"Question: {question}\nRetrieved so far: {_evidence_block(pool.all())}"
                "\nChoose the next step as JSON: "
                '{"action": "search_text"|"search_position"|"search_time"|"answer", ...}',
            },
        ]
        step = _ask_json(
            llm, messages, ToolStep, "memory_step", max_attempts, trace, rounds + 1, max_tokens
        )
        rounds += 1
        if step is None:  # the model cannot drive the tools: search the question itself
            step = ToolStep(action="search_text", query=question)
            trace.append({"round": rounds, "step": "fallback", "action": "search_text"})
        assert isinstance(step, ToolStep)
        if step.action == "answer":
            if pool.items:
                break
            step = ToolStep(action="search_text", query=question)  # never answer blind
        hits = _run_tool(retriever, step, question, top_k, trace, rounds)
        trace[-1]["new"] = pool.add(hits)
    evidence = pool.all()
    if time.monotonic() > deadline:
        trace.append({"step": "answer", "type": "unknown", "reason": "question timed out"})
        return AgentResult(
            type="unknown",
            answer="I ran out of time before the model could answer; the evidence retrieved so "
            "far is attached.",
            evidence=_order_evidence(pool, []),
            rounds=rounds,
            trace=trace,
        )
    messages = [
        {"role": "system", "content": _SYSTEM},
        {
            "role": "user",
            "content": f"Question: {question}\nMemory frames: {_evidence_block(evidence)}\n"
            "Answer as JSON with keys type (yes_no|where|which|when|text|unknown), answer, "
            "yes_no, position [x,y,z], time, uav_ids, evidence_ids. Use only these frames; "
            "say type unknown if they do not answer the question.",
        },
    ]
    final = _ask_json(
        llm, messages, FinalAnswer, "memory_answer", max_attempts, trace, rounds, max_tokens
    )
    if final is None:
        trace.append({"step": "answer", "type": "unknown", "reason": "no valid model answer"})
        return AgentResult(
            type="unknown",
            answer="The language model gave no valid answer; the evidence it retrieved is "
            "attached.",
            evidence=_order_evidence(pool, []),
            rounds=rounds,
            trace=trace,
        )
    assert isinstance(final, FinalAnswer)
    return _grounded(final, pool, rounds, trace)


def _run_tool(
    retriever: Retriever,
    step: ToolStep,
    question: str,
    top_k: int,
    trace: list[dict[str, Any]],
    round_no: int,
) -> list[Any]:
    """Run the chosen tool with validated arguments; a malformed call becomes a text search."""
    if step.action == "search_position" and step.position is not None:
        pos, radius = step.position, step.radius_m
        return _timed_tool(
            trace,
            round_no,
            "search_position",
            {"xyz": pos, "k": top_k, "radius_m": radius},
            lambda: retriever.search_position(pos, k=top_k, radius_m=radius),
        )
    t0, t1 = step.t0, step.t1
    if (
        step.action == "search_time"
        and t0 is not None
        and t1 is not None
        and math.isfinite(t0)
        and math.isfinite(t1)
        and t0 <= t1
    ):
        return _timed_tool(
            trace,
            round_no,
            "search_time",
            {"t0": t0, "t1": t1, "k": top_k},
            lambda: retriever.search_time(t0, t1, k=top_k),
        )
    query = (step.query or "").strip() or question
    return _timed_tool(
        trace,
        round_no,
        "search_text",
        {"query": query, "k": top_k},
        lambda: retriever.search_text(query, k=top_k),
    )


def _grounded(final: FinalAnswer, pool: _Pool, rounds: int, trace: list) -> AgentResult:
    """Keep only what the evidence supports: known evidence ids and UAVs that appear in it."""
    known = pool.items
    ids = [i for i in final.evidence_ids if i in known]
    dropped = [i for i in final.evidence_ids if i not in known]
    seen_uavs = {e.uav_id for e in known.values()}
    uavs = [u for u in dict.fromkeys(final.uav_ids) if u in seen_uavs]
    if dropped or len(uavs) != len(set(final.uav_ids)):
        trace.append({"step": "grounding", "dropped_ids": dropped, "kept_uavs": uavs})
    trace.append({"step": "answer", "type": final.type, "supporting": ids})
    return AgentResult(
        type=final.type,
        answer=final.answer,
        yes_no=final.yes_no if final.type == "yes_no" else None,
        position=final.position,
        position_source="observer_pose" if final.position is not None else None,
        time=final.time,
        uav_ids=uavs,
        evidence=_order_evidence(pool, ids),
        supporting_ids=ids,
        rounds=rounds,
        trace=trace,
    )
