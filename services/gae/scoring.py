"""Score_k and QoM_k (eq. qom-definition) from per-question records.

A question counts against M0 (adds to Score_k) when M0's answer is wrong *or* missing: an
unanswered question is a knowledge gap. An invalid run (malformed model output after every
retry) is neither: it is counted apart and left out of L_k, so formatting failures cannot
bias QoM_k.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

WHEN_TOLERANCE_S = 0.0  # the examiner's windows already carry its tolerance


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


@dataclass(frozen=True)
class UavScore:
    uav_id: str
    score: int  # Score_k: valid questions M0 failed
    questions: int  # L_k actually examined (valid runs)
    qom: float  # Score_k / L_k (0 when no valid question)
    invalid: int  # invalid runs, counted apart
    unanswered: int
    accuracy: float  # M0's accuracy on this exam: 1 - QoM_k


def score_uav(uav_id: str, records: Sequence[QuestionRecord]) -> UavScore:
    valid = [r for r in records if not r.invalid]
    failed = sum(1 for r in valid if not r.correct)
    n = len(valid)
    qom = failed / n if n else 0.0
    return UavScore(
        uav_id=uav_id,
        score=failed,
        questions=n,
        qom=qom,
        invalid=sum(1 for r in records if r.invalid),
        unanswered=sum(1 for r in valid if not r.answered),
        accuracy=1.0 - qom if n else 0.0,
    )
