"""Batch jobs and cloud-optimized maps (issue 18): ``jobs``, ``job_items``, ``upload_maps``.

``jobs``: one row per submitted job (its key, kind, spec as JSON, state, timings, the runner's heartbeat);
``job_items``: its items (an upload's row id for reencode, 0 for a consolidated region), marked done in the
transaction that writes the item's result. ``upload_maps``: versioned optimized maps of an upload (the served
mapper re-run over the kept sweep; the raw map stays in ``uploads``), geometry as one MultiLineString WKB
blob on both backends (read only by upload id, so no spatial index). The crowd consensus layer needs no table:
it is map layer ``crowd`` in ``elements`` (source ``crowd``), its provenance in the elements' attributes.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_ID = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
_TS = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "upload_maps",
        sa.Column("id", _ID, primary_key=True, autoincrement=True),
        sa.Column("upload_pk", sa.BigInteger(), sa.ForeignKey("uploads.id", ondelete="CASCADE"), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("producer", sa.String(128), nullable=False),
        sa.Column("job_id", sa.BigInteger(), nullable=False),
        sa.Column("created_at", _TS, nullable=False),
        sa.Column("element_count", sa.Integer(), nullable=False),
        sa.Column("geoms", sa.LargeBinary()),
        sa.Column("classes", sa.Text(), nullable=False),
        sa.Column("scores", sa.Text(), nullable=False),
        sa.UniqueConstraint("upload_pk", "version", name="uq_upload_maps_upload_version"),
        sa.UniqueConstraint("job_id", "upload_pk", name="uq_upload_maps_job_upload"),
    )
    op.create_table(
        "jobs",
        sa.Column("id", _ID, primary_key=True, autoincrement=True),
        sa.Column("job_key", sa.String(64), nullable=False, unique=True),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("spec", sa.Text(), nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("created_at", _TS, nullable=False),
        sa.Column("started_at", _TS),
        sa.Column("finished_at", _TS),
        sa.Column("heartbeat_at", _TS),
        sa.Column("runner", sa.String(128)),
        sa.Column("planned", sa.Boolean(), nullable=False),
        sa.Column("error", sa.Text()),
    )
    op.create_index("ix_jobs_state", "jobs", ["state"])
    op.create_table(
        "job_items",
        sa.Column("job_id", sa.BigInteger(), sa.ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("item", sa.BigInteger(), primary_key=True),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("error", sa.Text()),
        sa.Column("seconds", sa.Float()),
        sa.Column("finished_at", _TS),
    )


def downgrade() -> None:
    op.drop_table("job_items")
    op.drop_index("ix_jobs_state", "jobs")
    op.drop_table("jobs")
    op.drop_table("upload_maps")
