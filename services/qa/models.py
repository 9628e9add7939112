"""QA tables (revision ``0002_qa``): past answers with their traces, and coordinate frames."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import JSON, DateTime, Float, Index, String, Text, func
from sqlalchemy.orm import Mapped, mapped_column

from services.db.base import Base


class Ask(Base):
    """One answered question: the request, the full response and the agent's trace."""

    __tablename__ = "asks"
    __table_args__ = (Index("ix_asks_created_at", "created_at"),)

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    question: Mapped[str] = mapped_column(Text)
    answer_type: Mapped[str] = mapped_column(String(16))
    backend: Mapped[str] = mapped_column(String(32))
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    response: Mapped[dict[str, Any]] = mapped_column(JSON)
    trace: Mapped[list[Any]] = mapped_column(JSON)
    latency_ms: Mapped[float] = mapped_column(Float)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class CoordinateFrame(Base):
    """A named rigid transform from the memory frame to a client's frame (p' = R p + t)."""

    __tablename__ = "coordinate_frames"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    rotation: Mapped[list[list[float]]] = mapped_column(JSON)  # stored as the 3×3 matrix
    translation: Mapped[list[float]] = mapped_column(JSON)
    description: Mapped[str] = mapped_column(Text, default="", server_default="")
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())
    updated_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), server_default=func.now(), onupdate=func.now()
    )
