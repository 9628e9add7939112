"""Keyframe policy: a folded frame names its keyframe; a keyframe's interval ends at time_end.

Revision ID: 0010_keyframes
Revises: 0009_embedding_cache
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0010_keyframes"
down_revision: str | None = "0009_embedding_cache"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("frames") as batch:
        batch.add_column(sa.Column("keyframe_id", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("time_end", sa.Float(), nullable=True))
        batch.create_foreign_key(
            "fk_frames_keyframe_id_frames", "frames", ["keyframe_id"], ["id"], ondelete="SET NULL"
        )
        batch.create_index("ix_frames_keyframe_id", ["keyframe_id"])


def downgrade() -> None:
    with op.batch_alter_table("frames") as batch:
        batch.drop_index("ix_frames_keyframe_id")
        batch.drop_constraint("fk_frames_keyframe_id_frames", type_="foreignkey")
        batch.drop_column("time_end")
        batch.drop_column("keyframe_id")
