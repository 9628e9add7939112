"""Core tables (revision ``0001_core``): UAVs, frames, pilots, memories, rounds.

A frame row is one physical capture ``(uav_id, index)``. Which vector collections it must be in
is recorded apart: a ``memories`` row puts it in the global memory (since ``round_id``; 0 is the
historical memory M0), a ``pilots`` row makes it a candidate (pilot) frame of a round. ``status``
says whether every vector write it needs has landed in Milvus, so a failed write is retried
instead of being lost.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    func,
)
from sqlalchemy.orm import Mapped, mapped_column

from services.db.base import Base

FRAME_STATUSES = ("pending", "stored", "failed", "folded")  # folded: a keyframe observation


class Uav(Base):
    __tablename__ = "uavs"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    platform: Mapped[str] = mapped_column(String(32), default="multirotor")
    camera_profile: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())
    updated_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), server_default=func.now(), onupdate=func.now()
    )


class Frame(Base):
    __tablename__ = "frames"
    __table_args__ = (
        UniqueConstraint("uav_id", "index", name="uq_frames_uav_id_index"),
        Index("ix_frames_status", "status"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    uav_id: Mapped[str] = mapped_column(ForeignKey("uavs.id", ondelete="CASCADE"), index=True)
    index: Mapped[int] = mapped_column(BigInteger)
    time: Mapped[float] = mapped_column(Float)
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    roll: Mapped[float] = mapped_column(Float)
    pitch: Mapped[float] = mapped_column(Float)
    yaw: Mapped[float] = mapped_column(Float)
    payload_bits: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    image_sha256: Mapped[str | None] = mapped_column(String(64), nullable=True)
    caption: Mapped[str | None] = mapped_column(Text, nullable=True)
    caption_source: Mapped[str | None] = mapped_column(String(32), nullable=True)
    status: Mapped[str] = mapped_column(String(16), default="pending")
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    idempotency_key: Mapped[str | None] = mapped_column(String(200), nullable=True, unique=True)
    # Detections with ground positions (boxes already projected at upload): kept here so that
    # every rewrite of the frame's vector (retry, new membership, repair) carries them.
    detections: Mapped[list[dict[str, Any]] | None] = mapped_column(JSON, nullable=True)
    # Keyframe policy (services.ingestion.keyframes): a ``folded`` frame names the keyframe it
    # is an observation of; a keyframe's ``time_end`` is the last observation's time.
    keyframe_id: Mapped[int | None] = mapped_column(
        ForeignKey("frames.id", ondelete="SET NULL"), nullable=True, index=True
    )
    time_end: Mapped[float | None] = mapped_column(Float, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())
    updated_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), server_default=func.now(), onupdate=func.now()
    )

    @property
    def pose(self) -> list[float]:
        return [self.x, self.y, self.z, self.roll, self.pitch, self.yaw]


class Pilot(Base):
    """A frame sent as a pilot of a collection round (candidate memory, not global)."""

    __tablename__ = "pilots"

    round_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    frame_id: Mapped[int] = mapped_column(
        ForeignKey("frames.id", ondelete="CASCADE"), primary_key=True, index=True
    )
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class Memory(Base):
    """Membership of a frame in the global memory since ``round_id`` (0 = historical M0)."""

    __tablename__ = "memories"

    frame_id: Mapped[int] = mapped_column(
        ForeignKey("frames.id", ondelete="CASCADE"), primary_key=True
    )
    round_id: Mapped[int] = mapped_column(Integer, default=0, index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())


class Round(Base):
    """A collection round; the orchestrator's revision adds its detail columns."""

    __tablename__ = "rounds"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    state: Mapped[str] = mapped_column(Text, default="created")
    params: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())
    updated_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), server_default=func.now(), onupdate=func.now()
    )
