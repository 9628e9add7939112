"""Per-key token buckets: 429 with ``Retry-After`` once a key's burst is spent, per key and role."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from services.auth.ratelimit import RateLimiter
from services.errors import RateLimited
from tests.auth.conftest import AuthStack


@pytest.fixture
def limits(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """60 requests a minute with a burst of 3 for every role but fleet (unlimited)."""
    from services.config import get_settings

    monkeypatch.setenv("LAQA_RATE_LIMIT_PER_MINUTE", "60")
    monkeypatch.setenv("LAQA_RATE_LIMIT_BURST", "3")
    monkeypatch.setenv("LAQA_RATE_LIMIT_ROLE_PER_MINUTE", '{"fleet": 0}')
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def test_over_the_burst_answers_429_with_retry_after(auth_stack: AuthStack, limits: None) -> None:
    with auth_stack.client(auth_stack.keys["robot"]) as robot:
        codes = [robot.get("/coordinate-frames").status_code for _ in range(3)]
        assert codes == [200, 200, 200]
        refused = robot.get("/coordinate-frames")
        assert refused.status_code == 429, refused.text
        wait_s = int(refused.headers["retry-after"])
        assert 1 <= wait_s <= 2  # one token a second
        err = refused.json()["error"]
        assert err["code"] == "rate_limited" and err["details"]["limit_per_minute"] == 60
        # another key is not affected, and fleet (0 = no limit) never is
        with auth_stack.client(auth_stack.keys["admin"]) as admin:
            assert admin.get("/coordinate-frames").status_code == 200
        with auth_stack.client(auth_stack.keys["fleet"]) as fleet:
            assert all(fleet.get("/allocate/solvers").status_code == 200 for _ in range(8))
        time.sleep(wait_s)
        assert robot.get("/coordinate-frames").status_code == 200


def test_rejected_keys_do_not_spend_anyones_tokens(auth_stack: AuthStack, limits: None) -> None:
    with auth_stack.client("laqa_0123456789ab_" + "y" * 43) as bad:
        assert all(bad.get("/coordinate-frames").status_code == 401 for _ in range(6))
    with auth_stack.client(auth_stack.keys["uav-b"]) as uav:
        assert uav.get("/rounds/1/decision").status_code == 404  # allowed, and within limits


def test_token_bucket_refills_at_the_configured_rate() -> None:
    now = [0.0]
    limiter = RateLimiter(
        per_minute=120, burst=2, role_per_minute={"admin": 0}, clock=lambda: now[0]
    )
    assert limiter.retry_after_s("k1", "robot") == 0.0
    assert limiter.retry_after_s("k1", "robot") == 0.0
    assert limiter.retry_after_s("k1", "robot") == pytest.approx(0.5)  # 2 tokens a second
    with pytest.raises(RateLimited) as exc:
        limiter.check("k1", "robot")
    assert exc.value.headers == {"Retry-After": "1"}
    now[0] += 0.5
    assert limiter.retry_after_s("k1", "robot") == 0.0
    assert limiter.retry_after_s("k2", "robot") == 0.0  # its own bucket
    assert all(limiter.retry_after_s("k3", "admin") == 0.0 for _ in range(100))
    now[0] += 3600  # refilled to the burst, not beyond it
    assert [limiter.retry_after_s("k1", "robot") for _ in range(3)][-1] > 0
