"""The real services on real HTTP for the API-contract tests.

One embedded stack for the whole folder: a tmp data directory (SQLite migrated by Alembic, blobs,
SQLite Celery broker), the session's Milvus Lite server under a unique collection prefix, the
all-in-one app ``api.main:app`` and every per-service app ``api.<name>:app``, each under uvicorn
on its own free loopback port. The apps run in threads of the test process so they share the one
loaded embedding model (loading it per app would dominate the run time) and so a 5xx shows its
traceback in the test output; the HTTP between client and server is real.

Settings reach the apps the way they reach a deployed service: ``LAQA_*`` environment variables
read by ``get_settings()`` (cache cleared on entry and exit). ``LAQA_PORT`` is the all-in-one
app's port, so the orchestrator's calls to the other services (``*_url`` default to it) land on
a live app. A Celery worker (subprocess) is started only by tests that need exams to finish.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn

from services.memory.server import free_port
from tests.envutil import settings_env

REPO = Path(__file__).resolve().parents[2]
SERVICES = ("ingestion", "qa", "allocation", "gae", "orchestrator", "dashboard")


@dataclass
class LiveApp:
    """One app served by uvicorn in a daemon thread."""

    name: str
    url: str
    app: Any
    server: uvicorn.Server
    thread: threading.Thread

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)


@dataclass
class Stack:
    """The live stack the contract tests talk to."""

    settings: Any
    main: LiveApp
    services: dict[str, LiveApp] = field(default_factory=dict)

    @property
    def url(self) -> str:
        return self.main.url


def serve(name: str, app: Any, port: int) -> LiveApp:
    """Start ``app`` under uvicorn on ``127.0.0.1:port`` and wait until it accepts requests."""
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name=f"uvicorn-{name}", daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError(f"uvicorn for {name} did not start on port {port}")
        time.sleep(0.02)
    return LiveApp(name, f"http://127.0.0.1:{port}", app, server, thread)


def service_modules() -> dict[str, Any]:
    """The service modules that exist in this checkout (a service not built yet is skipped)."""
    out = {}
    for name in SERVICES:
        try:
            out[name] = importlib.import_module(f"api.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"api.{name}":
                raise
    return out


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread() -> None:
    """Single-query embeddings on a shared 2-core box: one thread is much faster under load."""
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="package")
def stack_env(
    tmp_path_factory: pytest.TempPathFactory, milvus_server: Any
) -> Iterator[dict[str, str]]:
    """``LAQA_*`` variables of a private embedded stack, set for the whole folder."""

    root = tmp_path_factory.mktemp("contract")
    env = {
        "LAQA_DATA_DIR": str(root / "data"),
        "LAQA_MILVUS_URI": milvus_server.uri,
        "LAQA_MILVUS_COLLECTION_PREFIX": "t" + uuid.uuid4().hex[:12],
        "LAQA_PORT": str(free_port()),
        "LAQA_HTTP_RETRIES": "1",
        "LAQA_HTTP_TIMEOUT_S": "30",
    }
    with settings_env(env, unset=("LAQA_CONFIG_FILE", "LAQA_CORS_ORIGINS")):
        yield env


@pytest.fixture(scope="package")
def stack(stack_env: dict[str, str], embedder: Any) -> Iterator[Stack]:
    """All-in-one app on ``LAQA_PORT`` plus every per-service app on its own port."""
    from services.config import get_settings
    from services.db.migrate import upgrade

    settings = get_settings()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    upgrade(settings.database_url)
    import api.main

    live = Stack(settings, serve("main", api.main.app, settings.port))
    try:
        for name, module in service_modules().items():
            live.services[name] = serve(name, module.app, free_port())
        yield live
    finally:
        for app in [*live.services.values(), live.main]:
            app.stop()


@pytest.fixture(scope="package")
def client(stack: Stack) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=stack.url, timeout=60) as c:
        yield c


@pytest.fixture(scope="package")
def worker(stack: Stack, stack_env: dict[str, str]) -> Iterator[subprocess.Popen[bytes]]:
    """A real Celery worker (solo pool) on the stack's SQLite broker, for exams that must run."""
    from workers.celery_app import gae_queue

    env = {**os.environ, **stack_env, "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1"}
    env["PYTHONUNBUFFERED"] = "1"
    log = open(Path(stack_env["LAQA_DATA_DIR"]).parent / "worker.log", "ab")  # noqa: SIM115
    cmd = [sys.executable, "-m", "celery", "-A", "workers.celery_app:celery_app", "worker"]
    cmd += ["--pool", "solo", "-Q", gae_queue(), "--loglevel", "WARNING"]
    cmd += ["--without-heartbeat", "--without-gossip", "--without-mingle"]
    proc = subprocess.Popen(  # noqa: S603
        cmd, env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )
    try:
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        log.close()


def register_uav(client: httpx.Client, uav_id: str, timeout_s: float = 10.0) -> None:
    """``POST /uavs``, then wait until the UAV is readable: the 201 can arrive before the
    commit (see ``test_read_your_writes.py``), and uploads for an unseen UAV are 404s."""
    r = client.post("/uavs", json={"id": uav_id})
    assert r.status_code in (200, 201), r.text
    deadline = time.monotonic() + timeout_s
    while client.get(f"/uavs/{uav_id}").status_code != 200:
        assert time.monotonic() < deadline, f"{uav_id} never became readable"
        time.sleep(0.05)
