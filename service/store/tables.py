"""Table definitions shared by both backends (PostGIS and embedded SQLite).

The migrations' ``target_metadata`` (``tests/test_migrations.py`` checks that autogenerate finds no difference
on either backend). Geometry is EPSG:4326. On PostGIS geometries are GeoAlchemy2 geometries with GiST indexes; on SQLite they are
WKB in blobs, and R*Tree virtual tables (created by the migrations) index bounding boxes: ``elements_rtree``
(the ``minx..maxy`` of map elements), ``uploads_rtree`` (upload poses) and ``upload_extents_rtree`` (the
extent of each upload's elements). Exact geometry work happens in shapely on both.

Imported map elements are one row each in ``elements``. A vehicle upload's elements are read back only as a
whole map, so they live in the upload's own row (``geoms``: one MultiLineString, part i = element i;
``classes`` / ``scores``: JSON arrays in the same order): one row written per upload instead of one per element.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from geoalchemy2 import Geometry
from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Column,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Table,
    Text,
    UniqueConstraint,
)
from sqlalchemy.dialects.postgresql import JSONB

from model.conventions import STORAGE_EPSG

metadata = MetaData()
# Made by the migrations (or PostGIS) and not described here: SQLite's R*Tree tables and their shadow tables.
_UNMANAGED_TABLE_PREFIXES = ("elements_rtree", "uploads_rtree", "upload_extents_rtree", "spatial_ref_sys")


def autogenerate_includes(dialect: str) -> Callable[..., bool]:
    """Alembic's ``include_object`` on this dialect: every table here, no R*Tree tables, GiST only on PostGIS."""

    def include(obj: Any, name: str | None, type_: str, reflected: bool, compare_to: Any) -> bool:
        table = name if type_ == "table" else getattr(getattr(obj, "table", None), "name", "")
        if table and table.startswith(_UNMANAGED_TABLE_PREFIXES):
            return False
        return not (type_ == "index" and dialect != "postgresql" and obj.dialect_options["postgresql"].get("using"))

    return include


# BIGINT keys on PostGIS; SQLite needs INTEGER PRIMARY KEY to alias its rowid (and the R*Tree id).
Id = BigInteger().with_variant(Integer(), "sqlite")
Json = JSON().with_variant(JSONB(), "postgresql")


def geometry(kind: str) -> Geometry:
    return Geometry(kind, srid=STORAGE_EPSG, spatial_index=False).with_variant(LargeBinary(), "sqlite")


api_keys = Table(
    "api_keys",
    metadata,
    Column("id", Id, primary_key=True, autoincrement=True),
    Column("key_hash", String(64), nullable=False, unique=True),
    Column("prefix", String(16), nullable=False),
    Column("role", String(16), nullable=False),
    Column("vehicle_id", String(64)),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("revoked", Boolean, nullable=False, default=False),
)

map_sources = Table(
    "map_sources",
    metadata,
    Column("id", Id, primary_key=True, autoincrement=True),
    Column("name", String(64), nullable=False, unique=True),
    Column("layer", String(8), nullable=False),
    Column("created_at", DateTime(timezone=True), nullable=False),
    # The only version served; set when an import of a newer version completes.
    Column("latest_version_id", BigInteger),
)

map_versions = Table(
    "map_versions",
    metadata,
    Column("id", Id, primary_key=True, autoincrement=True),
    Column("source_id", BigInteger, ForeignKey("map_sources.id", ondelete="CASCADE"), nullable=False),
    Column("version", String(64), nullable=False),
    Column("imported_at", DateTime(timezone=True), nullable=False),
    Column("element_count", Integer, nullable=False, default=0),
    Column("content_hash", String(64), nullable=False),
    Column("licence", String(200)),
    UniqueConstraint("source_id", "version", name="uq_map_versions_source_version"),
)

uploads = Table(
    "uploads",
    metadata,
    Column("id", Id, primary_key=True, autoincrement=True),
    Column("upload_id", String(128), nullable=False),
    Column("vehicle_id", String(64), nullable=False),
    Column("trip_id", String(64), nullable=False),
    Column("ts", DateTime(timezone=True), nullable=False),
    Column("lat", Float, nullable=False),
    Column("lon", Float, nullable=False),
    Column("yaw", Float, nullable=False),
    Column("pose", geometry("POINT")),
    Column("model", String(128), nullable=False),
    Column("received_at", DateTime(timezone=True), nullable=False),
    Column("body_hash", String(64), nullable=False),
    Column("element_count", Integer, nullable=False),
    Column("geoms", geometry("MULTILINESTRING")),  # NULL when the upload has no elements
    Column("classes", Text, nullable=False),
    Column("scores", Text, nullable=False),
    # The idempotency key is the vehicle's own (migration 0003).
    UniqueConstraint("vehicle_id", "upload_id", name="uq_uploads_vehicle_upload"),
    Index("ix_uploads_trip_ts", "trip_id", "ts"),
    Index("ix_uploads_pose", "pose", postgresql_using="gist"),
    Index("ix_uploads_geoms", "geoms", postgresql_using="gist"),
)

# A LiDAR sweep attached to an upload (migration 0003): one compressed blob per upload.
upload_sweeps = Table(
    "upload_sweeps",
    metadata,
    Column("upload_pk", Id, ForeignKey("uploads.id", ondelete="CASCADE"), primary_key=True),
    Column("points", Integer, nullable=False),
    Column("columns", Integer, nullable=False),
    Column("codec", String(32), nullable=False),
    Column("data", LargeBinary, nullable=False),
    Column("bytes", Integer, nullable=False),
    Column("sha256", String(64), nullable=False),
    Column("received_at", DateTime(timezone=True), nullable=False),
)

elements = Table(
    "elements",
    metadata,
    Column("id", Id, primary_key=True, autoincrement=True),
    Column("layer", String(8), nullable=False),
    Column("cls", String(16), nullable=False),
    Column("geom", geometry("LINESTRING"), nullable=False),
    Column("minx", Float, nullable=False),
    Column("miny", Float, nullable=False),
    Column("maxx", Float, nullable=False),
    Column("maxy", Float, nullable=False),
    Column("score", Float),
    Column("attributes", Json),
    Column("version_id", BigInteger, ForeignKey("map_versions.id", ondelete="CASCADE"), nullable=False),
    Index("ix_elements_version_id", "version_id"),
    Index("ix_elements_geom", "geom", postgresql_using="gist"),
)

# A cloud-optimized map of an upload (migration 0005): the served mapper re-run over its kept sweep with the
# priors the store held then. Versioned per upload (1, 2, ...; the raw map in ``uploads`` is version 0 and stays);
# ``producer`` is the model id; one per (job, upload), so a resumed job cannot write an upload's map twice.
upload_maps = Table(
    "upload_maps",
    metadata,
    Column("id", Id, primary_key=True, autoincrement=True),
    Column("upload_pk", BigInteger, ForeignKey("uploads.id", ondelete="CASCADE"), nullable=False),
    Column("version", Integer, nullable=False),
    Column("producer", String(128), nullable=False),
    Column("job_id", BigInteger, nullable=False),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("element_count", Integer, nullable=False),
    Column("geoms", LargeBinary),  # one MultiLineString WKB (lon/lat), part i = element i; NULL when empty
    Column("classes", Text, nullable=False),
    Column("scores", Text, nullable=False),
    UniqueConstraint("upload_pk", "version", name="uq_upload_maps_upload_version"),
    UniqueConstraint("job_id", "upload_pk", name="uq_upload_maps_job_upload"),
)

# Batch jobs (service/jobs/): one row per job, its items (an upload, a region) one row each. Progress is the
# items' states; an item is marked done in the transaction that writes its result.
jobs = Table(
    "jobs",
    metadata,
    Column("id", Id, primary_key=True, autoincrement=True),
    Column("job_key", String(64), nullable=False, unique=True),
    Column("kind", String(32), nullable=False),
    Column("spec", Text, nullable=False),  # the submitted body, as JSON
    Column("state", String(16), nullable=False),  # pending | running | done | failed | cancelled
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("started_at", DateTime(timezone=True)),
    Column("finished_at", DateTime(timezone=True)),
    Column("heartbeat_at", DateTime(timezone=True)),  # the runner's last sign of life (a stale one is taken over)
    Column("runner", String(128)),
    Column("planned", Boolean, nullable=False, default=False),  # the items are written
    Column("error", Text),
    Index("ix_jobs_state", "state"),
)

job_items = Table(
    "job_items",
    metadata,
    Column("job_id", BigInteger, ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True),
    Column("item", BigInteger, primary_key=True),  # an upload's row id (reencode), 0 (consolidate: the region)
    Column("state", String(16), nullable=False),  # pending | done | failed
    Column("error", Text),
    Column("seconds", Float),
    Column("finished_at", DateTime(timezone=True)),
)
