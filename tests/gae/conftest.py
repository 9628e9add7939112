from __future__ import annotations

import pytest

from services.config import Settings
from tests.gae.world import World, standard_world


@pytest.fixture
def world(settings: Settings, embedder: object) -> World:
    return standard_world(settings, embedder)
