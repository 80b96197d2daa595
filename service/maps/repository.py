"""Imported map sources, their immutable versions and elements (one row each), and the element listing of
GET /v1/elements (imported elements by id, then upload elements by upload and position)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from typing import Any

import orjson
from sqlalchemy import Connection, text

from model.conventions import LAYER_LOCAL
from service.store.dialect import Dialect, aware, box_params, now
from service.store.geometry import encode_lines, morton_order
from service.store.records import BBox, ElementKey, ElementRow, ImportResult, NewElement, StoreConflict
from service.store.rows import content_hash, upload_row_elements

_CHUNK = 5000
# Uploads fetched per round while paging local elements out of a bbox.
_LOCAL_PAGE_UPLOADS = 64


def _attrs(value: Any) -> dict[str, Any] | None:
    if value is None or isinstance(value, dict):
        return value
    return orjson.loads(value)  # type: ignore[no-any-return]


class MapRepository:
    def __init__(self, dialect: Dialect) -> None:
        self.dialect = dialect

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
                    {"n": source, "l": layer, "t": self.dialect.ts(now())},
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
                {
                    "s": src_id,
                    "v": version,
                    "t": self.dialect.ts(now()),
                    "n": len(records),
                    "h": digest,
                    "lic": licence,
                },
            )
            .one()
            .id
        )
        self._insert_elements(conn, layer, records, ver_id, progress=progress)
        conn.execute(text("UPDATE map_sources SET latest_version_id = :v WHERE id = :s"), {"v": ver_id, "s": src_id})
        return ImportResult(source, version, layer, len(records), "imported", ver_id)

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
            self.dialect.insert_elements(conn, layer, version_id, records, chunk, wkbs, bounds)
            if progress:
                progress(len(chunk))
        self.dialect.after_insert_elements(conn, version_id)

    def map_elements(self, conn: Connection, box: BBox, layers: Iterable[str]) -> list[ElementRow]:
        """Imported elements of the latest version of each source whose bbox meets ``box``."""
        layers = list(layers)
        if not layers:
            return []
        frm, where = self.dialect.bbox_join("elements", "e")
        stmt = self.dialect.stmt(
            ("map_elements",),
            lambda: (
                f"SELECT e.id, e.layer, e.cls, {self.dialect.geom_out('e')} AS wkb, e.score, e.attributes, "
                f"s.name AS source, v.version FROM {frm} JOIN map_versions v ON v.id = e.version_id "
                f"JOIN map_sources s ON s.latest_version_id = v.id WHERE {where} AND {self.dialect.in_list('e.layer', 'layers')} "
                # import order: the same elements in the same order on every database and plan, so the same
                # vectors survive the model's prior cap (PriorBench feeds them in the world's order)
                "ORDER BY e.id"
            ),
        )
        rows = conn.execute(stmt, {**box_params(box), "layers": self.dialect.list_param(layers)}).all()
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
        frm, where = self.dialect.bbox_join("elements", "e")
        layer_sql = " AND e.layer = :layer" if layer else ""
        stmt = self.dialect.stmt(
            ("list_elements", layer_sql),
            lambda: (
                f"SELECT e.id, e.layer, e.cls, {self.dialect.geom_out('e')} AS wkb, e.score, e.attributes, "
                f"s.name AS source, v.version, v.imported_at FROM {frm} JOIN map_versions v ON v.id = e.version_id "
                f"JOIN map_sources s ON s.latest_version_id = v.id WHERE {where}{layer_sql} AND e.id > :after "
                "ORDER BY e.id LIMIT :lim"
            ),
        )
        rows = conn.execute(stmt, {**box_params(box), "layer": layer, "after": after_id, "lim": limit}).all()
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
                timestamp=aware(r.imported_at),
            )  # fmt: skip
            for r in rows
        ]

    def _list_local_elements(self, conn: Connection, box: BBox, after: ElementKey, limit: int) -> list[ElementRow]:
        frm, where = self.dialect.bbox_join("uploads", "u", extent=True)
        stmt = self.dialect.stmt(
            ("list_local",),
            lambda: (
                f"SELECT u.id, u.upload_id, {self.dialect.geom_out('u', 'geoms')} AS wkb, u.classes, u.scores, "
                f"u.vehicle_id, u.trip_id, u.ts FROM {frm} WHERE {where} AND u.id >= :after ORDER BY u.id LIMIT :lim"
            ),
        )
        out: list[ElementRow] = []
        first_pk = after.id
        while len(out) < limit:
            rows = conn.execute(stmt, {**box_params(box), "after": first_pk, "lim": _LOCAL_PAGE_UPLOADS}).all()
            for r in rows:
                els, bounds = upload_row_elements(r)
                meets = ((bounds[:, 2] >= box.minlon) & (bounds[:, 0] <= box.maxlon)
                         & (bounds[:, 3] >= box.minlat) & (bounds[:, 1] <= box.maxlat))  # fmt: skip
                seen = {"vehicle_id": r.vehicle_id, "trip_id": r.trip_id, "timestamp": aware(r.ts)}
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
