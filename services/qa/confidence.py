"""How sure an answer is, and when to say "I don't know" instead.

Each family gives a raw score from its evidence (how many observations back it, whether the
colour observations agree, how far apart two first sightings are, whether the memory was empty);
:func:`calibrated` maps it to a probability of being right with an isotonic fit
(``sklearn.isotonic``) made on calibration seeds only (``benchmarks/qa_open.py --calibrate``,
stored in ``calibration.json`` beside this module; one map per parsed question family with
enough calibration answers, a pooled one for the rest), and :func:`finalise` turns an answer whose
calibrated confidence is below ``UNKNOWN_BELOW`` (chosen on the same seeds) into ``unknown``,
keeping the best guess.
"""

from __future__ import annotations

import hashlib
import json
import math
from functools import lru_cache
from pathlib import Path
from typing import Any

from services.qa.reader import ReaderAnswer

CALIBRATION_FILE = Path(__file__).with_name("calibration.json")
DEFAULT_UNKNOWN_BELOW = 0.35


def _support(observations: int, scale: float = 3.0) -> float:
    return 1.0 - math.exp(-max(0, observations) / scale)


def presence(found: list[Any]) -> float:
    """Seen: more observations (frames) of the instances, more sure; index similarity counts."""
    if not found:
        return 0.0
    obs = sum(int(i.observations) for i in found)
    sim = max(min(1.0, float(i.similarity)) for i in found)
    return _support(obs) * (0.6 + 0.4 * sim)


def absent(source: Any) -> float:
    """Not seen: sure when the memory was read and holds frames; no evidence either way when
    the read found none (raw 0.0, which the calibration maps to 0.0: never given)."""
    return 0.8 if source.frames() else 0.0


NEAR_MISS_WEIGHT = 0.5  # a found instance not counted: how much its support moves the doubt
OTHER_KIND_WEIGHT = 0.2  # one left out as another kind (its name disputed): a smaller doubt


def count(
    solid: list[Any], found: list[Any], source: Any, *, other_kind: frozenset[int] = frozenset()
) -> float:
    """How far a count is from flipping: a count is right only when every counted instance is
    a real one of the kind and no uncounted one is, so the score is the product of each
    counted instance's support (its sightings, and its detector placements once the memory has
    detections) and, for each instance found but not counted, one less the chance it was real
    after all (seen more than once, so a lone caption error costs nothing; one left out as
    another kind, ``other_kind`` ids, weighs less). It falls with every weakly supported
    instance and every near miss, so the calibration can tell a count that had nothing to
    decide from one that sat on an edge."""
    if not solid:
        return absent(source) * 0.8
    ids = {i.id for i in solid}
    placed = any(int(getattr(i, "located", 0)) for i in found)
    score = 1.0
    for i in solid:
        s = _support(int(i.observations), 4.0)
        if placed:
            s *= _support(int(i.located), 2.0)
        score *= s
    for j in found:
        if j.id not in ids:
            w = OTHER_KIND_WEIGHT if j.id in other_kind else NEAR_MISS_WEIGHT
            score *= 1.0 - w * _support(int(j.observations) - 1, 4.0)
    return score


def attribute(best: Any, support: float, n_coloured: int) -> float:
    return support * _support(int(best.observations)) * (0.75 if n_coloured > 1 else 1.0)


def order(a: list[Any], b: list[Any], gap_s: float) -> float:
    return min(presence(a), presence(b)) * (1.0 if gap_s > 2.0 else 0.5)


def describe(found: list[Any]) -> float:
    return presence(found)


def frame_period(inst: Any) -> float:
    """A frame's share of an interval, estimated from the instance's own sightings."""
    spans = sum(b - a for a, b in inst.intervals)
    extra = int(inst.observations) - len(inst.intervals)
    return min(1.0, spans / extra) if extra > 0 and spans > 0 else 0.1


@lru_cache(maxsize=1)
def _table() -> dict[str, Any]:
    try:
        return json.loads(CALIBRATION_FILE.read_text())
    except (OSError, ValueError):
        return {}


def apply_table(table: dict[str, Any], raw: float, family: str | None = None) -> float:
    """``table``'s isotonic map of a raw score: the map fitted on the question's parsed family
    when the table has one (the families' raw scores are on different scales: presence tops
    out near 0.9, which and when at 1.0), else the pooled map; identity without a table. A
    score below every one the family's map was fitted on (an empty memory's "no") is outside
    what the family's calibration answers showed: the pooled map answers for it."""
    fitted = (table.get("families") or {}).get(family or "") or table
    if fitted is not table and fitted.get("raw") and raw < fitted["raw"][0]:
        fitted = table
    xs, ys = fitted.get("raw"), fitted.get("calibrated")
    if not xs or not ys:
        return round(max(0.0, min(1.0, raw)), 4)
    import numpy as np

    return round(float(np.interp(raw, xs, ys)), 4)


def calibrated(raw: float, family: str | None = None) -> float:
    """The calibration seeds' isotonic map of a raw score (identity until calibrated)."""
    return apply_table(_table(), raw, family)


def table_digest() -> str:
    """A short digest of the deployed calibration table: GAE's exam cache keys on it, since a
    refit moves which answers come back ``unknown`` and so every QoM."""
    material = json.dumps(_table(), sort_keys=True).encode()
    return hashlib.sha256(material).hexdigest()[:16]


def unknown_below() -> float:
    return float(_table().get("unknown_below", DEFAULT_UNKNOWN_BELOW))


def finalise(
    ans: ReaderAnswer, *, threshold: float | None = None, family: str | None = None
) -> tuple[ReaderAnswer, dict]:
    """Calibrate ``ans.confidence`` (``family``: the parsed question's); below the threshold,
    ``unknown`` with the best guess.

    Returns the answer to give and the best guess (its typed fields) when it was withheld.
    """
    raw = 0.0 if ans.confidence is None else float(ans.confidence)
    ans.confidence = calibrated(raw, family)
    limit = unknown_below() if threshold is None else threshold
    # calibrated 0.0 is the fit's "never right": withheld even when the calibration's threshold
    # is 0.0 (a caller's own threshold, e.g. the exam's 0.0, is applied as given)
    never_right = threshold is None and ans.confidence <= 0.0
    if ans.type == "unknown" or (ans.confidence >= limit and not never_right):
        return ans, {}
    guess = {
        "type": ans.type, "answer": ans.answer, "yes_no": ans.yes_no, "position": ans.position,
        "time": ans.time, "uav_ids": list(ans.uav_ids), "count": ans.count,
        "attribute": ans.attribute, "duration_s": ans.duration_s,
        "intervals": list(ans.intervals), "confidence": ans.confidence, "raw": round(raw, 4),
    }  # fmt: skip
    out = ReaderAnswer(
        "unknown",
        f"I am not sure enough to answer (confidence {ans.confidence:.2f}). My best guess: "
        f"{ans.answer}",
        supporting_ids=ans.supporting_ids,
        objects=ans.objects,
        confidence=ans.confidence,
        reason="low confidence",
    )
    return out, guess
