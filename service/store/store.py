"""The prior store: one interface over PostGIS and embedded SQLite.

Every method takes the caller's ``Connection`` (its unit of work), so an upload and all its elements, or an
import and all its elements, commit or roll back together. Hot paths are hand-written SQL; the two dialects
differ only in how the bounding-box index is used (PostGIS ``&&`` on a GiST index, SQLite R*Tree tables).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from datetime import UTC, datetime
from typing import Any

import orjson
from sqlalchemy import Connection, TextClause, text

from model.conventions import LAYER_LOCAL
from service.store.geometry import encode_lines, encode_multiline, morton_order
from service.store.records import (
    BBox,
    ElementKey,
    ElementRow,
    ImportResult,
    KeyRow,
    NewElement,
    NewUpload,
    StoreConflict,
    UploadOutcome,
    UploadRow,
)
from service.store.rows import content_hash, pg_element_params, sqlite_element_rows, upload_row_elements

_UPLOAD_COLS = "id, upload_id, vehicle_id, trip_id, ts, lat, lon, yaw, model, received_at, body_hash, element_count"
_CHUNK = 5000
_ELEMENT_COLS = "layer, cls, geom, minx, miny, maxx, maxy, score, attributes, version_id"
# PostGIS element rows from two parameters: the scalar columns as one JSON text and all geometries as ONE
# multi-line WKB, exploded by ST_Dump and joined back by position (psycopg dumps list parameters through
# slow per-item text escaping; these two are dumped whole).
_PG_INSERT_ELEMENTS = text(
    f"INSERT INTO elements ({_ELEMENT_COLS}) "
    "SELECT :layer, t.cls, d.geom, ST_XMin(d.geom), ST_YMin(d.geom), ST_XMax(d.geom), ST_YMax(d.geom), t.score, "
    "t.attributes, :version_id FROM "
    "ROWS FROM (json_to_recordset(CAST(:els AS json)) AS (cls text, score float8, attributes jsonb)) "
    "WITH ORDINALITY AS t(cls, score, attributes, n) "
    "JOIN ST_Dump(ST_GeomFromWKB(:multi, 4326)) AS d ON d.path[1] = t.n"
)
# An upload is ONE row: its elements as one MultiLineString plus class and score arrays (see tables.py).
_UPLOAD_INSERT = (
    "INSERT INTO uploads (upload_id, vehicle_id, trip_id, ts, lat, lon, yaw, pose, model, received_at, body_hash, "
    "element_count, geoms, classes, scores) VALUES (:upload_id, :vehicle_id, :trip_id, :ts, :lat, :lon, :yaw, "
    "{pose}, :model, :received_at, :body_hash, :n, {geoms}, :classes, :scores) "
    "ON CONFLICT (upload_id) DO NOTHING RETURNING id"
)
_PG_PUT_UPLOAD = text(
    _UPLOAD_INSERT.format(pose="ST_SetSRID(ST_MakePoint(:lon, :lat), 4326)", geoms="ST_GeomFromWKB(:geoms, 4326)")
)
_SQLITE_PUT_UPLOAD = text(_UPLOAD_INSERT.format(pose="NULL", geoms=":geoms"))
_SQLITE_INSERT_ELEMENTS = text(
    f"INSERT INTO elements ({_ELEMENT_COLS}) VALUES (:layer, :cls, :wkb, :minx, :miny, :maxx, :maxy, :score, "
    ":attributes, :version_id)"
)
# Uploads fetched per round while paging local elements out of a bbox.
_LOCAL_PAGE_UPLOADS = 64


def _now() -> datetime:
    return datetime.now(UTC)


def _aware(value: datetime | str) -> datetime:
    # SQLite keeps ISO strings (see Store._ts); everything stored is UTC.
    dt = datetime.fromisoformat(value) if isinstance(value, str) else value
    return dt if dt.tzinfo is not None else dt.replace(tzinfo=UTC)


def _upload_row(r: Any) -> UploadRow:
    return UploadRow(
        pk=int(r.id),
        upload_id=r.upload_id,
        vehicle_id=r.vehicle_id,
        trip_id=r.trip_id,
        ts=_aware(r.ts),
        lat=float(r.lat),
        lon=float(r.lon),
        yaw=float(r.yaw),
        model=r.model,
        received_at=_aware(r.received_at),
        body_hash=r.body_hash,
        element_count=int(r.element_count),
    )


def _attrs(value: Any) -> dict[str, Any] | None:
    if value is None or isinstance(value, dict):
        return value
    return orjson.loads(value)  # type: ignore[no-any-return]


class Store:
    """Repository for keys, uploads, map sources/versions and elements."""

    def __init__(self, dialect: str) -> None:
        if dialect not in ("postgresql", "sqlite"):
            raise ValueError(f"unsupported database dialect: {dialect}")
        self.pg = dialect == "postgresql"
        self._stmts: dict[tuple[str, ...], TextClause] = {}

    def _stmt(self, key: tuple[str, ...], build: Callable[[], str]) -> TextClause:
        """Statements are built once per store: a constant SQL text lets psycopg prepare it server-side."""
        stmt = self._stmts.get(key)
        if stmt is None:
            stmt = self._stmts[key] = text(build())
        return stmt

    def _in(self, column: str, param: str) -> str:
        if self.pg:
            return f"{column} = ANY(:{param})"
        return f"{column} IN (SELECT value FROM json_each(:{param}))"

    def _list(self, values: Sequence[Any]) -> Any:
        return list(values) if self.pg else orjson.dumps(list(values)).decode()

    def _ts(self, dt: datetime | None) -> datetime | str | None:
        """Bind value of a timestamp: native on PostGIS; fixed-width UTC ISO text on SQLite (sorts as time)."""
        if dt is None or self.pg:
            return dt
        return dt.astimezone(UTC).isoformat(timespec="microseconds")

    # ---- spatial SQL fragments -------------------------------------------------------------------
    def _bbox_join(self, table: str, alias: str, extent: bool = False) -> tuple[str, str]:
        """(FROM clause, WHERE clause) selecting rows of ``table`` whose bbox meets :minlon..:maxlat: elements
        by their geometry, uploads by their pose or (``extent``) by the extent of their elements."""
        if self.pg:
            col = "geom" if table == "elements" else "geoms" if extent else "pose"
            return (
                f"{table} {alias}",
                f"{alias}.{col} && ST_MakeEnvelope(:minlon, :minlat, :maxlon, :maxlat, 4326)",
            )
        index = "upload_extents_rtree" if extent else f"{table}_rtree"
        return (
            f"{index} r JOIN {table} {alias} ON {alias}.id = r.id",
            "r.maxx >= :minlon AND r.minx <= :maxlon AND r.maxy >= :minlat AND r.miny <= :maxlat",
        )

    def _geom_out(self, alias: str, column: str = "geom") -> str:
        return f"ST_AsBinary({alias}.{column})" if self.pg else f"{alias}.{column}"

    # ---- keys ------------------------------------------------------------------------------------
    def add_key(self, conn: Connection, key_hash: str, prefix: str, role: str, vehicle_id: str | None) -> int:
        row = conn.execute(
            text(
                "INSERT INTO api_keys (key_hash, prefix, role, vehicle_id, created_at, revoked) "
                "VALUES (:h, :p, :r, :v, :t, false) RETURNING id"
            ),
            {"h": key_hash, "p": prefix, "r": role, "v": vehicle_id, "t": self._ts(_now())},
        ).one()
        return int(row.id)

    def find_key(self, conn: Connection, key_hash: str) -> KeyRow | None:
        r = conn.execute(
            text("SELECT id, role, vehicle_id, revoked FROM api_keys WHERE key_hash = :h"), {"h": key_hash}
        ).first()
        return None if r is None else KeyRow(int(r.id), r.role, r.vehicle_id, bool(r.revoked))

    def revoke_key(self, conn: Connection, prefix: str) -> int:
        return conn.execute(text("UPDATE api_keys SET revoked = true WHERE prefix = :p"), {"p": prefix}).rowcount

    # ---- uploads ---------------------------------------------------------------------------------
    def put_upload(self, conn: Connection, up: NewUpload) -> UploadOutcome:
        """Store an upload and its elements once. Same id + same body: the stored row; other body: conflict."""
        received = _now()
        multi, extent = encode_multiline([e.lonlat for e in up.elements])
        params: dict[str, Any] = {
            "upload_id": up.upload_id, "vehicle_id": up.vehicle_id, "trip_id": up.trip_id, "ts": self._ts(up.ts),
            "lat": up.lat, "lon": up.lon, "yaw": up.yaw, "model": up.model, "received_at": self._ts(received),
            "body_hash": up.body_hash, "n": len(up.elements), "geoms": multi,
            "classes": orjson.dumps([e.cls for e in up.elements]).decode(),
            "scores": orjson.dumps([e.score for e in up.elements]).decode(),
        }  # fmt: skip
        row = conn.execute(_PG_PUT_UPLOAD if self.pg else _SQLITE_PUT_UPLOAD, params).first()
        if row is None:
            existing = self.get_upload(conn, up.upload_id)
            if existing is None:  # deleted between the two statements; let the client retry
                raise StoreConflict(f"upload {up.upload_id!r} is being written concurrently")
            if existing.body_hash != up.body_hash:
                raise StoreConflict(f"upload_id {up.upload_id!r} exists with a different body")
            return UploadOutcome(existing, created=False)
        pk = int(row.id)
        if not self.pg:
            conn.execute(
                text("INSERT INTO uploads_rtree (id, minx, maxx, miny, maxy) VALUES (:id, :x, :x, :y, :y)"),
                {"id": pk, "x": up.lon, "y": up.lat},
            )
            if extent is not None:
                conn.execute(
                    text(
                        "INSERT INTO upload_extents_rtree (id, minx, maxx, miny, maxy) VALUES (:id, :x0, :x1, :y0, :y1)"
                    ),
                    {"id": pk, "x0": extent[0], "y0": extent[1], "x1": extent[2], "y1": extent[3]},
                )
        stored = UploadRow(
            pk, up.upload_id, up.vehicle_id, up.trip_id, up.ts, up.lat, up.lon, up.yaw, up.model,
            received, up.body_hash, len(up.elements),
        )  # fmt: skip
        return UploadOutcome(stored, created=True)

    def get_upload(self, conn: Connection, upload_id: str) -> UploadRow | None:
        r = conn.execute(text(f"SELECT {_UPLOAD_COLS} FROM uploads WHERE upload_id = :u"), {"u": upload_id}).first()
        return None if r is None else _upload_row(r)

    def nearby_uploads(
        self,
        conn: Connection,
        box: BBox,
        lon: float,
        lat: float,
        lon_scale: float,
        trip_id: str | None,
        min_ts: datetime | None,
        limit: int,
    ) -> tuple[list[UploadRow], list[UploadRow]]:
        """Candidates in ``box``: (other trips by approximate distance, same trip latest first).

        ``lon_scale`` = metres per degree of longitude / metres per degree of latitude at the query, so the
        SQL ordering is by (nearly) metric distance; callers re-rank exactly.
        """
        frm, where = self._bbox_join("uploads", "u")
        params: dict[str, Any] = {
            "minlon": box.minlon, "minlat": box.minlat, "maxlon": box.maxlon, "maxlat": box.maxlat,
            "lon": lon, "lat": lat, "k": lon_scale**2, "n": limit, "trip": trip_id or "", "min_ts": self._ts(min_ts),
        }  # fmt: skip
        age = " AND u.ts >= :min_ts" if min_ts is not None else ""
        cols = ", ".join(f"u.{c.strip()}" for c in _UPLOAD_COLS.split(","))
        dist = "(u.lon - :lon) * (u.lon - :lon) * :k + (u.lat - :lat) * (u.lat - :lat)"
        frm_where = f"FROM {frm} WHERE {where}{age}"
        others = conn.execute(
            self._stmt(
                ("others", age), lambda: f"SELECT {cols} {frm_where} AND u.trip_id <> :trip ORDER BY {dist} LIMIT :n"
            ),
            params,
        ).all()
        same: Sequence[Any] = []
        if trip_id:
            same = conn.execute(
                self._stmt(
                    ("same", age),
                    lambda: f"SELECT {cols} {frm_where} AND u.trip_id = :trip ORDER BY u.ts DESC LIMIT :n",
                ),
                params,
            ).all()
        return [_upload_row(r) for r in others], [_upload_row(r) for r in same]

    def upload_elements(self, conn: Connection, upload_pks: Sequence[int]) -> list[ElementRow]:
        """The elements of these uploads, in upload order as given, each upload's in its upload order."""
        if not upload_pks:
            return []
        stmt = self._stmt(
            ("upload_elements",),
            lambda: (
                f"SELECT u.id, u.upload_id, {self._geom_out('u', 'geoms')} AS wkb, u.classes, u.scores "
                f"FROM uploads u WHERE {self._in('u.id', 'pks')}"
            ),
        )
        rows = {int(r.id): r for r in conn.execute(stmt, {"pks": self._list(upload_pks)}).all()}
        return [el for pk in upload_pks if pk in rows for el in upload_row_elements(rows[pk])[0]]

    # ---- map sources -----------------------------------------------------------------------------
    def import_map(
        self,
        conn: Connection,
        source: str,
        layer: str,
        version: str,
        records: Sequence[NewElement],
        licence: str | None = None,
        progress: Callable[[int], None] | None = None,
    ) -> ImportResult:
        """Import one version of a map source; idempotent per (source, version), which is immutable."""
        digest = content_hash(records)
        src = conn.execute(text("SELECT id, layer FROM map_sources WHERE name = :n"), {"n": source}).first()
        if src is None:
            src_id = int(
                conn.execute(
                    text("INSERT INTO map_sources (name, layer, created_at) VALUES (:n, :l, :t) RETURNING id"),
                    {"n": source, "l": layer, "t": self._ts(_now())},
                )
                .one()
                .id
            )
        elif src.layer != layer:
            raise StoreConflict(f"source {source!r} holds layer {src.layer!r}, not {layer!r}")
        else:
            src_id = int(src.id)
        ver = conn.execute(
            text("SELECT id, content_hash, element_count FROM map_versions WHERE source_id = :s AND version = :v"),
            {"s": src_id, "v": version},
        ).first()
        if ver is not None:
            if ver.content_hash != digest:
                raise StoreConflict(f"{source} version {version!r} exists with different content")
            return ImportResult(source, version, layer, int(ver.element_count), "unchanged", int(ver.id))
        ver_id = int(
            conn.execute(
                text(
                    "INSERT INTO map_versions (source_id, version, imported_at, element_count, content_hash, licence) "
                    "VALUES (:s, :v, :t, :n, :h, :lic) RETURNING id"
                ),
                {"s": src_id, "v": version, "t": self._ts(_now()), "n": len(records), "h": digest, "lic": licence},
            )
            .one()
            .id
        )
        self._insert_elements(conn, layer, records, ver_id, progress=progress)
        conn.execute(text("UPDATE map_sources SET latest_version_id = :v WHERE id = :s"), {"v": ver_id, "s": src_id})
        return ImportResult(source, version, layer, len(records), "imported", ver_id)

    def list_sources(self, conn: Connection) -> list[dict[str, Any]]:
        rows = conn.execute(
            text(
                "SELECT s.name, s.layer, v.version, v.element_count, v.imported_at FROM map_sources s "
                "LEFT JOIN map_versions v ON v.id = s.latest_version_id ORDER BY s.name"
            )
        ).all()
        return [dict(r._mapping) for r in rows]

    # ---- elements --------------------------------------------------------------------------------
    def _insert_elements(
        self,
        conn: Connection,
        layer: str,
        records: Sequence[NewElement],
        version_id: int,
        progress: Callable[[int], None] | None = None,
    ) -> None:
        if not records:
            return
        wkbs, bounds = encode_lines([r.lonlat for r in records])
        # Written in Z-order so that a window's elements sit on few pages.
        order = morton_order(bounds)
        for lo in range(0, len(order), _CHUNK):
            chunk = order[lo : lo + _CHUNK]
            if self.pg:
                params = pg_element_params([records[i] for i in chunk])
                conn.execute(_PG_INSERT_ELEMENTS, {**params, "layer": layer, "version_id": version_id})
            else:
                conn.execute(
                    _SQLITE_INSERT_ELEMENTS, sqlite_element_rows(records, chunk, wkbs, bounds, layer, version_id)
                )
            if progress:
                progress(len(chunk))
        if not self.pg:
            conn.execute(
                text(
                    "INSERT INTO elements_rtree SELECT id, minx, maxx, miny, maxy FROM elements WHERE version_id = :v"
                ),
                {"v": version_id},
            )

    def map_elements(self, conn: Connection, box: BBox, layers: Iterable[str]) -> list[ElementRow]:
        """Imported elements of the latest version of each source whose bbox meets ``box``."""
        layers = list(layers)
        if not layers:
            return []
        frm, where = self._bbox_join("elements", "e")
        stmt = self._stmt(
            ("map_elements",),
            lambda: (
                f"SELECT e.id, e.layer, e.cls, {self._geom_out('e')} AS wkb, e.score, e.attributes, "
                f"s.name AS source, v.version FROM {frm} JOIN map_versions v ON v.id = e.version_id "
                f"JOIN map_sources s ON s.latest_version_id = v.id WHERE {where} AND {self._in('e.layer', 'layers')}"
            ),
        )
        rows = conn.execute(stmt, {**_box(box), "layers": self._list(layers)}).all()
        return [
            ElementRow(
                int(r.id), r.layer, r.cls, bytes(r.wkb), r.score, _attrs(r.attributes), None, r.source, r.version
            )
            for r in rows
        ]

    def list_elements(
        self, conn: Connection, box: BBox, layer: str | None, after: ElementKey, limit: int
    ) -> list[ElementRow]:
        """Up to ``limit`` raw elements whose bbox meets ``box``, in key order after ``after``: imported map
        elements (latest versions only) by id, then upload elements by (upload, position)."""
        out: list[ElementRow] = []
        if layer != LAYER_LOCAL and after.phase == 0:
            out = self._list_map_elements(conn, box, layer, after.id, limit)
        if layer in (None, LAYER_LOCAL) and len(out) < limit:
            start = after if after.phase == 1 else ElementKey(1, 0, -1)
            out += self._list_local_elements(conn, box, start, limit - len(out))
        return out

    def _list_map_elements(
        self, conn: Connection, box: BBox, layer: str | None, after_id: int, limit: int
    ) -> list[ElementRow]:
        frm, where = self._bbox_join("elements", "e")
        layer_sql = " AND e.layer = :layer" if layer else ""
        stmt = self._stmt(
            ("list_elements", layer_sql),
            lambda: (
                f"SELECT e.id, e.layer, e.cls, {self._geom_out('e')} AS wkb, e.score, e.attributes, "
                f"s.name AS source, v.version, v.imported_at FROM {frm} JOIN map_versions v ON v.id = e.version_id "
                f"JOIN map_sources s ON s.latest_version_id = v.id WHERE {where}{layer_sql} AND e.id > :after "
                "ORDER BY e.id LIMIT :lim"
            ),
        )
        rows = conn.execute(stmt, {**_box(box), "layer": layer, "after": after_id, "lim": limit}).all()
        return [
            ElementRow(
                int(r.id),
                r.layer,
                r.cls,
                bytes(r.wkb),
                r.score,
                _attrs(r.attributes),
                None,
                r.source,
                r.version,
                timestamp=_aware(r.imported_at),
            )
            for r in rows
        ]

    def _list_local_elements(self, conn: Connection, box: BBox, after: ElementKey, limit: int) -> list[ElementRow]:
        frm, where = self._bbox_join("uploads", "u", extent=True)
        stmt = self._stmt(
            ("list_local",),
            lambda: (
                f"SELECT u.id, u.upload_id, {self._geom_out('u', 'geoms')} AS wkb, u.classes, u.scores, "
                f"u.vehicle_id, u.trip_id, u.ts FROM {frm} WHERE {where} AND u.id >= :after ORDER BY u.id LIMIT :lim"
            ),
        )
        out: list[ElementRow] = []
        first_pk = after.id
        while len(out) < limit:
            rows = conn.execute(stmt, {**_box(box), "after": first_pk, "lim": _LOCAL_PAGE_UPLOADS}).all()
            for r in rows:
                els, bounds = upload_row_elements(r)
                meets = ((bounds[:, 2] >= box.minlon) & (bounds[:, 0] <= box.maxlon)
                         & (bounds[:, 3] >= box.minlat) & (bounds[:, 1] <= box.maxlat))  # fmt: skip
                seen = {"vehicle_id": r.vehicle_id, "trip_id": r.trip_id, "timestamp": _aware(r.ts)}
                out += [replace(e, **seen) for e, m in zip(els, meets, strict=True) if m and e.key > after]
            if len(rows) < _LOCAL_PAGE_UPLOADS:
                break
            first_pk = int(rows[-1].id) + 1
        return out[:limit]

    def counts(self, conn: Connection) -> dict[str, int]:
        rows = conn.execute(text("SELECT layer, COUNT(*) AS n FROM elements GROUP BY layer")).all()
        out = {r.layer: int(r.n) for r in rows}
        local = conn.execute(text("SELECT COALESCE(SUM(element_count), 0) FROM uploads")).scalar_one()
        if local:
            out[LAYER_LOCAL] = int(local)
        return out


def _box(box: BBox) -> dict[str, float]:
    return {"minlon": box.minlon, "minlat": box.minlat, "maxlon": box.maxlon, "maxlat": box.maxlat}
