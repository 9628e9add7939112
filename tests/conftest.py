"""Shared fixtures: real Milvus Lite server, real PostgreSQL / SQLite, the real embedding model.

Domain-specific fixtures live in ``tests/<domain>/conftest.py``.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
# The suite was written without auth: dev mode unless a test enables it (tests/auth does).
os.environ.setdefault("LAQA_AUTH_ENABLED", "false")
# Bench runs in tests keep caption vectors in-process only: a cache in ~/.cache outlives the run,
# is shared by concurrent suites and would let a test pass on vectors an earlier run left.
os.environ.setdefault("LAQA_BENCH_EMBEDDING_CACHE", "off")

# one session instance of each real-model fixture for every folder (tests/llm, tests/qa)
pytest_plugins = ["tests.llm.serve"]

PG_ADMIN_URL = os.environ.get(
    "LAQA_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)


@pytest.fixture(autouse=True)
def _laqa_environment_restored() -> Iterator[None]:
    """Every test ends with the ``LAQA_*`` environment it started with.

    CLI commands invoked in-process (``CliRunner``) export the data dir's settings into
    ``os.environ`` as a real ``laqa`` process does; without this, they would leak into every later
    test and into the stacks those start as subprocesses.
    """
    saved = {k: v for k, v in os.environ.items() if k.startswith("LAQA_")}
    yield
    now = {k: v for k, v in os.environ.items() if k.startswith("LAQA_")}
    if now != saved:
        for k in now.keys() - saved.keys():
            del os.environ[k]
        os.environ.update(saved)
        from services.config import get_settings

        get_settings.cache_clear()


@pytest.fixture(scope="session")
def milvus_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    """One real ``milvus-lite server`` process for the whole test session, on a free port."""
    from services.memory.server import MilvusLiteServer, free_port

    data_dir = tmp_path_factory.mktemp("milvus")
    server = MilvusLiteServer(data_dir=data_dir, port=free_port())
    server.start(log_path=data_dir.parent / "milvus.log")
    yield server
    server.stop()


@pytest.fixture
def milvus_prefix() -> str:
    """A collection prefix unique to one test, so tests sharing the server never collide."""
    return "t" + uuid.uuid4().hex[:12]


@pytest.fixture(scope="session")
def embedder() -> object:
    """The real default sentence-transformers model, loaded once."""
    from services.embedding import Embedder

    return Embedder()


@pytest.fixture(scope="session")
def pg_server_url() -> str:
    """The admin URL of the real PostgreSQL server; skips nothing: CI starts the server."""
    return PG_ADMIN_URL


@pytest.fixture
def pg_url(pg_server_url: str) -> Iterator[str]:
    """A fresh, empty PostgreSQL database for one test, dropped afterwards."""
    from services.db.admin import create_database, drop_database

    url = create_database(pg_server_url, prefix="laqa_t_")
    try:
        yield url
    finally:
        drop_database(pg_server_url, url)


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'laqa.db'}"


@pytest.fixture(params=["sqlite", "postgres"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """Runs a test twice: once on a SQLite file, once on a fresh PostgreSQL database."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'laqa.db'}"
    return request.getfixturevalue("pg_url")


@pytest.fixture
def settings(tmp_path: Path, milvus_server: object, milvus_prefix: str) -> object:
    """Settings for an isolated embedded stack under tmp_path, on the shared Milvus server."""
    from services.config import Settings

    return Settings(
        data_dir=tmp_path / "data",
        milvus_uri=milvus_server.uri,  # type: ignore[attr-defined]
        milvus_collection_prefix=milvus_prefix,
    )
