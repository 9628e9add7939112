"""Detections end to end: box → ground projection, upload with a frame, `where` from them.

Real components: the simulator's own boxes (projection must invert how it draws them), the
ingestion and QA routers on real HTTP (uvicorn), SQLite migrated by Alembic, the Milvus Lite
server and the real embedding model.
"""

from __future__ import annotations

import math
import statistics

import httpx
import pytest

from services.errors import InvalidInput
from services.qa.projection import camera_intrinsics, ground_detections, project_box
from tests.qa.conftest import make_settings, serve

CAMERA = {"width": 1280, "height": 720, "fov_deg": 60.0}


def test_projection_inverts_the_simulator_boxes():
    from simulator.generate import generate_scenario

    sc = generate_scenario("town04", seed=3, frames_per_uav=60, detections=True)
    objects = {o.label: [] for o in sc.objects}
    for o in sc.objects:
        objects[o.label].append(o.position)
    errors = []
    for f in sc.frames:
        intr = camera_intrinsics(vars(sc.uav(f.uav_id).camera))
        for d in f.detections or ():
            if d.label not in objects:
                continue  # a colour confusion names a label no object has
            xy = project_box(d.bbox, f.pose, intr)[:2]  # type: ignore[arg-type]
            errors.append(min(math.dist(xy, p[:2]) for p in objects[d.label]))
    assert len(errors) >= 10
    # exact but for boxes clipped at the image edge; a colour confusion (the detector names a
    # look-alike's label) lands far from any object of that label: those are the few misses
    assert statistics.median(errors) < 0.1
    assert sum(e < 3.0 for e in errors) >= 0.8 * len(errors)


def test_projection_geometry_and_bad_cameras():
    # yaw 90°: forward is +y, right is +x; box right of centre and above it
    pos = project_box([740, 260, 780, 300], [10.0, 20.0, 100.0, 0, 0, math.pi / 2], (1280, 720, 90))
    ppm = 1280 / (2 * 100.0)
    assert pos[0] == pytest.approx(10.0 + 120 / ppm) and pos[1] == pytest.approx(20.0 + 80 / ppm)
    with pytest.raises(InvalidInput, match="camera_profile"):
        ground_detections([{"label": "car", "box": [0, 0, 4, 4]}], [0] * 6, None)
    with pytest.raises(InvalidInput, match="nadir"):
        camera_intrinsics({**CAMERA, "pitch_deg": -45})
    kept = ground_detections([{"label": "car", "position": [1, 2]}], [0] * 6, None)
    assert kept == [{"label": "car", "position": [1.0, 2.0, 0.0]}]


@pytest.fixture
def stack_url(tmp_path, milvus_server, milvus_prefix, sqlite_url, embedder):
    from api import deps
    from api.app_factory import create_app
    from api.ingestion import router as ingestion_router
    from api.qa import router as qa_router

    settings = make_settings(tmp_path, milvus_server.uri, milvus_prefix, sqlite_url)
    app = create_app("LAQA ingestion + QA (test)", [ingestion_router, qa_router])
    app.dependency_overrides[deps.get_settings] = lambda: settings
    app.dependency_overrides[deps.get_embedder] = lambda: embedder
    with serve(app) as url:
        yield url, settings
    deps.memory_store_for(settings, embedder.dim).drop_collections()


def _frame(index, x, y, caption, **kw):
    return {"index": index, "time": float(index), "pose": [x, y, 80.0, 0, 0, 0.0],
            "caption": caption, **kw}  # fmt: skip


def test_where_answers_from_uploaded_detections(stack_url):
    stack_url, _ = stack_url
    with httpx.Client(base_url=stack_url, timeout=120) as http:
        r = http.post("/uavs", json={"id": "uav-d1", "camera_profile": CAMERA})
        assert r.status_code == 201
        assert http.post("/uavs", json={"id": "uav-d2"}).status_code == 201
        # the truck sits 30 m ahead (+x at yaw 0) of the UAV, which flies at [0, 0, 80]
        half_w = 80.0 * math.tan(math.radians(30.0))
        v = 360 - 30.0 * 1280 / (2 * half_w)
        box = [620.0, v - 20, 660.0, v + 20]
        frames = [
            _frame(0, 0.0, 0.0, "A red fire truck on the road.",
                   detections=[{"label": "fire truck", "box": box, "score": 0.9}]),
            _frame(1, 1.0, 0.0, "A red fire truck at the kerb.",
                   detections=[{"label": "fire truck", "position": [30.5, 0.2]}]),
            _frame(10, 400.0, 0.0, "A blue bus near the park."),  # no neighbour in 2 s
        ]  # fmt: skip
        r = http.post("/uavs/uav-d1/frames/batch", json={"frames": frames})
        assert r.status_code == 201, r.text

        # a box needs the UAV's camera; both box and position at once is refused
        bad = [_frame(0, 0, 0, "A car.", detections=[{"label": "car", "box": [0, 0, 5, 5]}])]
        r = http.post("/uavs/uav-d2/frames/batch", json={"frames": bad})
        assert r.status_code == 422 and "camera_profile" in r.json()["error"]["message"]
        both = [{"label": "car", "box": [0, 0, 5, 5], "position": [1, 1]}]
        one = [_frame(9, 0, 0, "A car.", detections=both)]
        assert http.post("/uavs/uav-d1/frames/batch", json={"frames": one}).status_code == 422

        q = {"question": "Where is the fire truck?", "min_confidence": 0}
        body = http.post("/ask", json=q).json()
        assert body["type"] == "where", body
        assert body["position_source"] == "projected_detection"
        assert math.dist(body["position"][:2], [30.0, 0.0]) < 1.0  # on the truck, not the UAV
        dets = [d for e in body["evidence"] for d in e["detections"]]
        assert {d["label"] for d in dets} == {"fire truck"} and len(dets) == 2
        scored = [d for d in dets if d["score"] is not None]
        assert scored and scored[0]["score"] == pytest.approx(0.9)

        q = {"question": "Where is the bus?", "min_confidence": 0}
        bus = http.post("/ask", json=q).json()
        assert bus["position_source"] == "observer_pose"  # no detections: the observer's pose
        assert bus["position"][:2] == pytest.approx([400.0, 0.0])


def test_detections_survive_a_rewrite_of_the_vector(stack_url, embedder):
    """A frame's vector rewritten later (repair, retry, new membership) keeps its detections:
    they live in the SQL row, not only in the first vector write."""
    from api import deps
    from services.blobs import get_blob_store
    from services.db.session import make_engine, session_scope
    from services.ingestion import consistency
    from services.ingestion.service import IngestContext

    url, settings = stack_url
    with httpx.Client(base_url=url, timeout=120) as http:
        assert http.post("/uavs", json={"id": "uav-r1"}).status_code == 201
        det = [{"label": "fire truck", "position": [30.5, 0.2]}]
        frames = [_frame(0, 0.0, 0.0, "A red fire truck at the kerb.", detections=det)]
        r = http.post("/uavs/uav-r1/frames/batch", json={"frames": frames})
        assert r.status_code == 201, r.text
        fid = r.json()["frames"][0]["id"]
    store = deps.memory_store_for(settings, embedder.dim)
    store.delete("global", [fid])  # the vector is lost (as after a Milvus data loss)
    assert store.get("global", [fid]) == []
    ctx = IngestContext(store=store, embedder=embedder, blobs=get_blob_store(settings),
                        settings=settings)  # fmt: skip
    engine = make_engine(settings.database_url)
    try:
        with session_scope(engine) as session:
            done = consistency.repair(session, ctx)
        assert done.after.problems == 0, done.to_dict() if hasattr(done, "to_dict") else done
    finally:
        engine.dispose()
    (rec,) = store.get("global", [fid])
    assert [d["label"] for d in rec.detections] == ["fire truck"]
    assert list(rec.detections[0]["position"][:2]) == pytest.approx([30.5, 0.2])


def test_panoramic_projection_inverts_the_simulator_boxes():
    """A 360° (equirectangular) camera's boxes land on their objects (the campus fleet)."""
    from simulator.generate import generate_scenario

    sc = generate_scenario("campus", seed=3, frames_per_uav=40, detections=True)
    cams = {u.id: u.camera for u in sc.uavs}
    assert any(c.panoramic for c in cams.values())
    objects: dict[str, list[list[float]]] = {}
    for o in sc.objects:
        objects.setdefault(o.label, []).append(o.position)
    errors = []
    for f in sc.frames:
        cam = cams[f.uav_id]
        if not cam.panoramic:
            continue
        intr = camera_intrinsics(vars(cam))
        assert intr is not None and intr.projection == "equirectangular"
        for d in f.detections or ():
            xy = project_box(d.bbox, f.pose, intr)
            if d.label in objects and xy is not None:
                errors.append(min(math.dist(xy[:2], p[:2]) for p in objects[d.label]))
    assert len(errors) >= 10
    assert statistics.median(errors) < 0.1
    assert sum(e < 3.0 for e in errors) >= 0.8 * len(errors)


def test_panoramic_profiles_and_boxes_above_the_horizon():
    from services.objects.index import caption_radius_m

    pano = {"width": 1920, "height": 960, "fov_deg": 360.0, "pitch_deg": 0.0,
            "projection": "equirectangular"}  # fmt: skip
    intr = camera_intrinsics(pano)
    assert intr == (1920, 960, 360.0, "equirectangular")
    assert camera_intrinsics({"width": 1920, "height": 960, "fov_deg": 360}) == intr
    assert camera_intrinsics({**pano, "fov_deg": 180.0}) is None  # a panorama spans 360°
    pose = [5.0, -2.0, 10.0, 0.0, 0.0, math.pi / 2]
    # the centre column looks along the heading (+y here); 3/4 of the way down is 45° below
    pos = project_box([950, 710, 970, 730], pose, intr)
    assert pos == pytest.approx([5.0, 8.0, 0.0], abs=1e-3)
    with pytest.raises(InvalidInput, match="horizon"):
        ground_detections([{"label": "kite", "box": [950, 100, 970, 120]}], pose, intr)
    # a caption of a panorama places its objects in the ground disc the frame resolves
    reach = 1920 / (2 * math.pi * 8)  # 38.2 m: where a 1-m object still spans 8 px
    assert caption_radius_m(pano, 10.0) == pytest.approx(math.sqrt(reach**2 - 10.0**2))
    assert caption_radius_m(pano, 500.0) == 5.0  # above its range: the minimum
