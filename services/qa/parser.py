"""Which question is being asked, about what: the front half of the extractive pipeline.

The paper's question families are finite (§I-B) even though phrasings are not, so the parser
looks for the cue that fixes the family ("which drone", "when", "where" / "take me to", a yes/no
opening) and for the entity the question is about (lexicon first, then the noun phrase after the
cue). A question with no family cue, or with no entity, is not guessed at: it parses as
``unknown`` and the reader answers so honestly.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from services.qa.lexicon import COLOURS, Entity, Lexicon, default_lexicon, singular, tokens

Family = Literal["yes_no", "where", "which", "when", "unknown"]

_ROBOT = r"(?:uavs?|drones?|aircraft|quadcopters?|copters?|cameras?|robots?|agents?|units?)"
_WHICH = [
    rf"\b(?:which|what|whose)\s+(?:of\s+the\s+)?{_ROBOT}\b",
    r"\bwho\s+(?:saw|seen|has\s+seen|filmed|spotted|observed|captured|recorded|detected|noticed|"
    r"photographed|imaged|reported|sees|sighted)\b",
    rf"\b(?:by|from)\s+which\s+{_ROBOT}\b",
    rf"\b{_ROBOT}\s+(?:ids?|names?)\b",
    r"\bwhich\s+ones?\b.*\b(?:saw|seen|filmed|spotted|observed|captured|recorded)\b",
]
_WHEN = [
    r"^\s*(?:and\s+)?when\b",
    r"\bwhat\s+time\b",
    r"\bat\s+(?:what|which)\s+(?:time|moment|timestamp)\b",
    r"\bhow\s+long\s+ago\b",
    r"\bwhat\s+timestamp\b",
    r"\b(?:tell|say)\s+(?:me\s+)?when\b",
    r"\bwhen\s+(?:was|were|did|is|are|has|have)\b",
]
_WHERE = [
    r"\bwhere\b",
    r"\b(?:take|bring|lead|guide|drive|walk|fly|send|get)\s+(?:me|us|the\s+robot|the\s+dog)\s+"
    r"(?:to|towards|over\s+to)\b",
    r"\bnavigate\s+(?:me\s+)?to\b",
    r"\bhow\s+(?:do|can)\s+(?:i|we)\s+(?:get|go)\s+to\b",
    r"\b(?:location|position|coordinates?|whereabouts)\s+of\b",
    r"\b(?:locate|pinpoint)\b",
    r"\bwhat\s+(?:is|are)\s+the\s+(?:location|position|coordinates?)\b",
    r"\bgo\s+to\s+the\b",
    r"\bfind\s+(?:me\s+)?(?:the|a|an)\b",
]
_YES_NO = [
    r"^\s*(?:is|are|was|were|do|does|did|has|have|had|can|could|would|will)\b",
    r"\bis\s+there\b|\bare\s+there\b|\bwas\s+there\b|\bwere\s+there\b",
    r"\b(?:any|anything\s+like)\b.*\b(?:seen|spotted|sighted|visible|observed|present|around)\b",
    r"\b(?:spotted|seen|sighted|observed|visible|present)\s+(?:anywhere|somewhere|at\s+all)\b",
    r"\bany\s+sign\s+of\b",
    r"\b(?:exists?|present)\s*\??\s*$",
    r"^\s*any\b",
    r"\b(?:tell|let)\s+(?:me\s+)?(?:know\s+)?(?:if|whether)\b",
]
_NOISE_WORDS = frozenset(
    {
        "is", "are", "was", "were", "there", "a", "an", "the", "any", "some", "do", "does", "did",
        "you", "we", "i", "see", "seen", "saw", "spot", "spotted", "sighted", "observed", "notice",
        "noticed", "visible", "present", "anywhere", "somewhere", "at", "all", "where", "which",
        "when", "what", "who", "whose", "drone", "drones", "uav", "uavs", "camera", "filmed",
        "recorded", "captured", "detected", "exactly", "please", "me", "us", "take", "bring",
        "lead", "guide", "to", "of", "located", "location", "position", "coordinates", "find",
        "locate", "time", "appear", "appeared", "show", "up", "showed", "can", "could", "tell",
        "know", "if", "whether", "has", "have", "had", "been", "in", "memory", "it", "its", "get",
        "go", "how", "navigate", "sign", "like", "anything", "around", "by", "from", "and", "or",
        "ago", "long", "first", "last", "would", "will", "this", "that", "area", "scene",
        "sees", "photographed", "reported", "say", "thing", "moment", "timestamp", "on",
        "whereabouts", "pinpoint", "ones", "one", "exist", "exists", "current", "currently",
        "right", "now", "aircraft", "robot", "dog", "ids", "id", "name", "names",
    }
)  # fmt: skip


@dataclass(frozen=True)
class ParsedQuestion:
    """What the extractive reader needs to answer: the family and the target entity.

    ``entity`` is a lexicon entity, or an ad-hoc one (``free_text=True``) built from the noun
    phrase after the family cue when the lexicon knows no word of the question.
    """

    question: str
    family: Family
    entity: Entity | None
    colour: str | None = None
    attributes: tuple[str, ...] = ()
    free_text: bool = False

    @property
    def target_text(self) -> str:
        """The entity phrase as a search query ("red fire truck")."""
        if self.entity is None:
            return ""
        return " ".join(p for p in (self.colour, *self.attributes, self.entity.label) if p)

    def as_dict(self) -> dict[str, object]:
        return {
            "family": self.family,
            "entity": self.entity.label if self.entity else None,
            "colour": self.colour,
            "attributes": list(self.attributes),
            "free_text": self.free_text,
            "target": self.target_text,
        }


def _any(patterns: list[str], text: str) -> bool:
    return any(re.search(p, text) for p in patterns)


def question_family(text: str) -> Family:
    """The family from the question's cue words; which > when > where > yes/no, by specificity
    ("Which drone saw where the fire was?" asks for a drone; "Could you take me to …" asks where).
    """
    low = " ".join(text.lower().split())
    if _any(_WHICH, low):
        return "which"
    if _any(_WHEN, low):
        return "when"
    if _any(_WHERE, low):
        return "where"
    if _any(_YES_NO, low):
        return "yes_no"
    return "unknown"


_ROBOT_WORDS = frozenset(
    {"uav", "drone", "aircraft", "quadcopter", "copter", "camera", "robot", "agent", "unit"}
)


def parse_question(question: str, *, lexicon: Lexicon | None = None) -> ParsedQuestion:
    """Parse one question; never raises on odd phrasing (an unparsable question is ``unknown``)."""
    lex = lexicon or default_lexicon()
    family = question_family(question)
    mentions = [m for m in lex.mentions(question) if m.entity.label not in _ROBOT_WORDS]
    if mentions:
        # "Which drone saw the car near the statue?": the first entity is the subject.
        m = mentions[0]
        attrs = tuple(a for a in m.attributes if a not in _NOISE_WORDS)
        return ParsedQuestion(question, family, m.entity, m.colour, attrs)
    entity, colour = _free_phrase(question)
    if entity is None:
        return ParsedQuestion(question, "unknown" if family == "unknown" else family, None)
    return ParsedQuestion(question, family, entity, colour, (), free_text=True)


def _free_phrase(question: str) -> tuple[Entity | None, str | None]:
    """The content words of a question the lexicon does not cover ("is there a windmill?")."""
    words = [singular(t) for t in tokens(question) if t not in _NOISE_WORDS]
    words = [
        w for w in words if w not in _NOISE_WORDS and w not in _ROBOT_WORDS and not w.isdigit()
    ]
    colour = next((w for w in words if w in COLOURS), None)
    words = [w for w in words if w not in COLOURS]
    if not words or len(words) > 4:
        return None, None
    label = " ".join(words)
    return Entity(label, "object"), colour
