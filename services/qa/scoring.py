"""The one judge of answers, shared by the simulator's question sets, GAE exams and benchmarks.

OpenMAMS-style metrics (docs/architecture.md "Judging answers"): presence exact; ``where`` right
when the predicted x–y is within 50 m of the object; ``which`` right when the predicted UAV set is
non-empty and every predicted UAV really saw the object; ``when`` right when the predicted time
falls in one of the object's sighting windows, widened by a tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

WHERE_RADIUS_M = 50.0
WHEN_TOLERANCE_S = 5.0
QUESTION_TYPES = ("yes_no", "where", "which", "when")


def _get(pred: Any, name: str) -> Any:
    if isinstance(pred, Mapping):
        return pred.get(name)
    return getattr(pred, name, None)


def position_error_m(predicted: Sequence[float] | None, expected: Sequence[float] | None) -> float:
    """x–y distance in metres; ``inf`` when either position is missing or not finite."""
    if predicted is None or expected is None or len(predicted) < 2 or len(expected) < 2:
        return math.inf
    dx = float(predicted[0]) - float(expected[0])
    dy = float(predicted[1]) - float(expected[1])
    err = math.hypot(dx, dy)
    return err if math.isfinite(err) else math.inf


def judge(
    qtype: str,
    expected: Mapping[str, Any],
    predicted: Any,
    *,
    where_radius_m: float = WHERE_RADIUS_M,
    when_tolerance_s: float = WHEN_TOLERANCE_S,
) -> bool:
    """Whether ``predicted`` (an /ask response dict or an answer object) answers correctly.

    ``expected`` is a question row's ``expected``: ``yes_no``, ``position`` [x, y(, z)],
    ``uav_ids`` (the true observers), ``time_windows`` [[t0, t1], ...]. For an object that is not
    in the scene (``yes_no`` false, no position / observers) the right where/which/when answer
    is no position / no UAV / no time.
    """
    if qtype == "yes_no":
        want = expected.get("yes_no")
        got = _get(predicted, "yes_no")
        return got is not None and want is not None and bool(got) == bool(want)
    if qtype == "where":
        want_pos = expected.get("position")
        got_pos = _get(predicted, "position")
        if want_pos is None:
            return got_pos is None
        return position_error_m(got_pos, want_pos) <= where_radius_m
    if qtype == "which":
        observers = set(expected.get("uav_ids") or ())
        got = set(_get(predicted, "uav_ids") or ())
        if not observers:
            return not got
        return bool(got) and got <= observers
    if qtype == "when":
        windows = expected.get("time_windows") or []
        got_t = _get(predicted, "time")
        if not windows:
            return got_t is None
        if got_t is None or not math.isfinite(float(got_t)):
            return False
        t = float(got_t)
        return any(
            float(t0) - when_tolerance_s <= t <= float(t1) + when_tolerance_s for t0, t1 in windows
        )
    raise ValueError(f"unknown question type {qtype!r}; expected one of {QUESTION_TYPES}")


@dataclass
class TypeScore:
    """Correct / total per question type, plus the where-position errors (metres)."""

    n: int = 0
    correct: int = 0

    @property
    def accuracy(self) -> float:
        return self.correct / self.n if self.n else float("nan")


def accuracy_by_type(results: Iterable[tuple[str, bool]]) -> dict[str, TypeScore]:
    """Per-type and ``"all"`` accuracy from ``(question type, correct)`` pairs."""
    out: dict[str, TypeScore] = {}
    for qtype, ok in results:
        for key in (qtype, "all"):
            score = out.setdefault(key, TypeScore())
            score.n += 1
            score.correct += int(bool(ok))
    return out


def summarize(scores: Mapping[str, TypeScore]) -> dict[str, dict[str, float]]:
    """JSON-friendly view of :func:`accuracy_by_type`."""
    return {k: {"n": v.n, "correct": v.correct, "accuracy": v.accuracy} for k, v in scores.items()}
