"""Issue, list, revoke and check API keys.

A key reads ``laqa_<key id>_<secret>``: the id (12 hex digits) finds the row without a scan,
the secret (32 random bytes, URL-safe base64) is what proves possession. Only the SHA-256 of the
whole key is stored: the secret is high-entropy, so a slow password hash would add latency to
every request and no security. Comparison is constant-time (``hmac.compare_digest``).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Connection, select, update
from sqlalchemy.orm import Session

from services.auth.models import ApiKey
from services.auth.roles import ROLES, UAV, Principal
from services.errors import InvalidInput, NotFound, Unauthorized
from services.timeutil import as_utc

PREFIX = "laqa"
ID_HEX = 12
# last_used_at is a hint for operators, not an audit log: write it at most once a minute per
# key, so authentication does not turn every read into a database write.
LAST_USED_EVERY_S = 60.0


@dataclass(frozen=True)
class IssuedKey:
    """A freshly created key: ``key`` is the only time the secret is available."""

    key: str
    record: dict[str, Any]


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def new_key() -> tuple[str, str]:
    """``(key_id, key)`` with a random id and a 256-bit secret."""
    key_id = secrets.token_hex(ID_HEX // 2)
    return key_id, f"{PREFIX}_{key_id}_{secrets.token_urlsafe(32)}"


def key_id_of(key: str) -> str | None:
    """The id part of a well-formed key, else None (the caller answers 401)."""
    parts = key.split("_", 2)
    if len(parts) != 3 or parts[0] != PREFIX or len(parts[1]) != ID_HEX or len(parts[2]) < 20:
        return None
    try:
        int(parts[1], 16)
    except ValueError:
        return None
    return parts[1]


def _iso(value: datetime | None) -> str | None:
    return as_utc(value).isoformat() if value is not None else None  # SQLite reads back naive


def view(row: ApiKey) -> dict[str, Any]:
    """A key's public record (never the hash)."""
    return {
        "id": row.id,
        "name": row.name,
        "role": row.role,
        "uav_id": row.uav_id,
        "created_at": _iso(row.created_at),
        "revoked_at": _iso(row.revoked_at),
        "last_used_at": _iso(row.last_used_at),
    }


def create_key(
    session: Session, *, role: str, uav_id: str | None = None, name: str = ""
) -> IssuedKey:
    """Issue a key; ``uav`` keys must name their UAV, other roles must not."""
    if role not in ROLES:
        raise InvalidInput(f"role must be one of {', '.join(ROLES)}", details={"field": "role"})
    if role == UAV and not uav_id:
        raise InvalidInput("a uav key needs the UAV id it speaks for", details={"field": "uav_id"})
    if role != UAV and uav_id:
        raise InvalidInput("only uav keys take a UAV id", details={"field": "uav_id"})
    if uav_id is not None and not (1 <= len(uav_id) <= 64):
        raise InvalidInput("uav_id must be 1 to 64 characters", details={"field": "uav_id"})
    if len(name) > 128:
        raise InvalidInput("name must be at most 128 characters", details={"field": "name"})
    key_id, key = new_key()
    row = ApiKey(
        id=key_id,
        name=name or (f"{role}:{uav_id}" if uav_id else role),
        role=role,
        uav_id=uav_id,
        key_hash=hash_key(key),
        created_at=datetime.now(UTC),
    )
    session.add(row)
    session.flush()
    return IssuedKey(key=key, record=view(row))


def list_keys(session: Session, *, include_revoked: bool = True) -> list[dict[str, Any]]:
    stmt = select(ApiKey).order_by(ApiKey.created_at, ApiKey.id)
    if not include_revoked:
        stmt = stmt.where(ApiKey.revoked_at.is_(None))
    return [view(r) for r in session.scalars(stmt)]


def revoke_key(session: Session, key_id: str) -> dict[str, Any]:
    """Revoke a key by id (idempotent: revoking twice keeps the first time)."""
    row = session.get(ApiKey, key_id)
    if row is None:
        raise NotFound(f"no API key {key_id!r}", details={"field": "key_id"})
    if row.revoked_at is None:
        row.revoked_at = datetime.now(UTC)
        session.flush()
    return view(row)


_last_used: dict[str, float] = {}
_last_used_lock = threading.Lock()


def _due_for_touch(key_id: str) -> bool:
    now = time.monotonic()
    with _last_used_lock:
        if now - _last_used.get(key_id, -LAST_USED_EVERY_S) < LAST_USED_EVERY_S:
            return False
        _last_used[key_id] = now
        return True


_NO_KEY_HASH = hash_key("")


def authenticate(db: Session | Connection, key: str) -> Principal:
    """The principal of a presented key, or ``Unauthorized`` (unknown, malformed or revoked).

    The message never repeats the key, and does not say which of those it was for a
    well-formed key, so probing learns nothing. Runs on every request: one primary-key read in
    Core (a third of the ORM's cost), a write only when ``last_used_at`` is due.
    """
    key = key.strip()
    key_id = key_id_of(key)
    if key_id is None:
        raise Unauthorized("malformed API key")
    t = ApiKey.__table__
    row = db.execute(
        select(t.c.key_hash, t.c.role, t.c.name, t.c.uav_id, t.c.revoked_at).where(t.c.id == key_id)
    ).first()
    expected = row.key_hash if row is not None else _NO_KEY_HASH
    if not hmac.compare_digest(expected, hash_key(key)) or row is None:
        raise Unauthorized("invalid or revoked API key")
    if row.revoked_at is not None:
        raise Unauthorized("invalid or revoked API key")
    if _due_for_touch(key_id):
        db.execute(update(t).where(t.c.id == key_id).values(last_used_at=datetime.now(UTC)))
    return Principal(key_id=key_id, role=row.role, name=row.name, uav_id=row.uav_id)
