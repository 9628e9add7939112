"""Settings from the environment for a fixture wider than one test (``monkeypatch`` is per test)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import contextmanager

import pytest


@contextmanager
def settings_env(env: dict[str, str], *, unset: Iterable[str] = ()) -> Iterator[dict[str, str]]:
    """Set ``env`` and remove ``unset`` for what ``get_settings()`` reads; all restored after.

    The settings cache is cleared on entry and again once the environment is back, so neither
    this block nor what follows it sees the other's settings.
    """
    from services.config import get_settings

    try:
        with pytest.MonkeyPatch.context() as mp:
            for name in unset:
                mp.delenv(name, raising=False)
            for name, value in env.items():
                mp.setenv(name, value)
            get_settings.cache_clear()
            yield env
    finally:
        get_settings.cache_clear()
