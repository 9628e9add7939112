"""Keys on SQLite and PostgreSQL: random, stored only as a hash, revocable; defaults secure."""

from __future__ import annotations

from pathlib import Path

import pytest
import sqlalchemy as sa
from pydantic import ValidationError

from services.auth import keys
from services.auth.models import ApiKey
from services.auth.roles import Principal, check_role, check_uav_scope
from services.config import Settings
from services.db.migrate import upgrade
from services.db.session import make_engine, session_scope
from services.errors import Forbidden, InvalidInput, NotFound, Unauthorized


def test_default_settings_have_auth_on(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("LAQA_AUTH_ENABLED", raising=False)
    s = Settings(data_dir=tmp_path)
    assert s.auth_enabled is True
    assert s.rate_limit_per_minute > 0 and s.rate_limit_burst >= 1
    for bad in ({"pilot": 60}, {"uav": -1}):  # a typo'd role or a negative rate: refused
        with pytest.raises(ValidationError):
            Settings(data_dir=tmp_path, rate_limit_role_per_minute=bad)
    shown = repr(Settings(data_dir=tmp_path, api_key="laqa_x1", uav_keys={"u": "laqa_x2"}))
    assert "laqa_x1" not in shown and "laqa_x2" not in shown


def test_create_authenticate_revoke(db_url: str) -> None:
    upgrade(db_url)
    engine = make_engine(db_url)
    try:
        with session_scope(engine) as s:
            a = keys.create_key(s, role="uav", uav_id="uav-7", name="drone 7")
            b = keys.create_key(s, role="robot")
        assert a.key != b.key and a.key.startswith(f"laqa_{a.record['id']}_")
        assert len(a.key.split("_", 2)[2]) >= 43  # 256 bits, URL-safe base64
        with engine.connect() as conn:
            stored = conn.execute(sa.select(ApiKey.__table__)).mappings().all()
        assert {r["key_hash"] for r in stored} == {keys.hash_key(a.key), keys.hash_key(b.key)}
        assert all(a.key not in str(dict(r)) for r in stored)  # only the hash is kept

        with session_scope(engine) as s:
            p = keys.authenticate(s, a.key)
        assert p == Principal(key_id=a.record["id"], role="uav", name="drone 7", uav_id="uav-7")
        with session_scope(engine) as s:
            assert keys.list_keys(s)[0]["last_used_at"] is not None

        for bad in ("", "nope", a.key[:-1] + ("x" if a.key[-1] != "x" else "y"), "laqa_zz_zz"):
            with session_scope(engine) as s, pytest.raises(Unauthorized):
                keys.authenticate(s, bad)

        with session_scope(engine) as s:
            rec = keys.revoke_key(s, a.record["id"])
            assert rec["revoked_at"] is not None
            assert keys.revoke_key(s, a.record["id"])["revoked_at"] == rec["revoked_at"]
        with session_scope(engine) as s, pytest.raises(Unauthorized):
            keys.authenticate(s, a.key)
        with session_scope(engine) as s:
            assert [r["id"] for r in keys.list_keys(s, include_revoked=False)] == [b.record["id"]]
            with pytest.raises(NotFound):
                keys.revoke_key(s, "000000000000")
    finally:
        engine.dispose()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"role": "pilot"},
        {"role": "uav"},
        {"role": "fleet", "uav_id": "uav-1"},
        {"role": "admin", "name": "n" * 129},
    ],
)
def test_invalid_key_requests_are_refused(sqlite_url: str, kwargs: dict) -> None:
    upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    try:
        with session_scope(engine) as s, pytest.raises(InvalidInput):
            keys.create_key(s, **kwargs)
        with session_scope(engine) as s:
            assert keys.list_keys(s) == []  # nothing half-written
    finally:
        engine.dispose()


def test_role_and_uav_checks() -> None:
    uav = Principal(key_id="k", role="uav", uav_id="uav-1")
    check_role(uav, ["uav", "fleet"])
    with pytest.raises(Forbidden):
        check_role(uav, ["robot"])
    check_role(Principal(key_id="k", role="admin"), ["robot"])  # admin always
    check_uav_scope(uav, "uav-1")
    with pytest.raises(Forbidden):
        check_uav_scope(uav, "uav-2")
    check_uav_scope(Principal(key_id="k", role="fleet"), "uav-2")
    check_uav_scope(None, "uav-2")  # dev mode


def test_dev_mode_allows_everything_and_auth_on_does_not(tmp_path: Path) -> None:
    from fastapi.testclient import TestClient

    from api.allocation import app
    from services.config import get_settings

    for enabled, status in ((False, 200), (True, 401)):
        settings = Settings(data_dir=tmp_path, auth_enabled=enabled)
        app.dependency_overrides[get_settings] = lambda s=settings: s
        try:
            with TestClient(app) as client:
                assert client.get("/allocate/solvers").status_code == status
        finally:
            app.dependency_overrides.pop(get_settings, None)


def test_a_database_outage_refuses_with_503_not_500(tmp_path: Path) -> None:
    from api.security import authenticate_key
    from services.errors import BackendUnavailable

    down = Settings(data_dir=tmp_path, database_url="postgresql+psycopg://postgres@127.0.0.1:1/x")
    with pytest.raises(BackendUnavailable):
        authenticate_key(down, "laqa_0123456789ab_" + "z" * 43)
