"""Round details (revision ``0004_orchestrator``), next to the core ``rounds`` row.

The core ``rounds`` row (``services.db.models.Round``) holds the state, the request and the final
report. These tables hold what the state machine needs to resume after a crash: a version number
for compare-and-set transitions, the exam and allocation it already obtained, per-UAV progress,
the transition log (so a test can prove every step happened once) and the channel updates of the
upload window (two-timescale operation).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    UniqueConstraint,
    func,
)
from sqlalchemy.orm import Mapped, mapped_column

from services.db.base import Base


class RoundDetail(Base):
    """One per round: the orchestrator's checkpoint."""

    __tablename__ = "round_details"

    round_id: Mapped[int] = mapped_column(
        ForeignKey("rounds.id", ondelete="CASCADE"), primary_key=True
    )
    version: Mapped[int] = mapped_column(Integer, default=0)
    exam_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    exam_job_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    exam: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    decision: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    decision_version: Mapped[int] = mapped_column(Integer, default=0)
    eta_prior: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    upload_deadline_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    lease_owner: Mapped[str | None] = mapped_column(String(64), nullable=True)
    lease_expires_at: Mapped[datetime | None] = mapped_column(
        DateTime(timezone=True), nullable=True
    )
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    closed_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())
    updated_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), server_default=func.now(), onupdate=func.now()
    )


class RoundUav(Base):
    """One candidate UAV of a round: its exam value, its decision and its upload progress."""

    __tablename__ = "round_uavs"

    round_id: Mapped[int] = mapped_column(
        ForeignKey("rounds.id", ondelete="CASCADE"), primary_key=True
    )
    uav_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    position: Mapped[int] = mapped_column(Integer, default=0)
    payload_bits: Mapped[float] = mapped_column(Float, default=0.0)
    frames_total: Mapped[int] = mapped_column(Integer, default=0)
    pilots_sent: Mapped[int] = mapped_column(Integer, default=0)
    pilot_bits: Mapped[float] = mapped_column(Float, default=0.0)
    score: Mapped[float | None] = mapped_column(Float, nullable=True)
    qom: Mapped[float | None] = mapped_column(Float, nullable=True)
    eta: Mapped[float | None] = mapped_column(Float, nullable=True)
    selected: Mapped[bool] = mapped_column(Boolean, default=False)
    power_w: Mapped[float | None] = mapped_column(Float, nullable=True)
    rate_bps: Mapped[float | None] = mapped_column(Float, nullable=True)
    delivered_bits: Mapped[float] = mapped_column(Float, default=0.0)
    frames_uploaded: Mapped[int] = mapped_column(Integer, default=0)
    frames_stored: Mapped[int] = mapped_column(Integer, default=0)
    upload_status: Mapped[str] = mapped_column(String(16), default="not_selected")


class RoundEvent(Base):
    """One state transition; ``(round_id, seq)`` is unique, so a step can never land twice."""

    __tablename__ = "round_events"
    __table_args__ = (UniqueConstraint("round_id", "seq", name="uq_round_events_round_id_seq"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    round_id: Mapped[int] = mapped_column(ForeignKey("rounds.id", ondelete="CASCADE"), index=True)
    seq: Mapped[int] = mapped_column(Integer)
    from_state: Mapped[str] = mapped_column(String(32))
    to_state: Mapped[str] = mapped_column(String(32))
    detail: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class RoundChannelUpdate(Base):
    """A channel-state update during the upload window and the powers re-allocated for it."""

    __tablename__ = "round_channel_updates"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    round_id: Mapped[int] = mapped_column(ForeignKey("rounds.id", ondelete="CASCADE"), index=True)
    at_s: Mapped[float] = mapped_column(Float)
    channel: Mapped[dict[str, Any]] = mapped_column(JSON)
    result: Mapped[dict[str, Any]] = mapped_column(JSON)
    note: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())
