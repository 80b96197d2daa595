"""The one seam between the two databases: the SQL fragments and bind values where PostGIS and SQLite differ.

PostGIS: ``geometry`` columns with GiST indexes (``&&``), native timestamps and arrays. SQLite: WKB blobs,
R*Tree virtual tables over bounding boxes (kept in step by ``after_*`` hooks), ISO-text timestamps, JSON lists.
Repositories (``service/<domain>/repository.py``) write their SQL once against this interface.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from typing import Any

import orjson
from sqlalchemy import Connection, TextClause, text

from service.store.records import BBox
from service.store.rows import pg_element_params, sqlite_element_rows

_ELEMENT_COLS = "layer, cls, geom, minx, miny, maxx, maxy, score, attributes, version_id"


class Dialect:
    """What both backends share; subclasses say how they differ. Statements are built once per dialect object:
    a constant SQL text lets psycopg prepare it server-side."""

    name: str

    def __init__(self) -> None:
        self._stmts: dict[tuple[str, ...], TextClause] = {}

    def stmt(self, key: tuple[str, ...], build: Callable[[], str]) -> TextClause:
        stmt = self._stmts.get(key)
        if stmt is None:
            stmt = self._stmts[key] = text(build())
        return stmt

    def ts(self, dt: datetime | None) -> datetime | str | None:
        """Bind value of a timestamp."""
        return dt

    def in_list(self, column: str, param: str) -> str:
        raise NotImplementedError

    def list_param(self, values: Sequence[Any]) -> Any:
        raise NotImplementedError

    def bbox_join(self, table: str, alias: str, extent: bool = False) -> tuple[str, str]:
        """(FROM clause, WHERE clause) selecting rows of ``table`` whose bbox meets :minlon..:maxlat: elements
        by their geometry, uploads by their pose or (``extent``) by the extent of their elements."""
        raise NotImplementedError

    def geom_out(self, alias: str, column: str = "geom") -> str:
        """A geometry column read back as WKB."""
        raise NotImplementedError

    def geom_in(self, param: str) -> str:
        """A WKB parameter written to a geometry column."""
        raise NotImplementedError

    def point_in(self, lon: str, lat: str) -> str:
        """A point column value from two parameters (SQLite keeps no point: ``uploads_rtree`` indexes it)."""
        raise NotImplementedError

    def insert_elements(self, conn: Connection, layer: str, version_id: int, records: Sequence[Any], chunk: Any,
                        wkbs: Sequence[bytes], bounds: Any) -> None:  # fmt: skip
        """Insert the element rows ``records[i] for i in chunk`` (their WKB and bounds precomputed)."""
        raise NotImplementedError

    def after_insert_elements(self, conn: Connection, version_id: int) -> None:
        """Index a new map version's elements where the index is not maintained by the database."""

    def after_put_upload(
        self, conn: Connection, pk: int, lon: float, lat: float, extent: tuple[float, float, float, float] | None
    ) -> None:
        """Index a new upload's pose and extent where the index is not maintained by the database."""


class PostGIS(Dialect):
    name = "postgresql"
    # Element rows from two parameters: the scalar columns as one JSON text and all geometries as ONE
    # multi-line WKB, exploded by ST_Dump and joined back by position (psycopg dumps list parameters through
    # slow per-item text escaping; these two are dumped whole).
    _INSERT_ELEMENTS = text(
        f"INSERT INTO elements ({_ELEMENT_COLS}) "
        "SELECT :layer, t.cls, d.geom, ST_XMin(d.geom), ST_YMin(d.geom), ST_XMax(d.geom), ST_YMax(d.geom), t.score, "
        "t.attributes, :version_id FROM "
        "ROWS FROM (json_to_recordset(CAST(:els AS json)) AS (cls text, score float8, attributes jsonb)) "
        "WITH ORDINALITY AS t(cls, score, attributes, n) "
        "JOIN ST_Dump(ST_GeomFromWKB(:multi, 4326)) AS d ON d.path[1] = t.n"
    )

    def in_list(self, column: str, param: str) -> str:
        return f"{column} = ANY(:{param})"

    def list_param(self, values: Sequence[Any]) -> Any:
        return list(values)

    def bbox_join(self, table: str, alias: str, extent: bool = False) -> tuple[str, str]:
        col = "geom" if table == "elements" else "geoms" if extent else "pose"
        return f"{table} {alias}", f"{alias}.{col} && ST_MakeEnvelope(:minlon, :minlat, :maxlon, :maxlat, 4326)"

    def geom_out(self, alias: str, column: str = "geom") -> str:
        return f"ST_AsBinary({alias}.{column})"

    def geom_in(self, param: str) -> str:
        return f"ST_GeomFromWKB(:{param}, 4326)"

    def point_in(self, lon: str, lat: str) -> str:
        return f"ST_SetSRID(ST_MakePoint(:{lon}, :{lat}), 4326)"

    def insert_elements(self, conn: Connection, layer: str, version_id: int, records: Sequence[Any], chunk: Any,
                        wkbs: Sequence[bytes], bounds: Any) -> None:  # fmt: skip
        params = pg_element_params([records[i] for i in chunk])
        conn.execute(self._INSERT_ELEMENTS, {**params, "layer": layer, "version_id": version_id})


class SQLite(Dialect):
    name = "sqlite"
    _INSERT_ELEMENTS = text(
        f"INSERT INTO elements ({_ELEMENT_COLS}) VALUES (:layer, :cls, :wkb, :minx, :miny, :maxx, :maxy, :score, "
        ":attributes, :version_id)"
    )

    def ts(self, dt: datetime | None) -> datetime | str | None:
        # Fixed-width UTC ISO text sorts as time.
        return None if dt is None else dt.astimezone(UTC).isoformat(timespec="microseconds")

    def in_list(self, column: str, param: str) -> str:
        return f"{column} IN (SELECT value FROM json_each(:{param}))"

    def list_param(self, values: Sequence[Any]) -> Any:
        return orjson.dumps(list(values)).decode()

    def bbox_join(self, table: str, alias: str, extent: bool = False) -> tuple[str, str]:
        index = "upload_extents_rtree" if extent else f"{table}_rtree"
        return (
            f"{index} r JOIN {table} {alias} ON {alias}.id = r.id",
            "r.maxx >= :minlon AND r.minx <= :maxlon AND r.maxy >= :minlat AND r.miny <= :maxlat",
        )

    def geom_out(self, alias: str, column: str = "geom") -> str:
        return f"{alias}.{column}"

    def geom_in(self, param: str) -> str:
        return f":{param}"

    def point_in(self, lon: str, lat: str) -> str:
        return "NULL"

    def insert_elements(self, conn: Connection, layer: str, version_id: int, records: Sequence[Any], chunk: Any,
                        wkbs: Sequence[bytes], bounds: Any) -> None:  # fmt: skip
        conn.execute(self._INSERT_ELEMENTS, sqlite_element_rows(records, chunk, wkbs, bounds, layer, version_id))

    def after_insert_elements(self, conn: Connection, version_id: int) -> None:
        conn.execute(
            text("INSERT INTO elements_rtree SELECT id, minx, maxx, miny, maxy FROM elements WHERE version_id = :v"),
            {"v": version_id},
        )

    def after_put_upload(
        self, conn: Connection, pk: int, lon: float, lat: float, extent: tuple[float, float, float, float] | None
    ) -> None:
        conn.execute(
            text("INSERT INTO uploads_rtree (id, minx, maxx, miny, maxy) VALUES (:id, :x, :x, :y, :y)"),
            {"id": pk, "x": lon, "y": lat},
        )
        if extent is not None:
            conn.execute(
                text("INSERT INTO upload_extents_rtree (id, minx, maxx, miny, maxy) VALUES (:id, :x0, :x1, :y0, :y1)"),
                {"id": pk, "x0": extent[0], "y0": extent[1], "x1": extent[2], "y1": extent[3]},
            )


def dialect_for(name: str) -> Dialect:
    """The dialect of an engine's ``dialect.name``."""
    if name == "postgresql":
        return PostGIS()
    if name == "sqlite":
        return SQLite()
    raise ValueError(f"unsupported database dialect: {name}")


def box_params(box: BBox) -> dict[str, float]:
    return {"minlon": box.minlon, "minlat": box.minlat, "maxlon": box.maxlon, "maxlat": box.maxlat}


def now() -> datetime:
    return datetime.now(UTC)


def aware(value: datetime | str) -> datetime:
    """A stored timestamp as an aware UTC datetime (SQLite keeps ISO text; everything stored is UTC)."""
    dt = datetime.fromisoformat(value) if isinstance(value, str) else value
    return dt if dt.tzinfo is not None else dt.replace(tzinfo=UTC)
