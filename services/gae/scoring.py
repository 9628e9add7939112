"""Score_k and QoM_k (eq. qom-definition) from per-question records, and the exam's judge.

A question counts against M0 (adds to Score_k) when M0's answer is wrong *or* missing: an
unanswered question is a knowledge gap. An invalid run (malformed model output after every
retry) is neither: it is counted apart and left out of L_k, so formatting failures cannot
bias QoM_k.

The judge asks whether M0 knows the *content* of a question, not whether it can recite the
candidate's own metadata. "Which UAV sees the black car?" has the candidate's id as its key,
which M0 can never name unless it already holds that UAV's memory: judged by the key alone,
every new UAV fails every such question whatever it saw. So each answer gets a verdict:

- ``matches``: it agrees with the candidate's key (shared judge: presence, x–y within 50 m,
  a true observer, a time in the sighting window), or M0's own supporting evidence shows the
  thing within 50 m of where the candidate saw it (M0 knows it, from another observer, at
  another time, or from a pose a little farther off);
- ``other_instance``: M0's evidence shows the described thing (strongly matched: right colour)
  somewhere else, and the answer is consistent with that evidence. The question names the thing
  only by its description, so M0 answered it as asked: it knows that such a thing exists and
  where. A further instance of something M0 knows is not the knowledge gap the exam measures;
- ``wrong``: an answer that contradicts the key and is not backed by a strong sighting
  (e.g. only a colourless "car" for "the black car", or a position off M0's own evidence),
  or one whose only backing elsewhere is *unverified* sightings (``support[].verified`` false:
  lone frames the agent never corroborated, :func:`services.gae.examinee._support`). The
  examiner drops a candidate's caption errors that its neighbouring pilots refute; M0's own
  caption errors get the same standard, so a hallucinated "blue car" in M0 does not make the
  candidate's real blue car look known — even when it happens to answer a presence question
  or fall in a time window;
- ``unanswered``: no answer with evidence.

``matches`` and ``other_instance`` count as correct.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

WHEN_TOLERANCE_S = 0.0  # the examiner's windows already carry its tolerance
CORRECT_VERDICTS = frozenset({"matches", "other_instance"})


@dataclass
class QuestionRecord:
    """One exam question, M0's answer, and how it was judged."""

    uav_id: str
    position: int
    qtype: str
    question: str
    expected: dict[str, Any]
    pilot_frame_id: int | None
    answer: dict[str, Any] | None = None
    evidence: list[int] = field(default_factory=list)
    answered: bool = False
    correct: bool = False
    invalid: bool = False
    invalid_runs: int = 0
    rounds: int = 0
    latency_s: float = 0.0
    verdict: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def judge(qtype: str, expected: dict[str, Any], answer: dict[str, Any] | None) -> bool:
    """The shared judge (:func:`services.qa.scoring.judge`) on an exam answer; no answer fails.

    The examiner's time windows already carry their tolerance, so none is added here.
    """
    if not answer:
        return False
    from services.qa.scoring import judge as shared_judge

    return bool(shared_judge(qtype, expected, answer, when_tolerance_s=WHEN_TOLERANCE_S))


def _near(xy: Sequence[float] | None, point: Sequence[float] | None, radius_m: float) -> bool:
    if xy is None or point is None or len(xy) < 2 or len(point) < 2:
        return False
    d = math.hypot(float(xy[0]) - float(point[0]), float(xy[1]) - float(point[1]))
    return math.isfinite(d) and d <= radius_m


def judge_exam(qtype: str, expected: dict[str, Any], answer: dict[str, Any] | None) -> str:
    """The verdict on M0's answer (see the module docstring): ``matches``, ``other_instance``,
    ``wrong`` or ``unanswered``.

    ``answer`` is the examinee's answer dict; its ``support`` lists the supporting frames as the
    memory stored them (``xy``, ``time``, ``uav_id``) and ``match`` the agent's match grade.
    """
    from services.qa.scoring import WHERE_RADIUS_M

    if not answer:
        return "unanswered"
    seen = [s for s in answer.get("support") or [] if isinstance(s, dict)]
    place = expected.get("position")
    here = any(_near(s.get("xy"), place, WHERE_RADIUS_M) for s in seen)
    # records written before sightings carried "verified" count as verified
    support = [s for s in seen if s.get("verified", True)]
    if judge(qtype, expected, answer):
        if qtype in ("where", "which") or here or support or not seen:
            return "matches"
        # a "yes" or a time in the window that rests only on unverified sightings elsewhere
        return "wrong"
    if qtype == "yes_no" or answer.get("match") == "weak":
        return "wrong"
    if here:
        return "matches"  # M0's own sighting is where the candidate saw it
    if not support:
        return "wrong"
    # another, verified sighting of the described thing: the answer must agree with it
    if qtype == "where":
        pos = answer.get("position")
        consistent = any(_near(pos, s.get("xy"), WHERE_RADIUS_M) for s in support)
    elif qtype == "which":
        named = set(answer.get("uav_ids") or ())
        consistent = bool(named) and named <= {s.get("uav_id") for s in support}
    elif qtype == "when":
        t = answer.get("time")
        consistent = t is not None and any(
            abs(float(t) - float(s.get("time", math.inf))) <= 1e-6 for s in support
        )
    else:
        consistent = False
    return "other_instance" if consistent else "wrong"


@dataclass(frozen=True)
class UavScore:
    uav_id: str
    score: int  # Score_k: valid questions M0 failed
    questions: int  # L_k actually examined (valid runs)
    qom: float  # Score_k / L_k (0 when no valid question)
    invalid: int  # invalid runs, counted apart
    unanswered: int
    accuracy: float  # M0's accuracy on this exam: 1 - QoM_k


def score_uav(
    uav_id: str, records: Sequence[QuestionRecord], budget: int | None = None
) -> UavScore:
    """Score_k and QoM_k = Score_k / L_k; L_k is the exam's ``budget`` for the UAV (less its
    invalid runs) when given, else the questions written.

    The examiner writes fewer questions than its budget only when the pilots state fewer
    distinct things than asked: a candidate whose pilots show one new thing is not worth one
    whose pilots show ten new things, yet 1 / 1 and 10 / 10 are both QoM 1. The questions it
    could not write are things the pilots do not show, so they count as no gap.
    """
    valid = [r for r in records if not r.invalid]
    failed = sum(1 for r in valid if not r.correct)
    n = len(valid)
    invalid = len(records) - n
    denominator = max(n, budget - invalid) if budget is not None else n
    qom = failed / denominator if denominator else 0.0
    return UavScore(
        uav_id=uav_id,
        score=failed,
        questions=n,
        qom=qom,
        invalid=sum(1 for r in records if r.invalid),
        unanswered=sum(1 for r in valid if not r.answered),
        accuracy=1.0 - qom if n else 0.0,
    )
