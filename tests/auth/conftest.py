"""A real all-in-one app with auth ON, over real HTTP, and one key of every kind.

The rest of the suite runs in dev mode (``LAQA_AUTH_ENABLED=false``, set in tests/conftest.py);
here the environment turns auth on for the module, so the routes that read settings directly
(the orchestrator's) see it too. uvicorn runs in a thread of the test process to share the
session's embedding model; the database is a migrated SQLite file, Milvus a real Lite server.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
import uvicorn

from services.memory.server import free_port


@dataclass
class AuthStack:
    url: str
    data_dir: Path
    database_url: str
    keys: dict[str, str] = field(default_factory=dict)  # name -> key
    ids: dict[str, str] = field(default_factory=dict)  # name -> key id

    def client(self, key: str | None = None, *, header: str = "bearer") -> httpx.Client:
        headers = {}
        if key is not None:
            headers = (
                {"Authorization": f"Bearer {key}"} if header == "bearer" else {"X-API-Key": key}
            )
        return httpx.Client(base_url=self.url, headers=headers, timeout=120)


# The keys every test module gets: one per role, two UAVs, and one revoked admin key.
KEY_SPECS = {
    "admin": ("admin", None),
    "fleet": ("fleet", None),
    "robot": ("robot", None),
    "uav-a": ("uav", "uav-a"),
    "uav-b": ("uav", "uav-b"),
    "revoked": ("admin", None),
}


def auth_env(data_dir: Path, milvus_uri: str, **extra: str) -> dict[str, str]:
    return {
        "LAQA_AUTH_ENABLED": "true",
        "LAQA_DATA_DIR": str(data_dir),
        "LAQA_DATABASE_URL": f"sqlite:///{data_dir / 'laqa.db'}",
        "LAQA_MILVUS_URI": milvus_uri,
        "LAQA_MILVUS_COLLECTION_PREFIX": "a" + uuid.uuid4().hex[:10],
        **extra,
    }


def issue_keys(database_url: str) -> tuple[dict[str, str], dict[str, str]]:
    from services.auth import keys
    from services.db.session import make_engine, session_scope

    engine = make_engine(database_url)
    out, ids = {}, {}
    try:
        with session_scope(engine) as session:
            for name, (role, uav) in KEY_SPECS.items():
                issued = keys.create_key(session, role=role, uav_id=uav, name=f"test {name}")
                out[name], ids[name] = issued.key, issued.record["id"]
            keys.revoke_key(session, ids["revoked"])
    finally:
        engine.dispose()
    return out, ids


@pytest.fixture(scope="module")
def auth_stack(
    tmp_path_factory: pytest.TempPathFactory, milvus_server: object, embedder: object
) -> Iterator[AuthStack]:
    from api import deps
    from api.main import app
    from services.config import get_settings
    from services.db.migrate import upgrade

    data_dir = tmp_path_factory.mktemp("auth") / "data"
    data_dir.mkdir()
    mp = pytest.MonkeyPatch()
    for k, v in auth_env(data_dir, milvus_server.uri).items():  # type: ignore[attr-defined]
        mp.setenv(k, v)
    get_settings.cache_clear()
    settings = get_settings()
    assert settings.auth_enabled
    upgrade(settings.database_url)
    keys, ids = issue_keys(settings.database_url)
    app.dependency_overrides[deps.get_embedder] = lambda: embedder
    port = free_port()
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    try:
        yield AuthStack(
            url=url, data_dir=data_dir, database_url=settings.database_url, keys=keys, ids=ids
        )
    finally:
        server.should_exit = True
        thread.join(timeout=15)
        app.dependency_overrides.pop(deps.get_embedder, None)
        mp.undo()
        get_settings.cache_clear()
