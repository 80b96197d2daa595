"""A vehicle upload's elements move into the upload's row (one row written per upload, not one per element).

``uploads`` gains ``geoms`` (one MultiLineString, part i = element i), ``classes`` and ``scores`` (JSON arrays in
the same order) and an index on the extent of its elements (PostGIS: GiST on ``geoms``; SQLite:
``upload_extents_rtree``). Existing upload elements are moved there in id order; ``elements`` keeps imported
map elements only, so its ``upload_pk`` goes and ``version_id`` becomes required.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-15
"""

from collections.abc import Sequence

import orjson
import shapely
import sqlalchemy as sa
from alembic import op
from geoalchemy2 import Geometry

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _add_columns(pg: bool) -> None:
    geoms_t = Geometry("MULTILINESTRING", srid=4326, spatial_index=False) if pg else sa.LargeBinary()
    with op.batch_alter_table("uploads") as b:
        b.add_column(sa.Column("geoms", geoms_t))
        b.add_column(sa.Column("classes", sa.Text(), nullable=False, server_default="[]"))
        b.add_column(sa.Column("scores", sa.Text(), nullable=False, server_default="[]"))


def upgrade() -> None:
    bind = op.get_bind()
    pg = bind.dialect.name == "postgresql"
    _add_columns(pg)
    if pg:
        # Stored uncompressed: compressing ~13 kB of coordinates costs more CPU than it saves on these rows.
        op.execute("ALTER TABLE uploads ALTER COLUMN geoms SET STORAGE EXTERNAL")
        op.execute(
            "UPDATE uploads u SET geoms = m.g, classes = m.c, scores = m.s FROM ("
            "SELECT upload_pk, ST_Multi(ST_Collect(geom ORDER BY id)) AS g, "
            "CAST(json_agg(cls ORDER BY id) AS text) AS c, CAST(json_agg(score ORDER BY id) AS text) AS s "
            "FROM elements WHERE upload_pk IS NOT NULL GROUP BY upload_pk) m WHERE u.id = m.upload_pk"
        )
        op.execute("CREATE INDEX ix_uploads_geoms ON uploads USING gist (geoms)")
        op.execute("DELETE FROM elements WHERE upload_pk IS NOT NULL")
        op.drop_column("elements", "upload_pk")  # its index and foreign key go with it
        op.alter_column("elements", "version_id", nullable=False)
        return
    op.execute("CREATE VIRTUAL TABLE upload_extents_rtree USING rtree(id, minx, maxx, miny, maxy)")
    rows = bind.execute(
        sa.text("SELECT upload_pk, cls, geom, score FROM elements WHERE upload_pk IS NOT NULL ORDER BY upload_pk, id")
    ).all()
    by_upload: dict[int, list[sa.Row]] = {}  # type: ignore[type-arg]
    for r in rows:
        by_upload.setdefault(int(r.upload_pk), []).append(r)
    for pk, els in by_upload.items():
        multi = shapely.multilinestrings(list(shapely.from_wkb([bytes(e.geom) for e in els])))
        minx, miny, maxx, maxy = shapely.bounds(multi).tolist()
        bind.execute(
            sa.text("UPDATE uploads SET geoms = :g, classes = :c, scores = :s WHERE id = :id"),
            {
                "g": shapely.to_wkb(multi),
                "c": orjson.dumps([e.cls for e in els]).decode(),
                "s": orjson.dumps([e.score for e in els]).decode(),
                "id": pk,
            },  # fmt: skip
        )
        bind.execute(
            sa.text("INSERT INTO upload_extents_rtree VALUES (:id, :x0, :x1, :y0, :y1)"),
            {"id": pk, "x0": minx, "x1": maxx, "y0": miny, "y1": maxy},
        )
    op.execute("DELETE FROM elements_rtree WHERE id IN (SELECT id FROM elements WHERE upload_pk IS NOT NULL)")
    op.execute("DELETE FROM elements WHERE upload_pk IS NOT NULL")
    with op.batch_alter_table("elements") as b:
        b.drop_index("ix_elements_upload_pk")
        b.drop_column("upload_pk")
        b.alter_column("version_id", existing_type=sa.BigInteger(), nullable=False)


def downgrade() -> None:
    bind = op.get_bind()
    pg = bind.dialect.name == "postgresql"
    with op.batch_alter_table("elements") as b:
        b.alter_column("version_id", existing_type=sa.BigInteger(), nullable=True)
        b.add_column(
            sa.Column(
                "upload_pk",
                sa.BigInteger(),
                sa.ForeignKey("uploads.id", ondelete="CASCADE", name="fk_elements_upload_pk"),
            )
        )
    op.create_index("ix_elements_upload_pk", "elements", ["upload_pk"])
    rows = bind.execute(
        sa.text(
            f"SELECT id, {'ST_AsBinary(geoms)' if pg else 'geoms'} AS g, classes, scores FROM uploads "
            "WHERE geoms IS NOT NULL ORDER BY id"
        )  # fmt: skip
    ).all()
    for r in rows:
        parts = shapely.get_parts(shapely.from_wkb(bytes(r.g)))
        bounds = shapely.bounds(parts)
        for part, cls, score, (minx, miny, maxx, maxy) in zip(
            parts, orjson.loads(r.classes), orjson.loads(r.scores), bounds.tolist(), strict=True
        ):
            geom = "ST_GeomFromWKB(:g, 4326)" if pg else ":g"
            new_id = bind.execute(
                sa.text(
                    f"INSERT INTO elements (layer, cls, geom, minx, miny, maxx, maxy, score, upload_pk) "
                    f"VALUES ('local', :c, {geom}, :x0, :y0, :x1, :y1, :s, :u) RETURNING id"
                ),  # fmt: skip
                {
                    "c": cls,
                    "g": shapely.to_wkb(part),
                    "x0": minx,
                    "y0": miny,
                    "x1": maxx,
                    "y1": maxy,
                    "s": score,
                    "u": int(r.id),
                },  # fmt: skip
            ).scalar_one()
            if not pg:
                bind.execute(
                    sa.text("INSERT INTO elements_rtree VALUES (:id, :x0, :x1, :y0, :y1)"),
                    {"id": new_id, "x0": minx, "x1": maxx, "y0": miny, "y1": maxy},
                )
    if pg:
        op.execute("DROP INDEX IF EXISTS ix_uploads_geoms")
    else:
        op.execute("DROP TABLE IF EXISTS upload_extents_rtree")
    with op.batch_alter_table("uploads") as b:
        b.drop_column("scores")
        b.drop_column("classes")
        b.drop_column("geoms")
