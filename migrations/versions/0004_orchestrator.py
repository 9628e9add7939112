"""Orchestrator round details: checkpoint, per-UAV progress, transition log, channel updates.

Revision ID: 0004_orchestrator
Revises: 0003_gae
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004_orchestrator"
down_revision: str | None = "0003_gae"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _now() -> sa.Column:
    return sa.Column(
        "created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
    )


def upgrade() -> None:
    op.create_table(
        "round_details",
        sa.Column("round_id", sa.Integer(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("exam_id", sa.String(64), nullable=True),
        sa.Column("exam_job_id", sa.String(64), nullable=True),
        sa.Column("exam", sa.JSON(), nullable=True),
        sa.Column("decision", sa.JSON(), nullable=True),
        sa.Column("decision_version", sa.Integer(), nullable=False),
        sa.Column("eta_prior", sa.JSON(), nullable=True),
        sa.Column("upload_deadline_s", sa.Float(), nullable=True),
        sa.Column("lease_owner", sa.String(64), nullable=True),
        sa.Column("lease_expires_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("closed_at", sa.DateTime(timezone=True), nullable=True),
        _now(),
        sa.Column(
            "updated_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
        sa.ForeignKeyConstraint(
            ["round_id"],
            ["rounds.id"],
            name=op.f("fk_round_details_round_id_rounds"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("round_id", name=op.f("pk_round_details")),
    )
    op.create_table(
        "round_uavs",
        sa.Column("round_id", sa.Integer(), nullable=False),
        sa.Column("uav_id", sa.String(64), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("payload_bits", sa.Float(), nullable=False),
        sa.Column("frames_total", sa.Integer(), nullable=False),
        sa.Column("pilots_sent", sa.Integer(), nullable=False),
        sa.Column("pilot_bits", sa.Float(), nullable=False),
        sa.Column("score", sa.Float(), nullable=True),
        sa.Column("qom", sa.Float(), nullable=True),
        sa.Column("eta", sa.Float(), nullable=True),
        sa.Column("selected", sa.Boolean(), nullable=False),
        sa.Column("power_w", sa.Float(), nullable=True),
        sa.Column("rate_bps", sa.Float(), nullable=True),
        sa.Column("delivered_bits", sa.Float(), nullable=False),
        sa.Column("frames_uploaded", sa.Integer(), nullable=False),
        sa.Column("frames_stored", sa.Integer(), nullable=False),
        sa.Column("upload_status", sa.String(16), nullable=False),
        sa.ForeignKeyConstraint(
            ["round_id"],
            ["rounds.id"],
            name=op.f("fk_round_uavs_round_id_rounds"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("round_id", "uav_id", name=op.f("pk_round_uavs")),
    )
    op.create_table(
        "round_events",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("round_id", sa.Integer(), nullable=False),
        sa.Column("seq", sa.Integer(), nullable=False),
        sa.Column("from_state", sa.String(32), nullable=False),
        sa.Column("to_state", sa.String(32), nullable=False),
        sa.Column("detail", sa.JSON(), nullable=True),
        sa.Column("at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.ForeignKeyConstraint(
            ["round_id"],
            ["rounds.id"],
            name=op.f("fk_round_events_round_id_rounds"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_round_events")),
        sa.UniqueConstraint("round_id", "seq", name="uq_round_events_round_id_seq"),
    )
    op.create_index(op.f("ix_round_events_round_id"), "round_events", ["round_id"])
    op.create_table(
        "round_channel_updates",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("round_id", sa.Integer(), nullable=False),
        sa.Column("at_s", sa.Float(), nullable=False),
        sa.Column("channel", sa.JSON(), nullable=False),
        sa.Column("result", sa.JSON(), nullable=False),
        sa.Column("note", sa.Text(), nullable=True),
        _now(),
        sa.ForeignKeyConstraint(
            ["round_id"],
            ["rounds.id"],
            name=op.f("fk_round_channel_updates_round_id_rounds"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_round_channel_updates")),
    )
    op.create_index(
        op.f("ix_round_channel_updates_round_id"), "round_channel_updates", ["round_id"]
    )


def downgrade() -> None:
    op.drop_index(op.f("ix_round_channel_updates_round_id"), table_name="round_channel_updates")
    op.drop_table("round_channel_updates")
    op.drop_index(op.f("ix_round_events_round_id"), table_name="round_events")
    op.drop_table("round_events")
    op.drop_table("round_uavs")
    op.drop_table("round_details")
