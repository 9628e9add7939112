"""The ``idempotency_records`` table (revision ``0006_idempotency``).

One row per ``(credential scope, method, path, Idempotency-Key)``. ``lookup_hash`` is the
SHA-256 of that tuple and carries the unique constraint, so two concurrent requests with the
same key race on one index entry whatever the length of the path or key (the columns beside it
are kept for people reading the table). Only a hash of the client's credential is stored.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import JSON, DateTime, Index, Integer, LargeBinary, String
from sqlalchemy.orm import Mapped, mapped_column

from services.db.base import Base

RECORD_STATES = ("in_progress", "done")


class IdempotencyRecord(Base):
    """A claimed key: ``in_progress`` while its first request runs, then ``done`` with the
    response to replay. ``expires_at`` is the claim's timeout while in progress (a crashed
    request's claim lapses) and the retention end once done. Times are naive UTC."""

    __tablename__ = "idempotency_records"
    __table_args__ = (Index("ix_idempotency_records_expires_at", "expires_at"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    lookup_hash: Mapped[str] = mapped_column(String(64), unique=True)
    scope_hash: Mapped[str] = mapped_column(String(64))
    key: Mapped[str] = mapped_column(String(200))
    method: Mapped[str] = mapped_column(String(10))
    path: Mapped[str] = mapped_column(String(2048))
    request_hash: Mapped[str] = mapped_column(String(64))
    state: Mapped[str] = mapped_column(String(16))
    claim_token: Mapped[str] = mapped_column(String(32))
    status_code: Mapped[int | None] = mapped_column(Integer, nullable=True)
    response_headers: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    response_body: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime())
    expires_at: Mapped[datetime] = mapped_column(DateTime())
