"""The dashboard's JSON, page and thumbnails over real HTTP against ``api.main:app``; the views
degrade to empty sections on a database without LAQA's tables (SQLite and PostgreSQL)."""

from __future__ import annotations

import io

import httpx
import pytest
from sqlalchemy.orm import Session

from services.db.session import make_engine
from services.observability import dashboard as views
from tests.dashboard.conftest import Seeded, seed


def test_page_is_served_offline(seeded_stack: Seeded) -> None:
    resp = httpx.get(seeded_stack.url + "/dashboard", timeout=10)
    assert resp.status_code == 200
    assert resp.headers["content-type"].startswith("text/html")
    html = resp.text
    assert "<canvas" in html and "/dashboard/api/state" in html
    assert "http://" not in html and "https://" not in html  # no CDN: works air-gapped


def test_state_has_the_latest_round_with_uavs_routes_power_and_qom(seeded_stack: Seeded) -> None:
    state = httpx.get(seeded_stack.url + "/dashboard/api/state", timeout=10).json()
    rnd = state["round"]
    assert rnd["id"] == seeded_stack.round_id and rnd["state"] == "uploading"
    by_id = {u["uav_id"]: u for u in rnd["uavs"]}
    assert set(by_id) == {"uav-a", "uav-b", "uav-c"}
    assert [u["uav_id"] for u in rnd["uavs"] if u["selected"]] == ["uav-a", "uav-b"]
    assert by_id["uav-b"]["power_w"] == pytest.approx(0.18)
    assert by_id["uav-c"]["qom"] == pytest.approx(0.22)
    route = by_id["uav-a"]["route"]
    assert len(route) == 12 and route[0][:2] == [0.0, 0.0] and route[-1][2] == 110.0
    assert [e["to"] for e in rnd["events"]] == ["examining", "uploading"]
    assert [r["id"] for r in state["rounds"]] == [seeded_stack.round_id, seeded_stack.round_id - 1]
    assert state["overview"]["uavs"] == 3
    assert state["overview"]["frames"] == {"stored": 36}
    assert state["overview"]["jobs"] == {"succeeded": 1, "running": 1, "queued": 1}


def test_asks_newest_first_with_thumbnails_only_where_images_exist(seeded_stack: Seeded) -> None:
    asks = httpx.get(seeded_stack.url + "/dashboard/api/asks?limit=5", timeout=10).json()
    assert [a["id"] for a in asks] == ["ask-new", "ask-old"]
    ev = {e["memory_id"]: e for e in asks[0]["evidence"]}
    assert asks[0]["question"] == seeded_stack.question and asks[0]["answer"] == seeded_stack.answer
    thumb = ev[seeded_stack.frame_with_image]["thumbnail_url"]
    assert thumb == f"/dashboard/api/frames/{seeded_stack.frame_with_image}/thumbnail"
    assert ev[seeded_stack.frame_without_image]["thumbnail_url"] is None
    img = httpx.get(seeded_stack.url + thumb + "?size=64", timeout=10)
    assert img.status_code == 200 and img.headers["content-type"] == "image/jpeg"
    from PIL import Image

    pic = Image.open(io.BytesIO(img.content))
    assert max(pic.size) == 64 and pic.size == (64, 40)  # aspect kept from 320x200


def test_jobs_with_progress(seeded_stack: Seeded) -> None:
    jobs = httpx.get(seeded_stack.url + "/dashboard/api/jobs", timeout=10).json()
    assert [j["state"] for j in jobs] == ["queued", "running", "succeeded"]  # newest update first
    assert jobs[1]["progress"] == {"done": 12, "total": 30}


def test_errors_have_the_one_shape(seeded_stack: Seeded) -> None:
    base = seeded_stack.url
    missing = httpx.get(f"{base}/dashboard/api/rounds/999", timeout=10)
    assert missing.status_code == 404 and "round_id" in missing.json()["error"]["message"]
    noimg = httpx.get(
        f"{base}/dashboard/api/frames/{seeded_stack.frame_without_image}/thumbnail", timeout=10
    )
    assert noimg.status_code == 404 and "frame_id" in noimg.json()["error"]["message"]
    bad = httpx.get(f"{base}/dashboard/api/asks?limit=0", timeout=10)
    assert bad.status_code == 422 and "limit" in bad.json()["error"]["message"]
    old = httpx.get(f"{base}/dashboard/api/rounds/{seeded_stack.round_id - 1}", timeout=10).json()
    assert old["round"]["state"] == "closed"
    # Without round_uavs rows the registered UAVs are listed as non-selected candidates.
    assert {u["uav_id"] for u in old["round"]["uavs"]} == {"uav-a", "uav-b", "uav-c"}
    assert not any(u["selected"] for u in old["round"]["uavs"])


def test_dashboard_is_not_in_the_openapi_spec(seeded_stack: Seeded) -> None:
    spec = httpx.get(seeded_stack.url + "/openapi.json", timeout=10).json()
    assert not [p for p in spec["paths"] if p.startswith("/dashboard")]
    assert "/metrics" not in spec["paths"]


def test_views_degrade_on_an_empty_database(db_url: str) -> None:
    engine = make_engine(db_url)
    try:
        with Session(engine) as s:
            assert views.round_view(s) is None
            assert views.recent_asks(s) == [] and views.recent_jobs(s) == []
            assert views.list_rounds(s) == []
            ov = views.overview(s)
            assert ov["frames"] == {} and ov["jobs"] == {} and ov["uavs"] is None
    finally:
        engine.dispose()


def test_views_on_seeded_postgres(pg_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    ids = seed(pg_url, tmp_path / "blobs")
    engine = make_engine(pg_url)
    try:
        with Session(engine) as s:
            rnd = views.round_view(s)
            assert rnd is not None and rnd["id"] == 7 and len(rnd["uavs"]) == 3
            asks = views.recent_asks(s, limit=1)
            assert asks[0]["question"].startswith("Is there a red fire truck")
            assert asks[0]["evidence"][0]["thumbnail_url"].endswith(
                f"/{ids['with_image']}/thumbnail"
            )
    finally:
        engine.dispose()


def test_thumbnail_rejects_non_images() -> None:
    with pytest.raises(ValueError, match="not a readable image"):
        views.make_thumbnail(b"definitely not a png")
