"""An in-process token bucket per API key.

Each key gets a bucket of ``burst`` tokens refilled at ``per_minute / 60`` tokens a second; a
request takes one token or is refused with the seconds until the next one (the ``Retry-After``
a client should wait). In-process means each service process counts on its own: the embedded
stack runs one process, and a multi-process deployment gets per-process limits (documented).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from services.config import Settings
from services.errors import RateLimited

# How often idle buckets are swept: a bucket idle long enough to be full again is forgotten,
# which bounds memory under key churn without changing any answer.
_SWEEP_EVERY_S = 60.0


@dataclass
class _Bucket:
    tokens: float
    at: float
    full_after_s: float


@dataclass
class RateLimiter:
    """Token buckets keyed by (key id); limits looked up per role."""

    per_minute: int = 600
    burst: int = 120
    role_per_minute: dict[str, int] = field(default_factory=dict)
    clock: Callable[[], float] = time.monotonic
    _buckets: dict[str, _Bucket] = field(default_factory=dict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _sweep_at: float = 0.0

    @classmethod
    def from_settings(cls, settings: Settings) -> RateLimiter:
        return cls(
            per_minute=settings.rate_limit_per_minute,
            burst=settings.rate_limit_burst,
            role_per_minute=dict(settings.rate_limit_role_per_minute),
        )

    def limit_for(self, role: str) -> int:
        return int(self.role_per_minute.get(role, self.per_minute))

    def retry_after_s(self, key_id: str, role: str) -> float:
        """Take one token for ``key_id``: 0.0 when allowed, else the seconds to wait."""
        per_minute = self.limit_for(role)
        if per_minute <= 0:
            return 0.0
        rate = per_minute / 60.0
        now = self.clock()
        with self._lock:
            self._sweep(now)
            b = self._buckets.get(key_id)
            if b is None:
                b = _Bucket(tokens=float(self.burst), at=now, full_after_s=self.burst / rate)
                self._buckets[key_id] = b
            b.tokens = min(float(self.burst), b.tokens + (now - b.at) * rate)
            b.at = now
            if b.tokens >= 1.0:
                b.tokens -= 1.0
                return 0.0
            return (1.0 - b.tokens) / rate

    def check(self, key_id: str, role: str) -> None:
        """Raise ``RateLimited`` (429 + Retry-After) when the key is over its limit."""
        wait_s = self.retry_after_s(key_id, role)
        if wait_s > 0:
            limit = self.limit_for(role)
            raise RateLimited(
                f"rate limit of {limit} requests per minute exceeded for this key",
                details={"retry_after_s": round(wait_s, 3), "limit_per_minute": limit},
                retry_after_s=wait_s,
            )

    def _sweep(self, now: float) -> None:
        if now < self._sweep_at:
            return
        self._sweep_at = now + _SWEEP_EVERY_S
        stale = [k for k, b in self._buckets.items() if now - b.at > b.full_after_s]
        for k in stale:
            del self._buckets[k]
