"""The examiner (§III-A, step 2): grounded question–answer pairs from a candidate's pilots.

The extractive examiner (default, no model) reads facts the pilot captions state — an entity
with its colour, the UAV's position from the frame pose, the capture time, the UAV id — and
fills the benchmark's question patterns (presence, location, attribution, time). Every pair
cites the pilot frame it rests on. The LLM examiner asks a model for the same JSON through the
LLM backend interface and keeps only pairs that cite a real pilot frame. Neither sees simulator
ground truth: only what the candidate uploaded.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from services.gae.pilots import CandidateFrame

QUESTION_TYPES = ("yes_no", "where", "which", "when")
# Generic words and scenery every frame shows: facts about them rarely tell memories apart.
_GENERIC = frozenset({"vehicle", "person", "landmark", "event", "object"})
_BACKGROUND = frozenset(
    {"road", "building", "tree", "park", "intersection", "residential building", "house"}
)
WHEN_TOLERANCE_S = 5.0


@dataclass(frozen=True)
class Fact:
    """A grounded observation: ``label`` (with ``colour``) seen by ``uav_id`` at time/position."""

    label: str
    colour: str | None
    uav_id: str
    frame_id: int
    time: float
    xy: tuple[float, float]
    background: bool = False

    @property
    def name(self) -> str:
        return f"{self.colour} {self.label}" if self.colour else self.label


@dataclass(frozen=True)
class ExamQuestion:
    """One question–answer pair; ``expected`` follows the simulator's ``questions.jsonl`` shape."""

    uav_id: str
    position: int
    qtype: str
    question: str
    label: str
    colour: str | None
    expected: dict[str, Any]
    pilot_frame_id: int

    def as_row(self) -> dict[str, Any]:
        return {
            "id": f"{self.uav_id}-q{self.position:03d}",
            "type": self.qtype,
            "question": self.question,
            "label": self.label,
            "colour": self.colour,
            "expected": self.expected,
            "pilot_frame_id": self.pilot_frame_id,
        }


def extract_facts(pilots: Sequence[CandidateFrame]) -> list[Fact]:
    """Distinct (label, colour) facts in flight order; the first sighting grounds each."""
    from services.qa.lexicon import default_lexicon

    lex = default_lexicon()
    seen: dict[tuple[str, str | None], Fact] = {}
    for p in sorted(pilots, key=lambda f: (f.index, f.frame_id)):
        for m in lex.mentions(p.caption or ""):
            if m.negated or m.entity.label in _GENERIC:
                continue
            key = (m.entity.label, m.colour)
            if key in seen:
                continue
            seen[key] = Fact(
                label=m.entity.label,
                colour=m.colour,
                uav_id=p.uav_id,
                frame_id=p.frame_id,
                time=float(p.time),
                xy=(float(p.pose[0]), float(p.pose[1])),
                background=m.entity.label in _BACKGROUND,
            )
    facts = list(seen.values())
    # Foreground facts first (they are what makes a memory worth uploading), stable otherwise.
    return [f for f in facts if not f.background] + [f for f in facts if f.background]


def question_for(fact: Fact, qtype: str, *, position: int) -> ExamQuestion:
    name = fact.name
    if qtype == "yes_no":
        text, expected = f"Is there a {name}?", {"yes_no": True}
    elif qtype == "where":
        text, expected = f"Where is the {name}?", {"position": [fact.xy[0], fact.xy[1]]}
    elif qtype == "which":
        text, expected = f"Which UAV sees the {name}?", {"uav_ids": [fact.uav_id]}
    elif qtype == "when":
        window = [fact.time - WHEN_TOLERANCE_S, fact.time + WHEN_TOLERANCE_S]
        text, expected = f"When was the {name} seen?", {"time_windows": [window]}
    else:
        raise ValueError(f"unknown question type {qtype!r}")
    return ExamQuestion(
        uav_id=fact.uav_id,
        position=position,
        qtype=qtype,
        question=text,
        label=fact.label,
        colour=fact.colour,
        expected=expected,
        pilot_frame_id=fact.frame_id,
    )


def extractive_exam(
    pilots: Sequence[CandidateFrame],
    n_questions: int,
    *,
    seed: int = 0,
    qtypes: Sequence[str] = QUESTION_TYPES,
) -> list[ExamQuestion]:
    """L_k questions: each fact gets a seeded question type, facts then reused with the next type.

    Background facts (scenery) only yield a presence question.

    Fewer than ``n_questions`` come back only when the pilots state no fact at all (or fewer
    distinct (fact, type) pairs than asked).
    """
    facts = extract_facts(pilots)
    if not facts or n_questions <= 0:
        return []
    rng = np.random.default_rng(seed)
    offsets = rng.integers(0, len(qtypes), size=len(facts))
    out: list[ExamQuestion] = []
    for rep in range(len(qtypes)):
        for i, fact in enumerate(facts):
            if len(out) == n_questions:
                return out
            qtype = qtypes[(int(offsets[i]) + rep) % len(qtypes)]
            if fact.background:
                # scenery (a road, a tree) has no single position, time or observer: only its
                # presence is a grounded fact
                if rep > 0:
                    continue
                qtype = "yes_no"
            out.append(question_for(fact, qtype, position=len(out)))
    return out


EXAM_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "questions": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "type": {"type": "string", "enum": list(QUESTION_TYPES)},
                    "entity": {"type": "string"},
                    "colour": {"type": ["string", "null"]},
                    "frame_id": {"type": "integer"},
                },
                "required": ["type", "entity", "frame_id"],
            },
        }
    },
    "required": ["questions"],
}


@dataclass
class LLMExamResult:
    questions: list[ExamQuestion] = field(default_factory=list)
    dropped: int = 0
    calls: int = 0


def llm_exam(
    llm: Any, pilots: Sequence[CandidateFrame], n_questions: int, *, seed: int = 0
) -> LLMExamResult:
    """Ask ``llm.complete_json(prompt, schema)`` for L_k grounded facts; keep the grounded ones.

    The model names the entity, its colour, a question type and the pilot frame id; position,
    time and UAV come from that frame's metadata, never from the model, so an answer key cannot
    be hallucinated. Entities not in the cited frame's caption are dropped; the exam is topped up
    extractively if too few survive.
    """
    by_id = {p.frame_id: p for p in pilots}
    lines = [f"[{p.frame_id}] t={p.time:.1f}s: {p.caption}" for p in pilots]
    prompt = (
        f"You write an exam from a drone's observations. Write {n_questions} questions, each "
        "about one object or event that a frame's caption explicitly mentions. For each give "
        f"its type (one of {', '.join(QUESTION_TYPES)}), the entity as written, its colour if "
        "stated, and the id of the frame in brackets. Do not invent objects.\n\n" + "\n".join(lines)
    )
    data = llm.complete_json(prompt, EXAM_SCHEMA)
    res = LLMExamResult(calls=1)
    keys: set[tuple[str, str | None, str]] = set()
    for item in data.get("questions", []) if isinstance(data, dict) else []:
        frame = by_id.get(item.get("frame_id")) if isinstance(item, dict) else None
        if frame is None or item.get("type") not in QUESTION_TYPES:
            res.dropped += 1
            continue
        facts = [
            f
            for f in extract_facts([frame])
            if str(item.get("entity", "")).lower() in (f.label, f.name)
        ]
        if not facts:
            res.dropped += 1
            continue
        key = (facts[0].label, facts[0].colour, item["type"])
        if key in keys:
            continue
        keys.add(key)
        res.questions.append(question_for(facts[0], item["type"], position=len(res.questions)))
        if len(res.questions) == n_questions:
            break
    if len(res.questions) < n_questions:
        for q in extractive_exam(pilots, 4 * n_questions, seed=seed):
            if len(res.questions) == n_questions:
                break
            key = (q.label, q.colour, q.qtype)
            if key not in keys:
                keys.add(key)
                res.questions.append(replace(q, position=len(res.questions)))
    return res
