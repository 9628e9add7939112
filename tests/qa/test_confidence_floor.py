"""A calibration whose threshold is 0.0 still never gives an answer it calibrates at 0.0 (the
fit's "never right", e.g. an empty memory's "no"); a caller's own threshold is applied as given."""

from __future__ import annotations

from typing import Any

import pytest

from benchmarks.qa_http import at_threshold
from services.qa import confidence
from services.qa.reader import ReaderAnswer

TABLE = {"raw": [0.0, 0.5, 1.0], "calibrated": [0.0, 0.0, 0.95], "unknown_below": 0.0}


@pytest.fixture
def zero_threshold(tmp_path: Any, monkeypatch: pytest.MonkeyPatch) -> Any:
    path = tmp_path / "calibration.json"
    path.write_text(
        '{"raw": [0.0, 0.5, 1.0], "calibrated": [0.0, 0.0, 0.95], "unknown_below": 0.0}'
    )
    monkeypatch.setattr(confidence, "CALIBRATION_FILE", path)
    confidence._table.cache_clear()
    yield
    monkeypatch.undo()
    confidence._table.cache_clear()


def _no(raw: float) -> ReaderAnswer:
    return ReaderAnswer("yes_no", "No, no bus was seen.", yes_no=False, confidence=raw)


def test_calibrated_zero_is_withheld_under_the_calibrations_zero_threshold(
    zero_threshold: Any,
) -> None:
    ans, guess = confidence.finalise(_no(0.2))
    assert ans.type == "unknown" and guess["yes_no"] is False and guess["confidence"] == 0.0
    ans, guess = confidence.finalise(_no(1.0))
    assert ans.type == "yes_no" and guess == {}


def test_a_callers_own_zero_threshold_answers_everything(zero_threshold: Any) -> None:
    ans, guess = confidence.finalise(_no(0.2), threshold=0.0)
    assert ans.type == "yes_no" and guess == {}


def test_rescoring_withholds_calibrated_zero_as_the_service_does() -> None:
    rows = [
        {"type": "unknown", "withheld": True, "raw": raw, "question": None,
         "would_be_correct": ok, "correct": False}
        for raw, ok in [(0.2, False), (1.0, True)]
    ]  # fmt: skip
    out = at_threshold(rows, TABLE)
    assert [r["type"] for r in out] == ["unknown", "answered"]
