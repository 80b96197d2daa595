"""Initial schema: keys, map sources and versions, uploads, elements, spatial indexes.

Revision ID: 0001
Revises:
Create Date: 2026-12-12
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from geoalchemy2 import Geometry
from sqlalchemy.dialects.postgresql import JSONB

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _types(pg: bool) -> tuple[sa.types.TypeEngine, sa.types.TypeEngine, sa.types.TypeEngine, sa.types.TypeEngine]:
    if pg:
        return (
            sa.BigInteger(),
            JSONB(),
            Geometry("LINESTRING", srid=4326, spatial_index=False),
            Geometry("POINT", srid=4326, spatial_index=False),
        )
    return sa.Integer(), sa.JSON(), sa.LargeBinary(), sa.LargeBinary()


def upgrade() -> None:
    pg = op.get_bind().dialect.name == "postgresql"
    if pg:
        op.execute("CREATE EXTENSION IF NOT EXISTS postgis")
    id_t, json_t, line_t, point_t = _types(pg)
    tz = sa.DateTime(timezone=True)

    op.create_table(
        "api_keys",
        sa.Column("id", id_t, primary_key=True, autoincrement=True),
        sa.Column("key_hash", sa.String(64), nullable=False, unique=True),
        sa.Column("prefix", sa.String(16), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("vehicle_id", sa.String(64)),
        sa.Column("created_at", tz, nullable=False),
        sa.Column("revoked", sa.Boolean(), nullable=False, server_default=sa.false()),
    )
    op.create_table(
        "map_sources",
        sa.Column("id", id_t, primary_key=True, autoincrement=True),
        sa.Column("name", sa.String(64), nullable=False, unique=True),
        sa.Column("layer", sa.String(8), nullable=False),
        sa.Column("created_at", tz, nullable=False),
        sa.Column("latest_version_id", sa.BigInteger()),
    )
    op.create_table(
        "map_versions",
        sa.Column("id", id_t, primary_key=True, autoincrement=True),
        sa.Column("source_id", sa.BigInteger(), sa.ForeignKey("map_sources.id", ondelete="CASCADE"), nullable=False),
        sa.Column("version", sa.String(64), nullable=False),
        sa.Column("imported_at", tz, nullable=False),
        sa.Column("element_count", sa.Integer(), nullable=False, server_default="0"),
        sa.Column("content_hash", sa.String(64), nullable=False),
        sa.Column("licence", sa.String(200)),
        sa.UniqueConstraint("source_id", "version", name="uq_map_versions_source_version"),
    )
    op.create_table(
        "uploads",
        sa.Column("id", id_t, primary_key=True, autoincrement=True),
        sa.Column("upload_id", sa.String(128), nullable=False, unique=True),
        sa.Column("vehicle_id", sa.String(64), nullable=False),
        sa.Column("trip_id", sa.String(64), nullable=False),
        sa.Column("ts", tz, nullable=False),
        sa.Column("lat", sa.Float(), nullable=False),
        sa.Column("lon", sa.Float(), nullable=False),
        sa.Column("yaw", sa.Float(), nullable=False),
        sa.Column("pose", point_t),
        sa.Column("model", sa.String(128), nullable=False),
        sa.Column("received_at", tz, nullable=False),
        sa.Column("body_hash", sa.String(64), nullable=False),
        sa.Column("element_count", sa.Integer(), nullable=False),
    )
    op.create_index("ix_uploads_trip_ts", "uploads", ["trip_id", "ts"])
    op.create_table(
        "elements",
        sa.Column("id", id_t, primary_key=True, autoincrement=True),
        sa.Column("layer", sa.String(8), nullable=False),
        sa.Column("cls", sa.String(16), nullable=False),
        sa.Column("geom", line_t, nullable=False),
        sa.Column("minx", sa.Float(), nullable=False),
        sa.Column("miny", sa.Float(), nullable=False),
        sa.Column("maxx", sa.Float(), nullable=False),
        sa.Column("maxy", sa.Float(), nullable=False),
        sa.Column("score", sa.Float()),
        sa.Column("attributes", json_t),
        sa.Column("upload_pk", sa.BigInteger(), sa.ForeignKey("uploads.id", ondelete="CASCADE")),
        sa.Column("version_id", sa.BigInteger(), sa.ForeignKey("map_versions.id", ondelete="CASCADE")),
    )
    op.create_index("ix_elements_upload_pk", "elements", ["upload_pk"])
    op.create_index("ix_elements_version_id", "elements", ["version_id"])
    if pg:
        op.execute("CREATE INDEX ix_elements_geom ON elements USING gist (geom)")
        op.execute("CREATE INDEX ix_uploads_pose ON uploads USING gist (pose)")
    else:
        op.execute("CREATE VIRTUAL TABLE elements_rtree USING rtree(id, minx, maxx, miny, maxy)")
        op.execute("CREATE VIRTUAL TABLE uploads_rtree USING rtree(id, minx, maxx, miny, maxy)")


def downgrade() -> None:
    pg = op.get_bind().dialect.name == "postgresql"
    if not pg:
        op.execute("DROP TABLE IF EXISTS uploads_rtree")
        op.execute("DROP TABLE IF EXISTS elements_rtree")
    for name in ("elements", "uploads", "map_versions", "map_sources", "api_keys"):
        op.drop_table(name)
