"""Hygiene (issue 6 part 7): no path traversal through blob names, uploaded file names or
scenario paths; CORS closed by default and open only to the configured origins.

Traversal is checked where it would land: after each hostile request no file exists outside
the blob root, every file under it is named by a sha256, and the hostile bytes are readable
back only through the frame they belong to.
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Any

import httpx
import pytest

from services.blobs import FileBlobStore, sha256_hex
from services.errors import NotFound
from tests.api_contract.conftest import register_uav, serve
from tests.ingestion.conftest import png_bytes

HOSTILE_NAMES = [
    "../../etc/passwd",
    "../" + "a" * 64,
    "a" * 64 + "/../../x",
    "/etc/passwd",
    "A" * 64,  # upper case is not how the store names blobs: one name per blob
    "a" * 63,
    "a" * 65,
    "g" * 64,
    "a" * 63 + "\x00",
    "..",
    "",
    "%2e%2e%2f" * 3,
]


@pytest.mark.parametrize("name", HOSTILE_NAMES, ids=repr)
def test_blob_store_refuses_names_that_are_not_a_sha256(tmp_path: Path, name: str) -> None:
    store = FileBlobStore(tmp_path / "blobs")
    with pytest.raises(NotFound):
        store.path(name)
    with pytest.raises(NotFound):
        store.get(name)
    assert store.exists(name) is False
    assert not any(tmp_path.rglob("*")), "a refused name created something on disk"


def test_blob_store_keeps_every_blob_under_its_root(tmp_path: Path) -> None:
    root = tmp_path / "blobs"
    store = FileBlobStore(root)
    data = b"../../etc/passwd\x00" * 3
    digest = store.put(data)
    assert digest == sha256_hex(data)
    assert store.get(digest) == data
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert files == [root / digest[:2] / digest[2:4] / digest]
    assert store.path(digest).resolve().is_relative_to(root.resolve())


def _blob_files(stack: Any) -> list[Path]:
    return [p for p in Path(stack.settings.blob_root).rglob("*") if p.is_file()]


@pytest.mark.parametrize(
    "filename",
    ["../../etc/passwd", "../../../../../../tmp/laqa-escape.png", "/tmp/laqa-abs.png", "..\\..\\x"],
)
def test_uploaded_file_name_never_becomes_a_path(
    client: httpx.Client, stack: Any, filename: str
) -> None:
    uav = "uav-h-" + uuid.uuid4().hex[:6]
    register_uav(client, uav)
    image = png_bytes(seed=len(filename), size=8)
    meta = {"index": 1, "time": 1.0, "pose": [1, 2, 30, 0, 0, 0], "caption": "a red car"}
    blob_root = Path(stack.settings.blob_root).resolve()
    escaped = [
        (blob_root / filename).resolve(),
        (blob_root / filename.replace("\\", "/")).resolve(),
        Path(stack.settings.data_dir).resolve().parent / "etc" / "passwd",
    ]
    before = {p: p.exists() for p in escaped}
    r = client.post(
        f"/uavs/{uav}/frames",
        data={"metadata": json.dumps(meta)},
        files={"image": (filename, image, "image/png")},
    )
    assert r.status_code == 201, r.text
    frame = r.json()
    # nothing appeared where the name points, and the blob is content-addressed under the root
    assert {p: p.exists() for p in escaped} == before
    digest = sha256_hex(image)
    assert blob_root / digest[:2] / digest[2:4] / digest in _blob_files(stack)
    for p in _blob_files(stack):
        assert len(p.name) == 64 and p.resolve().is_relative_to(blob_root), p
    assert filename not in json.dumps(frame)  # the client's name is not echoed as a location
    got = client.get(f"/frames/{frame['id']}/image")
    assert got.status_code == 200 and got.content == image


@pytest.mark.parametrize(
    "path",
    [
        "/frames/..%2F..%2Fetc%2Fpasswd/image",
        "/frames/../../etc/passwd",
        "/frames/%2e%2e/image",
        "/uavs/..%2F..%2Fetc/frames",
        "/coordinate-frames/..%2F..%2Fetc%2Fpasswd",
        "/ask/..%2F..%2Fetc%2Fpasswd",
        "/exams/..%2Fpasswd",
    ],
)
def test_traversal_in_url_paths_is_a_clean_4xx(client: httpx.Client, path: str) -> None:
    r = client.get(path)
    assert r.status_code in (404, 405, 422), (path, r.status_code, r.text[:300])
    assert "root:" not in r.text
    assert set(r.json()["error"]) == {"code", "message", "details"}


def _scenario_body(scenario_dir: str) -> dict[str, Any]:
    return {"fleet": {"kind": "scenario", "scenario_dir": scenario_dir}, "start": False}


@pytest.mark.parametrize("scenario_dir", ["../../etc", "/etc", "/proc/self", "../../../../"])
def test_scenario_dir_that_is_not_a_scenario_is_refused(
    client: httpx.Client, scenario_dir: str
) -> None:
    r = client.post("/rounds", json=_scenario_body(scenario_dir))
    assert r.status_code == 422, r.text
    err = r.json()["error"]
    assert "fleet.scenario_dir" in err["message"]
    assert "root:" not in r.text


def test_scenario_dir_outside_the_data_dir_is_refused(
    client: httpx.Client, stack: Any, tmp_path: Path
) -> None:
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "manifest.json").write_text("{}")
    assert not outside.resolve().is_relative_to(Path(stack.settings.data_dir).resolve())
    r = client.post("/rounds", json=_scenario_body(str(outside)))
    assert r.status_code in (403, 422), r.text
    assert "scenario_roots" in r.json()["error"]["message"]
    # nor through a path that only looks as if it were inside
    sneaky = Path(stack.settings.data_dir) / ".." / outside.name
    r = client.post("/rounds", json=_scenario_body(str(sneaky)))
    assert r.status_code in (403, 422), r.text


FOREIGN = "http://evil.example"


def _preflight(url: str, path: str, origin: str) -> httpx.Response:
    return httpx.options(
        f"{url}{path}",
        headers={
            "Origin": origin,
            "Access-Control-Request-Method": "POST",
            "Access-Control-Request-Headers": "content-type",
        },
        timeout=30,
    )


def test_cors_is_closed_by_default_on_every_app(stack: Any) -> None:
    targets = [(stack.url, "/ask"), *[(a.url, "/healthz") for a in stack.services.values()]]
    for url, path in targets:
        r = httpx.get(f"{url}/healthz", headers={"Origin": FOREIGN}, timeout=30)
        assert r.status_code == 200
        assert "access-control-allow-origin" not in r.headers, url
        pre = _preflight(url, path, FOREIGN)
        assert "access-control-allow-origin" not in pre.headers, (url, dict(pre.headers))
        assert "access-control-allow-credentials" not in pre.headers


def test_cors_opens_only_to_configured_origins(stack: Any) -> None:
    """``LAQA_CORS_ORIGINS`` opens an app built after it is set, to those origins only."""
    from api.allocation import router
    from api.app_factory import create_app
    from services.config import get_settings
    from services.memory.server import free_port

    allowed = "http://dashboard.example"
    old = os.environ.get("LAQA_CORS_ORIGINS")
    os.environ["LAQA_CORS_ORIGINS"] = json.dumps([allowed])
    get_settings.cache_clear()
    try:
        app = create_app("LAQA cors probe", [router])
    finally:
        if old is None:
            os.environ.pop("LAQA_CORS_ORIGINS", None)
        else:
            os.environ["LAQA_CORS_ORIGINS"] = old
        get_settings.cache_clear()
    live = serve("cors", app, free_port())
    try:
        ok = _preflight(live.url, "/allocate", allowed)
        assert ok.headers.get("access-control-allow-origin") == allowed
        bad = _preflight(live.url, "/allocate", FOREIGN)
        assert "access-control-allow-origin" not in bad.headers
        r = httpx.get(f"{live.url}/healthz", headers={"Origin": FOREIGN}, timeout=30)
        assert "access-control-allow-origin" not in r.headers
    finally:
        live.stop()
