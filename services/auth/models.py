"""The ``api_keys`` table (revision ``0005_api_keys``).

Only a hash of each key's secret is stored, so a leaked database does not leak usable keys.
The key id is public (it is part of the key string and shows in ``laqa keys list``); the secret
is shown once, when the key is created.
"""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import DateTime, String, func
from sqlalchemy.orm import Mapped, mapped_column

from services.db.base import Base


class ApiKey(Base):
    """One issued key: its role, the UAV it speaks for (``uav`` role) and its lifecycle."""

    __tablename__ = "api_keys"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str] = mapped_column(String(128))
    role: Mapped[str] = mapped_column(String(16))
    uav_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    key_hash: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    last_used_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
