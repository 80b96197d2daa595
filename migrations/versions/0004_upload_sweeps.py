"""LiDAR sweeps kept with uploads: one compressed blob per upload (``PUT /v1/uploads/{upload_id}/sweep``).

``upload_sweeps``: the upload's row id (primary key; the sweep goes with its upload), point and column counts,
the codec (``zlib-f32le``: the (N, C) float32 array, little endian, row-major, zlib-compressed), the compressed
bytes, its sha256 (a retry with the same sweep is a no-op, another sweep a conflict) and when it arrived.
A blob table on both backends (``bytea`` on PostGIS, ``BLOB`` on SQLite), outside the hot ``uploads`` rows.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "upload_sweeps",
        sa.Column(
            "upload_pk",
            sa.BigInteger().with_variant(sa.Integer(), "sqlite"),
            sa.ForeignKey("uploads.id", ondelete="CASCADE"),
            primary_key=True,
        ),  # fmt: skip
        sa.Column("points", sa.Integer(), nullable=False),
        sa.Column("columns", sa.Integer(), nullable=False),
        sa.Column("codec", sa.String(32), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.Column("bytes", sa.Integer(), nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("received_at", sa.DateTime(timezone=True), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("upload_sweeps")
