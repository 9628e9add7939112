"""GAE's exam cache key: equal inputs give equal keys; a QA recalibration gives a new key (its
threshold moves which exam answers come back ``unknown``, so a cached exam would be stale)."""

from __future__ import annotations

from typing import Any

import pytest

from services.config import Settings
from services.gae.service import exam_cache_key
from services.qa import confidence


def _key(settings: Settings) -> str:
    return exam_cache_key(
        pilot_hashes={"u1": "abc"},
        budget={"u1": 5},
        memory_version=3,
        m0_rows=120,
        params={"seed": 0, "examiner": "extractive", "backend": "extractive"},
        settings=settings,
    )


def test_the_key_follows_the_calibration_table(
    tmp_path: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    settings = Settings(data_dir=tmp_path)
    before = _key(settings)
    assert _key(settings) == before
    refit = tmp_path / "calibration.json"
    refit.write_text('{"raw": [0.0, 1.0], "calibrated": [0.0, 0.9], "unknown_below": 0.8}')
    monkeypatch.setattr(confidence, "CALIBRATION_FILE", refit)
    confidence._table.cache_clear()
    try:
        assert _key(settings) != before
    finally:
        monkeypatch.undo()
        confidence._table.cache_clear()
    assert _key(settings) == before
