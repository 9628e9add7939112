"""core tables: uavs, frames, pilots, memories, rounds

Revision ID: 0001_core
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001_core"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _timestamps() -> list[sa.Column]:
    return [
        sa.Column(
            "created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
        sa.Column(
            "updated_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
    ]


def upgrade() -> None:
    op.create_table(
        "uavs",
        sa.Column("id", sa.String(64), nullable=False),
        sa.Column("platform", sa.String(32), nullable=False),
        sa.Column("camera_profile", sa.JSON(), nullable=False),
        *_timestamps(),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_uavs")),
    )
    op.create_table(
        "frames",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("uav_id", sa.String(64), nullable=False),
        sa.Column("index", sa.BigInteger(), nullable=False),
        sa.Column("time", sa.Float(), nullable=False),
        sa.Column("x", sa.Float(), nullable=False),
        sa.Column("y", sa.Float(), nullable=False),
        sa.Column("z", sa.Float(), nullable=False),
        sa.Column("roll", sa.Float(), nullable=False),
        sa.Column("pitch", sa.Float(), nullable=False),
        sa.Column("yaw", sa.Float(), nullable=False),
        sa.Column("payload_bits", sa.BigInteger(), nullable=True),
        sa.Column("image_sha256", sa.String(64), nullable=True),
        sa.Column("caption", sa.Text(), nullable=True),
        sa.Column("caption_source", sa.String(32), nullable=True),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("idempotency_key", sa.String(200), nullable=True),
        *_timestamps(),
        sa.ForeignKeyConstraint(
            ["uav_id"], ["uavs.id"], name=op.f("fk_frames_uav_id_uavs"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_frames")),
        sa.UniqueConstraint("idempotency_key", name=op.f("uq_frames_idempotency_key")),
        sa.UniqueConstraint("uav_id", "index", name="uq_frames_uav_id_index"),
    )
    op.create_index("ix_frames_status", "frames", ["status"], unique=False)
    op.create_index(op.f("ix_frames_uav_id"), "frames", ["uav_id"], unique=False)
    op.create_table(
        "pilots",
        sa.Column("round_id", sa.Integer(), nullable=False),
        sa.Column("frame_id", sa.Integer(), nullable=False),
        sa.Column(
            "created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
        sa.ForeignKeyConstraint(
            ["frame_id"], ["frames.id"], name=op.f("fk_pilots_frame_id_frames"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("round_id", "frame_id", name=op.f("pk_pilots")),
    )
    op.create_index(op.f("ix_pilots_frame_id"), "pilots", ["frame_id"], unique=False)
    op.create_table(
        "memories",
        sa.Column("frame_id", sa.Integer(), nullable=False),
        sa.Column("round_id", sa.Integer(), nullable=False),
        sa.Column(
            "created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
        sa.ForeignKeyConstraint(
            ["frame_id"],
            ["frames.id"],
            name=op.f("fk_memories_frame_id_frames"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("frame_id", name=op.f("pk_memories")),
    )
    op.create_index(op.f("ix_memories_round_id"), "memories", ["round_id"], unique=False)
    op.create_table(
        "rounds",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("state", sa.Text(), nullable=False),
        sa.Column("params", sa.JSON(), nullable=True),
        sa.Column("result", sa.JSON(), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        *_timestamps(),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_rounds")),
    )


def downgrade() -> None:
    op.drop_table("rounds")
    op.drop_index(op.f("ix_memories_round_id"), table_name="memories")
    op.drop_table("memories")
    op.drop_index(op.f("ix_pilots_frame_id"), table_name="pilots")
    op.drop_table("pilots")
    op.drop_index(op.f("ix_frames_uav_id"), table_name="frames")
    op.drop_index("ix_frames_status", table_name="frames")
    op.drop_table("frames")
    op.drop_table("uavs")
