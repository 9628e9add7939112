"""One error body shape, also when the offending input is NaN or infinite."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.testclient import TestClient
from pydantic import BaseModel, Field

from api.app_factory import create_app
from services.errors import NotFound


class Body(BaseModel):
    x: float = Field(allow_inf_nan=False)


router = APIRouter(tags=["t"])


@router.post("/echo")
def echo(body: Body) -> Body:
    return body


@router.get("/missing")
def missing() -> None:
    raise NotFound("unknown UAV 'uav-99'", details={"uav_id": "uav-99"})


client = TestClient(create_app("t", [router]))


def test_nan_input_gives_422_not_500() -> None:
    resp = client.post("/echo", content=b'{"x": NaN}', headers={"content-type": "application/json"})
    assert resp.status_code == 422
    body = resp.json()["error"]
    assert body["code"] == "validation_error"
    assert body["message"].startswith("x:")
    assert body["details"][0]["input"] == "nan"


def test_app_error_shape() -> None:
    resp = client.get("/missing")
    assert resp.status_code == 404
    assert resp.json() == {
        "error": {
            "code": "not_found",
            "message": "unknown UAV 'uav-99'",
            "details": {"uav_id": "uav-99"},
        }
    }


def test_unknown_route_uses_the_same_shape() -> None:
    resp = client.get("/nope")
    assert resp.status_code == 404 and resp.json()["error"]["code"] == "not_found"


def test_operation_ids_are_tag_prefixed() -> None:
    spec = client.get("/openapi.json").json()
    assert spec["paths"]["/echo"]["post"]["operationId"] == "t-echo"
