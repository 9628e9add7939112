from __future__ import annotations

import pytest

from services.config import Settings
from tests.gae.world import World, standard_world


@pytest.fixture
def world(settings: Settings, embedder: object) -> World:
    return standard_world(settings, embedder)


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread() -> None:
    """Single-query embeddings on a shared 2-core box: 1 thread is ~15x faster than 2 under load."""
    import torch

    torch.set_num_threads(1)
