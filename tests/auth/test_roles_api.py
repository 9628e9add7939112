"""Every role is refused outside its rights, on representative routes of every service.

401 without a key, with a malformed, unknown, tampered or revoked key (with ``WWW-Authenticate``);
403 for a valid key whose role the route does not admit; anything but 401/403 for the roles it
admits (empty bodies answer 422 *after* authorization, so nothing is written). Admin is always
admitted. A uav key uploads only as its own UAV.
"""

from __future__ import annotations

import json
from typing import Any

import pytest

from tests.auth.conftest import AuthStack

ALL_KEYS = ("admin", "fleet", "robot", "uav-a", "uav-b")

# (method, path, json body or None, key names admitted besides admin)
ROUTES: list[tuple[str, str, Any, set[str]]] = [
    # ingestion
    ("GET", "/uavs", None, {"robot", "fleet"}),
    ("GET", "/frames/987654", None, {"robot", "fleet"}),
    ("POST", "/uavs/uav-a/frames/batch", {}, {"uav-a", "fleet"}),
    ("POST", "/uavs/uav-a/pilots", {}, {"uav-a", "fleet"}),
    ("POST", "/frames/retry-pending?max_attempts=0", None, {"fleet"}),
    # qa
    ("POST", "/ask", {}, {"robot", "fleet"}),
    ("GET", "/coordinate-frames", None, {"robot", "fleet"}),
    # allocation
    ("POST", "/allocate", {}, {"fleet"}),
    ("GET", "/allocate/solvers", None, {"fleet"}),
    # gae
    ("POST", "/exams", {}, {"fleet"}),
    ("GET", "/jobs/no-such-job", None, {"fleet"}),
    # orchestrator
    ("POST", "/rounds", {}, {"fleet"}),
    ("GET", "/rounds/987654", None, {"fleet"}),
    ("GET", "/rounds/987654/decision", None, {"fleet", "uav-a", "uav-b"}),
    # dashboard JSON
    ("GET", "/dashboard/api/overview", None, {"robot", "fleet"}),
]
IDS = [f"{m} {p}" for m, p, _, _ in ROUTES]

FRAME = {"index": 0, "time": 1.0, "pose": [10, 20, 40, 0, 0, 0], "caption": "a red car"}


def _call(stack: AuthStack, method: str, path: str, body: Any, key: str | None, **kw: Any) -> Any:
    with stack.client(key, **kw) as c:
        return c.request(method, path, json=body)


def _assert_error(resp: Any, status: int, code: str) -> None:
    assert resp.status_code == status, (resp.status_code, resp.text)
    body = resp.json()
    assert set(body) == {"error"} and body["error"]["code"] == code, body


@pytest.mark.parametrize(("method", "path", "body", "_allowed"), ROUTES, ids=IDS)
def test_no_key_is_401_with_www_authenticate(
    auth_stack: AuthStack, method: str, path: str, body: Any, _allowed: set[str]
) -> None:
    resp = _call(auth_stack, method, path, body, None)
    _assert_error(resp, 401, "unauthorized")
    assert resp.headers["www-authenticate"].lower().startswith("bearer")


def test_malformed_unknown_tampered_and_revoked_keys_are_401(auth_stack: AuthStack) -> None:
    real = auth_stack.keys["admin"]
    bad = {
        "malformed": "not-a-key",
        "unknown id": "laqa_0123456789ab_" + "x" * 43,
        "tampered secret": real[:-4] + ("AAAA" if not real.endswith("AAAA") else "BBBB"),
        "revoked": auth_stack.keys["revoked"],
    }
    for method, path, body, _ in ROUTES:
        for why, key in bad.items():
            for header in ("bearer", "x-api-key"):
                resp = _call(auth_stack, method, path, body, key, header=header)
                assert resp.status_code == 401, (why, header, method, path, resp.text)
                assert real not in resp.text and key not in resp.text  # never echoed


@pytest.mark.parametrize(("method", "path", "body", "allowed"), ROUTES, ids=IDS)
def test_each_role_is_refused_outside_its_rights(
    auth_stack: AuthStack, method: str, path: str, body: Any, allowed: set[str]
) -> None:
    for name in ALL_KEYS:
        resp = _call(auth_stack, method, path, body, auth_stack.keys[name])
        if name == "admin" or name in allowed:
            assert resp.status_code not in (401, 403), (name, resp.status_code, resp.text)
        else:
            _assert_error(resp, 403, "forbidden")


def test_x_api_key_header_is_accepted_like_bearer(auth_stack: AuthStack) -> None:
    for header in ("bearer", "x-api-key"):
        resp = _call(
            auth_stack, "GET", "/allocate/solvers", None, auth_stack.keys["fleet"], header=header
        )
        assert resp.status_code == 200 and resp.json()["solvers"], resp.text


def test_public_routes_need_no_key(auth_stack: AuthStack) -> None:
    with auth_stack.client() as c:
        for path in ("/healthz", "/metrics", "/dashboard", "/openapi.json", "/docs"):
            assert c.get(path).status_code == 200, path
        assert c.get("/readyz").status_code in (200, 503)  # never 401


def _multipart(c: Any, uav_id: str) -> Any:
    return c.post(f"/uavs/{uav_id}/frames", data={"metadata": json.dumps(FRAME)})


def test_uav_key_is_refused_for_another_uavs_uploads(auth_stack: AuthStack) -> None:
    with auth_stack.client(auth_stack.keys["uav-a"]) as c:
        refused = {
            "register": c.post("/uavs", json={"id": "uav-b"}),
            "frame": _multipart(c, "uav-b"),
            "batch": c.post("/uavs/uav-b/frames/batch", json={"frames": [FRAME]}),
            "pilots": c.post("/uavs/uav-b/pilots", json={"round_id": 1, "frames": [FRAME]}),
        }
        for what, resp in refused.items():
            _assert_error(resp, 403, "forbidden")
            assert "uav-a" in resp.json()["error"]["message"], what
    with auth_stack.client(auth_stack.keys["fleet"]) as c:
        assert c.get("/uavs/uav-b").status_code == 404  # nothing of uav-b was written


def test_uav_key_uploads_as_its_own_uav_and_fleet_reads_it(auth_stack: AuthStack) -> None:
    frames = [dict(FRAME, index=i, caption=f"a red car number {i}") for i in range(2)]
    with auth_stack.client(auth_stack.keys["uav-a"], header="x-api-key") as c:
        assert c.post("/uavs", json={"id": "uav-a"}).status_code in (200, 201)
        r = c.post("/uavs/uav-a/frames/batch", json={"round_id": 0, "frames": frames})
        assert r.status_code == 201, r.text
        ids = [f["id"] for f in r.json()["frames"]]
        assert all(f["status"] == "stored" for f in r.json()["frames"])
        r = c.post("/uavs/uav-a/pilots", json={"round_id": 1, "frames": [dict(FRAME, index=7)]})
        assert r.status_code == 201, r.text
        meta = json.dumps(dict(FRAME, index=5))
        r = c.post("/uavs/uav-a/frames", data={"metadata": meta})  # the multipart route
        assert r.status_code == 201, r.text
        # a uav may write its frames, not read the memory
        _assert_error(c.get(f"/frames/{ids[0]}"), 403, "forbidden")
    with auth_stack.client(auth_stack.keys["fleet"]) as c:
        listed = c.get("/uavs/uav-a/frames").json()
        assert {f["id"] for f in listed} >= set(ids)
    with auth_stack.client(auth_stack.keys["robot"]) as c:
        assert c.get(f"/frames/{ids[1]}").json()["caption"] == "a red car number 1"


def test_laqa_ask_url_sends_its_key(auth_stack: AuthStack) -> None:
    from cli.ask import ask_http
    from services.errors import AppError

    body = {"question": "Is there a red car?"}
    answer = ask_http(auth_stack.url, body, 120, auth_stack.keys["robot"])
    assert answer["type"] == "yes_no" and answer["answer"]
    with pytest.raises(AppError) as refused:
        ask_http(auth_stack.url, body, 120)
    assert refused.value.status_code == 401 and refused.value.code == "unauthorized"


def test_refused_before_the_body_is_read(auth_stack: AuthStack) -> None:
    """No key, a broken body and an Idempotency-Key: still 401 (not 422, not a replay)."""
    broken = b'{"frames": [not json'
    headers = {"content-type": "application/json", "Idempotency-Key": "k-1"}
    cases = [
        (None, "/allocate", 401),
        (auth_stack.keys["robot"], "/allocate", 403),
        (auth_stack.keys["uav-a"], "/uavs/uav-b/frames/batch", 403),
        (auth_stack.keys["revoked"], "/ask", 401),
    ]
    for key, path, status in cases:
        for _ in range(2):  # the second time too: nothing was kept for the key
            with auth_stack.client(key) as c:
                resp = c.post(path, content=broken, headers=headers)
            _assert_error(resp, status, "unauthorized" if status == 401 else "forbidden")
            assert "idempotent-replayed" not in resp.headers
    with auth_stack.client(auth_stack.keys["fleet"]) as c:  # a key that may: now the body counts
        _assert_error(c.post("/allocate", content=broken, headers=headers), 422, "validation_error")
