"""UTC time for every table and response.

SQLite hands back naive datetimes; responses promise RFC 3339 ``date-time`` with an offset, so
every schema timestamp goes through :data:`UtcDatetime`, which reads naive values as UTC.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated

from pydantic import AfterValidator


def utcnow() -> datetime:
    """Now, in UTC, timezone-aware."""
    return datetime.now(UTC)


def naive_utcnow() -> datetime:
    """Now, in UTC, without tzinfo: what the tables store, so SQLite and PostgreSQL columns
    compare the same way (a naive and an aware datetime cannot be compared)."""
    return datetime.now(UTC).replace(tzinfo=None)


def as_utc(value: datetime) -> datetime:
    """``value`` with its offset; a naive value is taken to be UTC (how LAQA stores times)."""
    return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


UtcDatetime = Annotated[datetime, AfterValidator(as_utc)]
