"""/readyz: 200 when every declared dependency answers, 503 naming the failing ones when not —
against a real Milvus Lite server that gets stopped, real PostgreSQL / SQLite, real Redis."""

from __future__ import annotations

from typing import Annotated

import httpx
import pytest
from fastapi import APIRouter, Depends

from api.app_factory import create_app, inferred_readiness_checks
from api.deps import MemoryStoreDep, SessionDep
from services.memory.server import MilvusLiteServer, free_port
from services.observability.readiness import (
    broker_check,
    database_check,
    http_check,
    milvus_check,
    run_checks,
)
from tests.observability.conftest import serve


def _readyz(base: str) -> httpx.Response:
    return httpx.get(base + "/readyz", timeout=30)


def test_readyz_follows_a_milvus_server_that_stops(tmp_path, sqlite_url) -> None:  # type: ignore[no-untyped-def]
    from services.db.migrate import upgrade

    upgrade(sqlite_url)
    server = MilvusLiteServer(data_dir=tmp_path / "milvus", port=free_port())
    server.start(log_path=tmp_path / "milvus.log")
    try:
        app = create_app(
            "t-ready-milvus",
            [],
            readiness_checks=[database_check(sqlite_url), milvus_check(server.uri, timeout_s=2)],
        )
        with serve(app) as base:
            up = _readyz(base)
            assert up.status_code == 200, up.text
            body = up.json()
            assert body["status"] == "ready"
            assert {c["name"]: c["ok"] for c in body["checks"]} == {
                "database": True,
                "milvus": True,
            }

            server.stop()
            down = _readyz(base)
            assert down.status_code == 503
            err = down.json()["error"]
            assert err["code"] == "backend_unavailable"
            assert "milvus" in err["message"] and "database" not in err["message"]
            checks = {c["name"]: c for c in err["details"]["checks"]}
            assert checks["milvus"]["ok"] is False and checks["database"]["ok"] is True
            assert server.uri.split("//")[1] in checks["milvus"]["detail"]
            # Liveness is not readiness: the process itself is fine.
            assert httpx.get(base + "/healthz", timeout=10).status_code == 200
    finally:
        server.stop()


def test_readyz_database_up_and_unreachable(pg_url: str) -> None:
    dead_pg = f"postgresql+psycopg://postgres@127.0.0.1:{free_port()}/laqa"
    with serve(create_app("t-ready-db-up", [], readiness_checks=[database_check(pg_url)])) as base:
        assert _readyz(base).status_code == 200
    with serve(
        create_app("t-ready-db-down", [], readiness_checks=[database_check(dead_pg)])
    ) as base:
        resp = _readyz(base)
        assert resp.status_code == 503
        assert "database" in resp.json()["error"]["message"]


def test_missing_sqlite_file_is_not_ready_and_is_not_created(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "never.db"
    name, ok, detail = database_check(f"sqlite:///{path}")()
    assert (name, ok) == ("database", False) and "does not exist" in detail
    assert not path.exists()


@pytest.mark.redis
def test_broker_checks_real_redis_and_a_dead_port(tmp_path) -> None:  # type: ignore[no-untyped-def]
    assert broker_check("redis://127.0.0.1:6379/0")()[1] is True
    name, ok, detail = broker_check(f"redis://127.0.0.1:{free_port()}/0", timeout_s=1)()
    assert (name, ok) == ("broker", False) and "redis://127.0.0.1" in detail
    assert broker_check(f"sqla+sqlite:///{tmp_path / 'broker.db'}")()[1] is True


def test_failing_and_hanging_checks_are_bounded_and_named() -> None:
    import time

    def hangs() -> tuple[str, bool, str]:
        time.sleep(30)
        return "slow", True, ""

    def crashes() -> tuple[str, bool, str]:
        raise RuntimeError("password=hunter2 rejected")

    start = time.monotonic()
    results = run_checks([hangs, crashes, lambda: ("fine", True, "ok")], timeout_s=0.5)
    assert time.monotonic() - start < 5
    by_name = {r["name"]: r for r in results}
    assert by_name["hangs"]["ok"] is False and "timed out" in by_name["hangs"]["detail"]
    assert by_name["crashes"]["ok"] is False and "hunter2" not in by_name["crashes"]["detail"]
    assert by_name["fine"]["ok"] is True


def test_http_check_against_a_live_service() -> None:
    with serve(create_app("t-ready-http", [])) as base:
        assert http_check("model", base + "/healthz")()[1] is True
    assert (
        http_check("model", f"http://127.0.0.1:{free_port()}/v1/models", timeout_s=1)()[1] is False
    )


def test_no_checks_means_ready_and_a_router_readyz_is_kept() -> None:
    router = APIRouter(tags=["t"])

    @router.get("/readyz")
    def own_readyz() -> dict[str, str]:
        return {"status": "mine"}

    with serve(
        create_app("t-ready-own", [router], readiness_checks=[lambda: ("x", False, "")])
    ) as base:
        assert _readyz(base).json() == {"status": "mine"}
    with serve(create_app("t-ready-none", [])) as base:
        resp = _readyz(base)
        assert resp.status_code == 200 and resp.json() == {"status": "ready", "checks": []}


def get_enqueue() -> object:
    return None


EnqueueDep = Annotated[object, Depends(get_enqueue)]


def test_checks_are_inferred_from_route_dependencies() -> None:
    """Services that declare nothing still check what their routes use."""
    router = APIRouter(tags=["qa"])

    @router.get("/uses")
    def uses(session: SessionDep, store: MemoryStoreDep) -> dict[str, str]:
        return {}

    jobs = APIRouter(tags=["t"])

    @jobs.post("/jobs")
    def enqueue(q: EnqueueDep) -> dict[str, str]:
        return {}

    names = [c.__name__ for c in inferred_readiness_checks(create_app("t-infer", [router, jobs]))]
    assert names == ["database", "milvus", "broker", "llm_backend"]
    assert inferred_readiness_checks(create_app("t-infer-none", [])) == []
