"""/metrics exposes request histograms by route template, and the domain helpers' metrics."""

from __future__ import annotations

import uuid

import httpx
import pytest
from fastapi import APIRouter
from prometheus_client.parser import text_string_to_metric_families
from sqlalchemy import create_engine, text

from api.app_factory import create_app
from services.observability import metrics
from tests.observability.conftest import serve


def _samples(body: str, name: str) -> list[tuple[dict[str, str], float]]:
    out = []
    for fam in text_string_to_metric_families(body):
        for s in fam.samples:
            if s.name == name:
                out.append((s.labels, s.value))
    return out


def _value(body: str, name: str, **labels: str) -> float:
    matches = [
        v for lab, v in _samples(body, name) if all(lab.get(k) == w for k, w in labels.items())
    ]
    assert len(matches) == 1, (name, labels, matches)
    return matches[0]


def test_request_histogram_by_route_template_and_status() -> None:
    service = "t-metrics-" + uuid.uuid4().hex[:6]
    router = APIRouter(tags=["t"])

    @router.get("/items/{item_id}")
    def item(item_id: int) -> dict[str, int]:
        return {"item": item_id}

    with serve(create_app(service, [router])) as base:
        for i in range(3):
            assert httpx.get(f"{base}/items/{i}", timeout=10).status_code == 200
        assert httpx.get(f"{base}/items/not-an-int", timeout=10).status_code == 422
        assert httpx.get(f"{base}/random/{uuid.uuid4().hex}", timeout=10).status_code == 404
        resp = httpx.get(f"{base}/metrics", timeout=10)
    assert resp.status_code == 200
    assert resp.headers["content-type"].startswith("text/plain")
    body = resp.text
    route = "/items/{item_id}"
    ok = dict(service=service, method="GET", route=route, status="200")
    assert _value(body, "laqa_http_request_duration_seconds_count", **ok) == 3
    assert _value(body, "laqa_http_requests_total", **ok) == 3
    assert _value(body, "laqa_http_request_duration_seconds_sum", **ok) > 0
    inf = _value(body, "laqa_http_request_duration_seconds_bucket", le="+Inf", **ok)
    assert inf == 3
    bad = dict(service=service, method="GET", route=route, status="422")
    assert _value(body, "laqa_http_requests_total", **bad) == 1
    # Raw paths never become labels: unknown URLs fold into one series.
    assert _value(body, "laqa_http_requests_total", service=service, route="unmatched") == 1
    assert not any(
        lab.get("route") == "/items/1" for lab, _ in _samples(body, "laqa_http_requests_total")
    )
    # The in-flight gauge counts the scrape itself while it is being served.
    assert _value(body, "laqa_http_requests_in_flight", service=service) == 1


def test_domain_helpers_are_exposed() -> None:
    kind = "t_exam_" + uuid.uuid4().hex[:6]
    solver = "t_pso_" + uuid.uuid4().hex[:6]
    with metrics.track_job(kind):
        pass
    with pytest.raises(RuntimeError), metrics.track_job(kind):
        raise RuntimeError("boom")
    with metrics.track_job(kind) as outcome:
        outcome["outcome"] = "cancelled"
    metrics.observe_solver(solver, 0.003, status="ok")
    with metrics.time_solver(solver) as st:
        st["status"] = "infeasible"
    metrics.set_queue_depth("t_queue", 7)
    metrics.count_frames("stored", 5)
    body, content_type = metrics.render_latest()
    text_body = body.decode()
    assert "text/plain" in content_type
    for outcome_name in ("succeeded", "failed", "cancelled"):
        assert _value(text_body, "laqa_jobs_finished_total", kind=kind, outcome=outcome_name) == 1
        assert (
            _value(text_body, "laqa_job_duration_seconds_count", kind=kind, outcome=outcome_name)
            == 1
        )
    assert _value(text_body, "laqa_solver_duration_seconds_count", solver=solver, status="ok") == 1
    assert _value(
        text_body, "laqa_solver_duration_seconds_sum", solver=solver, status="ok"
    ) == pytest.approx(0.003)
    assert (
        _value(text_body, "laqa_solver_duration_seconds_count", solver=solver, status="infeasible")
        == 1
    )
    assert _value(text_body, "laqa_queue_depth", queue="t_queue") == 7
    assert _value(text_body, "laqa_frames_ingested_total", status="stored") >= 5


def test_jobs_table_collector(tmp_path) -> None:  # type: ignore[no-untyped-def]
    missing = metrics.JobsTableCollector(lambda: f"sqlite:///{tmp_path / 'absent.db'}", ttl_s=0)
    assert [s for fam in missing.collect() for s in fam.samples] == []
    assert not (tmp_path / "absent.db").exists()  # scraping never creates a database

    url = f"sqlite:///{tmp_path / 'jobs.db'}"
    from services.db.migrate import upgrade

    upgrade(url)
    engine = create_engine(url)
    with engine.begin() as conn:
        for i, (kind, state) in enumerate(
            [("exam", "queued"), ("exam", "queued"), ("exam", "running"), ("import", "failed")]
        ):
            conn.execute(
                text(
                    "INSERT INTO jobs (id, kind, state, progress_done, progress_total, "
                    "attempts, max_attempts, params, created_at, updated_at) VALUES "
                    "(:id, :k, :s, 0, 0, 0, 3, '{}', CURRENT_TIMESTAMP, CURRENT_TIMESTAMP)"
                ),
                {"id": f"j{i}", "k": kind, "s": state},
            )
    engine.dispose()
    got = {
        (s.labels["kind"], s.labels["state"]): s.value
        for fam in metrics.JobsTableCollector(lambda: url, ttl_s=0).collect()
        for s in fam.samples
    }
    assert got == {("exam", "queued"): 2, ("exam", "running"): 1, ("import", "failed"): 1}


def test_memory_size_collector(milvus_server, milvus_prefix) -> None:  # type: ignore[no-untyped-def]
    from services.config import Settings
    from services.memory.client import connect
    from services.memory.schemas import MemoryRecord
    from services.memory.store import MemoryStore

    s = Settings(milvus_uri=milvus_server.uri, milvus_collection_prefix=milvus_prefix)
    store = MemoryStore(connect(s), dim=4, prefix=milvus_prefix)
    store.ensure_collections()
    try:
        recs = [
            MemoryRecord(
                id=i,
                uav_id="uav-1",
                round=0,
                frame_index=i,
                time=float(i),
                x=1.0,
                y=2.0,
                z=30.0,
                roll=0.0,
                pitch=0.0,
                yaw=0.0,
                caption=f"frame {i}",
                embedding=[1.0, 0.0, 0.0, 0.0],
            )
            for i in range(1, 4)
        ]
        store.upsert("global", recs)
        collector = metrics.MemorySizeCollector(lambda: [store], ttl_s=0)
        fams = {f.name: f for f in collector.collect()}
        rows = {
            s.labels["collection"]: s.value
            for s in fams["laqa_memory_rows"].samples
            if s.labels["prefix"] == milvus_prefix
        }
        assert rows == {"global": 3, "candidate": 0}
        assert fams["laqa_memory_up"].samples[0].value == 1
        # A process that never opened a store exports no memory rows and never connects.
        quiet = {f.name: f for f in metrics.MemorySizeCollector(lambda: [], ttl_s=0).collect()}
        assert quiet["laqa_memory_rows"].samples == [] and "laqa_memory_up" not in quiet
    finally:
        store.drop_collections()
