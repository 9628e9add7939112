"""A real ingestion app on real HTTP: uvicorn on a free port in a thread of the test process.

In-process uvicorn shares the session's embedding model (loading it per test would dominate the
run time); everything else is real: SQLite file migrated by Alembic, Milvus Lite server, blobs.
"""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import httpx
import pytest
import uvicorn

from services.config import Settings
from services.db.migrate import upgrade
from services.memory.server import free_port


def png_bytes(seed: int = 0, size: int = 16) -> bytes:
    import numpy as np
    from PIL import Image

    pixels = np.random.default_rng(seed).integers(0, 256, (size, size, 3), dtype=np.uint8)
    img = Image.fromarray(pixels, "RGB")
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


@dataclass
class Live:
    url: str
    client: httpx.Client
    settings: Settings


@pytest.fixture
def start_app(embedder: object) -> Iterator[Callable[[Settings], Live]]:
    """Start ``api.ingestion:app`` for given settings; stopped at test end."""
    from api import deps
    from api.ingestion import app

    started: list[tuple[uvicorn.Server, threading.Thread, httpx.Client]] = []

    def start(settings: Settings) -> Live:
        upgrade(settings.database_url)
        app.dependency_overrides[deps.get_settings] = lambda: settings
        app.dependency_overrides[deps.get_embedder] = lambda: embedder
        port = free_port()
        server = uvicorn.Server(
            uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off")
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        deadline = time.monotonic() + 20
        while not server.started:
            assert time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.02)
        client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60)
        started.append((server, thread, client))
        return Live(f"http://127.0.0.1:{port}", client, settings)

    yield start
    for server, thread, client in started:
        client.close()
        server.should_exit = True
        thread.join(timeout=10)
    app.dependency_overrides.clear()


@pytest.fixture
def live(start_app: Callable[[Settings], Live], settings: Settings) -> Live:
    return start_app(settings)
