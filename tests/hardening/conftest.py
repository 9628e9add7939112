"""One live all-in-one stack for the hardening tests: every router, real HTTP, real stores.

A fresh app from ``create_app`` with every service router (the same routers ``api.main``
mounts) under uvicorn on a free loopback port, in a thread of the test process so it shares the
session's embedding model. SQLite is a tmp file migrated by Alembic, Milvus is the session's
Milvus Lite server under a unique prefix. Settings reach the app as ``LAQA_*`` environment
variables (the orchestrator reads ``get_settings()`` directly, not through a dependency);
``LAQA_PORT`` is the app's own port, so the orchestrator's service calls land on it. Auth is
off (``LAQA_AUTH_ENABLED=false``): these tests are about idempotency and limits, and the
credential headers they send only scope idempotency records.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import sqlalchemy as sa
import uvicorn

from services.memory.server import free_port
from tests.envutil import settings_env

MAX_REQUEST_BYTES = 2_000_000  # small, so the body-limit case needs no 256 MiB upload


@dataclass
class Live:
    url: str
    client: httpx.Client
    settings: Any
    engine: sa.Engine

    def count(self, table: str, where: str = "", **params: Any) -> int:
        sql = f"SELECT COUNT(*) FROM {table}" + (f" WHERE {where}" if where else "")
        with self.engine.connect() as conn:
            return int(conn.execute(sa.text(sql), params).scalar_one())

    def execute(self, sql: str, **params: Any) -> None:
        with self.engine.begin() as conn:
            conn.execute(sa.text(sql), params)


def serve(app: Any, port: int) -> tuple[uvicorn.Server, threading.Thread]:
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off")
    )
    thread = threading.Thread(target=server.run, name="uvicorn-hardening", daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError(f"uvicorn did not start on port {port}")
        time.sleep(0.02)
    return server, thread


@pytest.fixture(scope="package")
def stack_env(tmp_path_factory: pytest.TempPathFactory, milvus_server: Any) -> Iterator[dict]:

    root: Path = tmp_path_factory.mktemp("hardening")
    env = {
        "LAQA_DATA_DIR": str(root / "data"),
        "LAQA_MILVUS_URI": milvus_server.uri,
        "LAQA_MILVUS_COLLECTION_PREFIX": "t" + uuid.uuid4().hex[:12],
        "LAQA_PORT": str(free_port()),
        "LAQA_AUTH_ENABLED": "false",
        "LAQA_HTTP_RETRIES": "1",
        "LAQA_MAX_REQUEST_BYTES": str(MAX_REQUEST_BYTES),
        "LAQA_MAX_IMAGE_BYTES": "100000",
        "LAQA_MAX_BATCH_FRAMES": "20",
        "LAQA_MAX_QUESTION_CHARS": "200",
        "LAQA_MAX_UAVS": "30",
    }
    with settings_env(env, unset=("LAQA_CONFIG_FILE", "LAQA_DATABASE_URL")):
        yield env


@pytest.fixture(scope="package")
def live(stack_env: dict, embedder: Any) -> Iterator[Live]:
    import api.main
    from api import deps
    from api.app_factory import create_app
    from services.config import get_settings
    from services.db.migrate import upgrade
    from services.db.session import make_engine

    settings = get_settings()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    upgrade(settings.database_url)
    app = create_app("LAQA hardening", api.main._routers())
    app.dependency_overrides[deps.get_embedder] = lambda: embedder
    server, thread = serve(app, settings.port)
    engine = make_engine(settings.database_url)
    client = httpx.Client(base_url=f"http://127.0.0.1:{settings.port}", timeout=60)
    try:
        yield Live(f"http://127.0.0.1:{settings.port}", client, settings, engine)
    finally:
        client.close()
        server.should_exit = True
        thread.join(timeout=10)
        engine.dispose()
