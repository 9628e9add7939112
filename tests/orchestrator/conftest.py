"""Fixtures of the orchestrator tests: a migrated database and the orchestrator app on it."""

from __future__ import annotations

from collections.abc import Iterator

import pytest


@pytest.fixture
def migrated(db_url: str) -> str:
    from services.db.migrate import upgrade

    upgrade(db_url)
    return db_url


@pytest.fixture
def orch_app(migrated: str, monkeypatch: pytest.MonkeyPatch, tmp_path) -> Iterator[object]:
    """The orchestrator service app reading the migrated database through settings."""
    from services.config import get_settings

    monkeypatch.setenv("LAQA_DATABASE_URL", migrated)
    monkeypatch.setenv("LAQA_DATA_DIR", str(tmp_path / "data"))
    get_settings.cache_clear()
    from api.orchestrator import app

    yield app
    get_settings.cache_clear()
