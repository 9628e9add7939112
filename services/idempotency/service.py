"""Claim, complete, release, look up and purge idempotency records (SQLite and PostgreSQL).

The unique constraint on ``lookup_hash`` decides the race between two requests carrying the same
key: exactly one INSERT succeeds and runs the request, the other sees the row and is told the
first is still in progress. A stale claim (its request crashed) or an expired record is taken
over with a conditional UPDATE, so only one of several retries wins it. Every function commits
its own short transaction: a claim must be visible to other processes before the request runs.
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, Literal

from sqlalchemy import delete, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from services.idempotency.models import IdempotencyRecord
from services.timeutil import utcnow

MAX_KEY_CHARS = 200
ANONYMOUS_SCOPE = "anonymous"


@dataclass(frozen=True)
class Claim:
    """What a request carrying a key must do.

    ``run``: it owns the key (``token`` completes or releases it); ``replay``: answer the stored
    response; ``mismatch``: the key was used with another request; ``in_progress``: the first
    request still runs (retry after ``retry_after_s``).
    """

    outcome: Literal["run", "replay", "mismatch", "in_progress"]
    token: str | None = None
    status_code: int | None = None
    headers: list[tuple[str, str]] | None = None
    body: bytes | None = None
    retry_after_s: int = 0


def now_utc() -> datetime:
    """Naive UTC now: how the table stores times on SQLite and PostgreSQL alike."""
    return utcnow().replace(tzinfo=None)


def sha256_hex(*parts: bytes | str) -> str:
    """SHA-256 of the parts, each length-prefixed so ``("ab", "c") != ("a", "bc")``."""
    h = hashlib.sha256()
    for part in parts:
        data = part.encode("utf-8", "surrogateescape") if isinstance(part, str) else part
        h.update(len(data).to_bytes(8, "big"))
        h.update(data)
    return h.hexdigest()


def scope_of(credentials: list[bytes]) -> str:
    """The scope of a request: a hash of its credential headers, never the credential itself.

    Two clients with different keys never see each other's records; requests without any
    credential share the ``anonymous`` scope.
    """
    if not credentials:
        return sha256_hex(ANONYMOUS_SCOPE)
    return sha256_hex("credential", *credentials)


def lookup_hash(*, scope_hash: str, method: str, path: str, key: str) -> str:
    return sha256_hex(scope_hash, method.upper(), path, key)


def _row_claim(row: IdempotencyRecord, request_hash: str, now: datetime) -> Claim:
    if row.request_hash != request_hash:
        return Claim("mismatch")
    if row.state == "done":
        return Claim(
            "replay",
            status_code=row.status_code,
            headers=[(str(k), str(v)) for k, v in (row.response_headers or [])],
            body=row.response_body or b"",
        )
    left = (row.expires_at - now).total_seconds()
    return Claim("in_progress", retry_after_s=max(1, int(left + 0.999)))


def claim(
    session: Session,
    *,
    scope_hash: str,
    key: str,
    method: str,
    path: str,
    request_hash: str,
    in_progress_timeout_s: float,
    now: datetime | None = None,
) -> Claim:
    """Claim ``key`` for this request, or say why not (see :class:`Claim`).

    A row past its ``expires_at`` (a done record past retention, a claim whose request crashed)
    no longer counts: the first request to see it takes it over, whatever body it had.
    """
    lookup = lookup_hash(scope_hash=scope_hash, method=method, path=path, key=key)
    for _ in range(5):  # each lap loses a race to a concurrent request; five is plenty
        now = now or now_utc()
        until = now + timedelta(seconds=in_progress_timeout_s)
        token = secrets.token_hex(16)
        row = session.scalars(
            select(IdempotencyRecord).where(IdempotencyRecord.lookup_hash == lookup)
        ).first()
        if row is None:
            session.add(
                IdempotencyRecord(
                    lookup_hash=lookup,
                    scope_hash=scope_hash,
                    key=key,
                    method=method.upper(),
                    path=path,
                    request_hash=request_hash,
                    state="in_progress",
                    claim_token=token,
                    created_at=now,
                    expires_at=until,
                )
            )
            try:
                session.commit()
            except IntegrityError:  # another request inserted it first: read theirs
                session.rollback()
                now = None
                continue
            return Claim("run", token=token)
        if row.expires_at > now:
            out = _row_claim(row, request_hash, now)
            session.rollback()
            return out
        taken = session.execute(
            update(IdempotencyRecord)
            .where(
                IdempotencyRecord.id == row.id,
                IdempotencyRecord.claim_token == row.claim_token,
            )
            .values(
                request_hash=request_hash,
                state="in_progress",
                claim_token=token,
                status_code=None,
                response_headers=None,
                response_body=None,
                created_at=now,
                expires_at=until,
            )
            .execution_options(synchronize_session=False)
        )
        session.commit()
        if taken.rowcount == 1:
            return Claim("run", token=token)
        session.expire_all()
        now = None
    raise RuntimeError(f"could not claim idempotency key {key!r}: too much contention")


def complete(
    session: Session,
    *,
    scope_hash: str,
    key: str,
    method: str,
    path: str,
    token: str,
    status_code: int,
    headers: list[tuple[str, str]],
    body: bytes,
    ttl_s: float,
    now: datetime | None = None,
) -> bool:
    """Store the response of the claim ``token``; False if the claim was lost meanwhile (it
    timed out and another request took the key over: that one's response will be kept)."""
    now = now or now_utc()
    res = session.execute(
        update(IdempotencyRecord)
        .where(
            IdempotencyRecord.lookup_hash
            == lookup_hash(scope_hash=scope_hash, method=method, path=path, key=key),
            IdempotencyRecord.claim_token == token,
        )
        .values(
            state="done",
            status_code=status_code,
            response_headers=[list(h) for h in headers],
            response_body=body,
            expires_at=now + timedelta(seconds=ttl_s),
        )
        .execution_options(synchronize_session=False)
    )
    session.commit()
    return res.rowcount == 1


def release(
    session: Session, *, scope_hash: str, key: str, method: str, path: str, token: str
) -> None:
    """Drop the claim ``token`` (its request failed with a 5xx or an error): a retry runs."""
    session.execute(
        delete(IdempotencyRecord).where(
            IdempotencyRecord.lookup_hash
            == lookup_hash(scope_hash=scope_hash, method=method, path=path, key=key),
            IdempotencyRecord.claim_token == token,
        )
    )
    session.commit()


def get_record(
    session: Session, *, scope_hash: str, key: str, method: str, path: str
) -> IdempotencyRecord | None:
    """The record of this key (expired or not), for inspection and tests."""
    return session.scalars(
        select(IdempotencyRecord).where(
            IdempotencyRecord.lookup_hash
            == lookup_hash(scope_hash=scope_hash, method=method, path=path, key=key)
        )
    ).first()


def purge_expired(session: Session, *, now: datetime | None = None) -> int:
    """Delete every record past its ``expires_at``; returns how many went."""
    res = session.execute(
        delete(IdempotencyRecord).where(IdempotencyRecord.expires_at <= (now or now_utc()))
    )
    session.commit()
    return int(res.rowcount or 0)


def record_view(row: IdempotencyRecord) -> dict[str, Any]:
    """A record as plain data (the body as its length: it may be binary)."""
    return {
        "key": row.key,
        "method": row.method,
        "path": row.path,
        "state": row.state,
        "status_code": row.status_code,
        "response_bytes": len(row.response_body or b""),
        "created_at": row.created_at,
        "expires_at": row.expires_at,
    }
