"""Imported map sources, their immutable versions and elements (one row each), and the element listing of
GET /v1/elements (imported elements by id, then upload elements by upload and position: the raw maps, each
upload's newest map, or every optimized map by its row id)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from typing import Any

import orjson
from sqlalchemy import Connection, text

from model.conventions import LARGE_WINDOW, LAYER_LOCAL, WINDOW_SLACK_M
from model.geometry.frames import metres_to_degrees_lat, metres_to_degrees_lon
from model.geometry.morton import morton_order
from service.store.dialect import Dialect, aware, box_params, now
from service.store.geometry import encode_lines
from service.store.records import (
    MAP_NEWEST,
    MAP_OPTIMIZED,
    MAP_RAW,
    BBox,
    ElementKey,
    ElementRow,
    ImportResult,
    NewElement,
    StoreConflict,
)
from service.store.rows import content_hash, upload_row_elements
from service.uploads.repository import UploadRepository

_CHUNK = 5000
# Uploads fetched per round while paging local elements out of a bbox.
_LOCAL_PAGE_UPLOADS = 64
# How far from its pose any map of an upload reaches: a raw map lies within the default window + the upload
# slack, an optimized one within its model's window (at most the large window). Optimized maps have no spatial
# index of their own: they are found through their upload's pose in the bbox grown by this.
_UPLOAD_REACH_M = LARGE_WINDOW.half_diagonal + WINDOW_SLACK_M
_LATEST = "(SELECT MAX(m2.version) FROM upload_maps m2 WHERE m2.upload_pk = u.id)"


def _grown(box: BBox, m: float) -> BBox:
    """``box`` grown by ``m`` metres on every side (the longitude margin at its pole-most latitude)."""
    dlat = metres_to_degrees_lat(m)
    dlon = metres_to_degrees_lon(m, min(max(abs(box.minlat), abs(box.maxlat)) + dlat, 90.0))
    return BBox(max(box.minlon - dlon, -180.0), max(box.minlat - dlat, -90.0),
                min(box.maxlon + dlon, 180.0), min(box.maxlat + dlat, 90.0))  # fmt: skip


def _attrs(value: Any) -> dict[str, Any] | None:
    if value is None or isinstance(value, dict):
        return value
    return orjson.loads(value)  # type: ignore[no-any-return]


class MapRepository:
    def __init__(self, dialect: Dialect, uploads: UploadRepository) -> None:
        self.dialect = dialect
        self.uploads = uploads  # its newest_maps: the one rule for which map of an upload is served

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
                # write order (the Z-order of a version's boxes): the same elements in the same order on every
                # database and plan, so the same vectors survive the model's prior cap (PriorBench's MapLayer
                # keeps that order)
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
        self, conn: Connection, box: BBox, layer: str | None, after: ElementKey, limit: int, maps: str = MAP_RAW
    ) -> list[ElementRow]:
        """Up to ``limit`` elements whose bbox meets ``box``, in key order after ``after``: imported map elements
        (latest versions only) by id, then upload elements: of the uploads' raw maps (``maps`` raw) or newest maps
        (newest) by (upload, position), or of every optimized map (optimized) by (map row, position)."""
        out: list[ElementRow] = []
        if layer != LAYER_LOCAL and after.phase == 0:
            out = self._list_map_elements(conn, box, layer, after.id, limit)
        if layer in (None, LAYER_LOCAL) and len(out) < limit:
            phase = 2 if maps == MAP_OPTIMIZED else 1
            start = after if after.phase == phase else ElementKey(phase, 0, -1)
            if maps == MAP_RAW:
                out += self._list_local_elements(conn, box, start, limit - len(out))
            else:
                out += self._list_served_elements(conn, box, start, limit - len(out), maps == MAP_OPTIMIZED)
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
                f"u.vehicle_id, u.trip_id, u.ts, u.model, {_LATEST} AS latest FROM {frm} "
                f"WHERE {where} AND u.id >= :after ORDER BY u.id LIMIT :lim"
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
                seen = {"vehicle_id": r.vehicle_id, "trip_id": r.trip_id, "timestamp": aware(r.ts), "map_version": 0,
                        "producer": r.model, "latest_version": int(r.latest or 0)}  # fmt: skip
                out += [replace(e, **seen) for e, m in zip(els, meets, strict=True) if m and e.key > after]
            if len(rows) < _LOCAL_PAGE_UPLOADS:
                break
            first_pk = int(rows[-1].id) + 1
        return out[:limit]

    def _list_served_elements(
        self, conn: Connection, box: BBox, after: ElementKey, limit: int, every_version: bool
    ) -> list[ElementRow]:
        """Elements of each upload's newest map (``UploadRepository.newest_maps``, what GET /v1/priors serves), by
        upload; or (``every_version``) of every optimized map, by its row id. Uploads are found by pose (see
        ``_UPLOAD_REACH_M``); each element is listed when its own bbox meets ``box``."""
        frm, where = self.dialect.bbox_join("uploads", "u")
        cols = "u.id, u.upload_id, u.model, u.vehicle_id, u.trip_id, u.ts"
        if every_version:
            sql = (f"SELECT {cols}, m.id AS m_id, m.version AS m_version, m.producer AS m_producer, m.job_id AS m_job, "
                   f"m.geoms AS wkb, m.classes, m.scores, {_LATEST} AS latest FROM {frm} "
                   f"JOIN upload_maps m ON m.upload_pk = u.id WHERE {where} AND m.id >= :after ORDER BY m.id LIMIT :lim")  # fmt: skip
        else:  # the uploads only: which of their maps is served is newest_maps' rule alone
            sql = f"SELECT {cols} FROM {frm} WHERE {where} AND u.id >= :after ORDER BY u.id LIMIT :lim"
        stmt = self.dialect.stmt(("list_served", MAP_OPTIMIZED if every_version else MAP_NEWEST), lambda: sql)
        search = box_params(_grown(box, _UPLOAD_REACH_M))
        out: list[ElementRow] = []
        first = after.id
        while len(out) < limit:
            rows = conn.execute(stmt, {**search, "after": first, "lim": _LOCAL_PAGE_UPLOADS}).all()
            newest = {} if every_version else self.uploads.newest_maps(conn, [int(r.id) for r in rows])
            for r in rows:
                seen: dict[str, Any] = {"vehicle_id": r.vehicle_id, "trip_id": r.trip_id, "timestamp": aware(r.ts)}
                if every_version:
                    els, bounds = upload_row_elements(r)
                    seen |= {"map_version": int(r.m_version), "producer": r.m_producer, "job_id": int(r.m_job),
                             "latest_version": int(r.latest), "map_pk": int(r.m_id)}  # fmt: skip
                elif (sm := newest.get(int(r.id))) is not None:
                    els, bounds = sm.elements, sm.bounds
                    seen |= {"map_version": sm.version, "producer": sm.producer, "job_id": sm.job_id,
                             "latest_version": sm.version}  # fmt: skip
                else:  # deleted since the page was read
                    continue
                meets = ((bounds[:, 2] >= box.minlon) & (bounds[:, 0] <= box.maxlon)
                         & (bounds[:, 3] >= box.minlat) & (bounds[:, 1] <= box.maxlat))  # fmt: skip
                out += [e for e, m in zip((replace(e, **seen) for e in els), meets, strict=True) if m and e.key > after]
            if len(rows) < _LOCAL_PAGE_UPLOADS:
                break
            first = int(rows[-1].m_id if every_version else rows[-1].id) + 1
        return out[:limit]

    def counts(self, conn: Connection) -> dict[str, int]:
        rows = conn.execute(text("SELECT layer, COUNT(*) AS n FROM elements GROUP BY layer")).all()
        out = {r.layer: int(r.n) for r in rows}
        local = conn.execute(text("SELECT COALESCE(SUM(element_count), 0) FROM uploads")).scalar_one()
        if local:
            out[LAYER_LOCAL] = int(local)
        return out
