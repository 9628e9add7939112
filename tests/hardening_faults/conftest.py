"""Real processes to break: a private PostgreSQL cluster and a uvicorn service subprocess.

The PostgreSQL server restarted here is a real ``postgres`` of the machine's installation, but a
cluster of its own (``initdb`` in a temporary directory, on a free port): restarting the shared
server at 127.0.0.1:5432 would cut the connections of every other test using it at that moment,
and a restart of this one exercises exactly the same client path (connections dropped, refused
while down, accepted again after).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from services.config import Settings
from services.memory.server import free_port, port_open
from services.stack import child_env, wait_http

REPO = Path(__file__).resolve().parents[2]
PG_USER = "postgres"  # the OS user the cluster runs as (postgres refuses to run as root)


def _pg_bin() -> Path:
    """The installed server's bin directory (``pg_config --bindir``, else Debian's layout)."""
    with contextlib.suppress(OSError, subprocess.CalledProcessError):
        out = subprocess.run(["pg_config", "--bindir"], capture_output=True, text=True, check=True)
        path = Path(out.stdout.strip())
        if (path / "initdb").exists():
            return path
    found = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"))
    if not found:
        raise RuntimeError("no PostgreSQL server installation found (initdb)")
    return found[-1].parent


@dataclass
class PrivatePostgres:
    """One PostgreSQL cluster in a temporary directory, owned by the ``postgres`` OS user."""

    root: Path
    port: int = field(default_factory=free_port)
    bindir: Path = field(default_factory=_pg_bin)

    @property
    def data(self) -> Path:
        return self.root / "data"

    def url(self, db: str = "postgres") -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/{db}"

    def _run(self, *args: str) -> None:
        cmd = [str(self.bindir / args[0]), *args[1:]]
        if os.geteuid() == 0:
            cmd = ["runuser", "-u", PG_USER, "--", *cmd]
        subprocess.run(cmd, check=True, capture_output=True, timeout=120)

    def init(self) -> PrivatePostgres:
        if os.geteuid() == 0:
            shutil.chown(self.root, PG_USER)
        self._run("initdb", "-D", str(self.data), "-A", "trust", "-U", "postgres", "--no-sync")
        return self.start()

    def start(self) -> PrivatePostgres:
        opts = f"-p {self.port} -k {self.root} -c listen_addresses=127.0.0.1 -c fsync=off"
        log = str(self.root / "postgres.log")
        self._run("pg_ctl", "-D", str(self.data), "-o", opts, "-l", log, "-w", "-t", "60", "start")
        return self

    def stop(self, mode: str = "fast") -> None:
        """``fast``: roll back and disconnect every client; ``immediate``: like a crash."""
        self._run("pg_ctl", "-D", str(self.data), "-m", mode, "-w", "-t", "60", "stop")

    @property
    def running(self) -> bool:
        return port_open("127.0.0.1", self.port)

    def create_database(self, prefix: str) -> str:
        """A new database on this cluster (``prefix`` + a random suffix); returns its URL."""
        from services.db.admin import create_database

        return create_database(self.url(), prefix=prefix)


@pytest.fixture
def private_pg() -> Iterator[PrivatePostgres]:
    root = Path(tempfile.mkdtemp(prefix="laqa-pg-"))
    pg = PrivatePostgres(root)
    try:
        pg.init()
        yield pg
    finally:
        with contextlib.suppress(Exception):
            pg.stop("immediate")
        shutil.rmtree(root, ignore_errors=True)


@dataclass
class ServiceProcess:
    """``uvicorn api.<module>:app`` as its own process, with these settings in its env."""

    settings: Settings
    module: str = "api.ingestion"
    log_path: Path | None = None
    process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.settings.port}"

    def start(self, *, timeout_s: float = 180.0) -> ServiceProcess:
        env = child_env(self.settings) | {"LAQA_AUTH_ENABLED": "false"}
        log = open(self.log_path or os.devnull, "ab")  # noqa: SIM115 - the child owns it
        cmd = [sys.executable, "-m", "uvicorn", f"{self.module}:app", "--host", "127.0.0.1"]
        cmd += ["--port", str(self.settings.port), "--log-level", "warning"]
        try:
            self.process = subprocess.Popen(  # noqa: S603
                cmd,
                cwd=REPO,
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        finally:
            log.close()
        wait_http(f"{self.url}/healthz", timeout_s=timeout_s, process=self.process)
        return self

    def stop(self) -> None:
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
        self.process = None


@pytest.fixture
def service_process() -> Iterator[list[ServiceProcess]]:
    """Collects started services and stops them at test end, failing or not."""
    started: list[ServiceProcess] = []
    yield started
    for svc in started:
        svc.stop()


def wait_until(pred: object, *, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@dataclass
class MainServer:
    """``uvicorn api.main:app`` (every router) on a migrated database, as its own process."""

    process: ServiceProcess
    engine: Any
    database: str

    @property
    def url(self) -> str:
        return self.process.url


@pytest.fixture(scope="package")
def main_server(
    tmp_path_factory: pytest.TempPathFactory, milvus_server: Any, pg_server_url: str
) -> Iterator[Callable[[str], MainServer]]:
    """``main_server("sqlite" | "postgres")``: one all-in-one server per database, started on
    first use and shared by the package's modules (hostile inputs, the PostgreSQL fuzz): each
    start loads the embedding model in the child, so sharing saves that once per database."""
    import uuid

    import sqlalchemy as sa

    from services.db.admin import create_database, drop_database
    from services.db.migrate import upgrade

    started: dict[str, MainServer] = {}
    dropped: list[str] = []

    def get(database: str) -> MainServer:
        if database in started:
            return started[database]
        root = tmp_path_factory.mktemp(f"main-{database}")
        url = f"sqlite:///{root / 'laqa.db'}"
        if database == "postgres":
            url = create_database(pg_server_url, prefix="laqa_h_")
            dropped.append(url)
        upgrade(url)
        settings = Settings(
            data_dir=root / "data",
            database_url=url,
            milvus_uri=milvus_server.uri,
            milvus_collection_prefix="t" + uuid.uuid4().hex[:12],
            port=free_port(),
        )
        svc = ServiceProcess(settings, module="api.main", log_path=root / "api.log")
        started[database] = MainServer(svc, sa.create_engine(url), database)
        svc.start()
        return started[database]

    try:
        yield get
    finally:
        for server in started.values():
            server.process.stop()
            server.engine.dispose()
        for url in dropped:
            drop_database(pg_server_url, url)


@pytest.fixture
def ingestion_app(embedder: Any) -> Iterator[Callable[[Settings], Any]]:
    """``ingestion_app(settings)``: ``api.ingestion:app`` for these settings in a thread (it
    shares the session's embedding model), migrated; an ``httpx.Client`` on it. Stopped at the
    end of the test."""
    import threading

    import httpx
    import uvicorn

    from api import deps
    from api.ingestion import app
    from services.db.migrate import upgrade

    started: list[tuple[Any, Any, Any]] = []

    def start(settings: Settings) -> httpx.Client:
        upgrade(settings.database_url)
        app.dependency_overrides[deps.get_settings] = lambda: settings
        app.dependency_overrides[deps.get_embedder] = lambda: embedder
        port = free_port()
        server = uvicorn.Server(
            uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off")
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        deadline = time.monotonic() + 30
        while not server.started:
            assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.02)
        client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=120)
        started.append((server, thread, client))
        return client

    try:
        yield start
    finally:
        for server, thread, client in started:
            client.close()
            server.should_exit = True
            thread.join(timeout=10)
        app.dependency_overrides.pop(deps.get_settings, None)
        app.dependency_overrides.pop(deps.get_embedder, None)
