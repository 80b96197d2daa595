"""Vehicle uploads in the store: ONE row per upload (its elements as one MultiLineString plus class and score
arrays, see service/store/tables.py), found again by pose (nearby uploads) or by extent (their elements)."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from types import SimpleNamespace
from typing import Any

import orjson
from sqlalchemy import Connection, text

from service.store.dialect import Dialect, aware, now
from service.store.geometry import encode_multiline
from service.store.records import (
    BBox,
    ElementRow,
    NewUpload,
    ServedMap,
    StoreConflict,
    UploadOutcome,
    UploadRow,
)
from service.store.rows import upload_row_elements

UPLOAD_COLS = "id, upload_id, vehicle_id, trip_id, ts, lat, lon, yaw, model, received_at, body_hash, element_count"
_UPLOAD_INSERT = (
    "INSERT INTO uploads (upload_id, vehicle_id, trip_id, ts, lat, lon, yaw, pose, model, received_at, body_hash, "
    "element_count, geoms, classes, scores) VALUES (:upload_id, :vehicle_id, :trip_id, :ts, :lat, :lon, :yaw, "
    "{pose}, :model, :received_at, :body_hash, :n, {geoms}, :classes, :scores) "
    "ON CONFLICT (vehicle_id, upload_id) DO NOTHING RETURNING id"
)


def upload_row(r: Any) -> UploadRow:
    return UploadRow(
        pk=int(r.id),
        upload_id=r.upload_id,
        vehicle_id=r.vehicle_id,
        trip_id=r.trip_id,
        ts=aware(r.ts),
        lat=float(r.lat),
        lon=float(r.lon),
        yaw=float(r.yaw),
        model=r.model,
        received_at=aware(r.received_at),
        body_hash=r.body_hash,
        element_count=int(r.element_count),
    )


class UploadRepository:
    def __init__(self, dialect: Dialect) -> None:
        self.dialect = dialect
        self._put = dialect.stmt(
            ("put_upload",),
            lambda: _UPLOAD_INSERT.format(pose=dialect.point_in("lon", "lat"), geoms=dialect.geom_in("geoms")),
        )

    def put_upload(self, conn: Connection, up: NewUpload) -> UploadOutcome:
        """Store an upload and its elements once. Same id + same body: the stored row; other body: conflict."""
        received = now()
        multi, extent = encode_multiline([e.lonlat for e in up.elements])
        params: dict[str, Any] = {
            "upload_id": up.upload_id, "vehicle_id": up.vehicle_id, "trip_id": up.trip_id, "ts": self.dialect.ts(up.ts),
            "lat": up.lat, "lon": up.lon, "yaw": up.yaw, "model": up.model, "received_at": self.dialect.ts(received),
            "body_hash": up.body_hash, "n": len(up.elements), "geoms": multi,
            "classes": orjson.dumps([e.cls for e in up.elements]).decode(),
            "scores": orjson.dumps([e.score for e in up.elements]).decode(),
        }  # fmt: skip
        row = conn.execute(self._put, params).first()
        if row is None:
            existing = self.get_upload(conn, up.vehicle_id, up.upload_id)
            if existing is None:  # deleted between the two statements; let the client retry
                raise StoreConflict(f"upload {up.upload_id!r} is being written concurrently")
            if existing.body_hash != up.body_hash:
                raise StoreConflict(f"upload_id {up.upload_id!r} exists with a different body")
            return UploadOutcome(existing, created=False)
        pk = int(row.id)
        self.dialect.after_put_upload(conn, pk, up.lon, up.lat, extent)
        stored = UploadRow(up.upload_id, up.vehicle_id, up.trip_id, up.ts, up.lat, up.lon, up.yaw, up.model,
                           up.body_hash, pk=pk, received_at=received, element_count=len(up.elements))  # fmt: skip
        return UploadOutcome(stored, created=True)

    def get_upload(self, conn: Connection, vehicle_id: str, upload_id: str) -> UploadRow | None:
        """An upload by its idempotency key: (vehicle, the vehicle's upload id)."""
        r = conn.execute(
            text(f"SELECT {UPLOAD_COLS} FROM uploads WHERE vehicle_id = :v AND upload_id = :u"),
            {"v": vehicle_id, "u": upload_id},
        ).first()
        return None if r is None else upload_row(r)

    def uploads_with_id(self, conn: Connection, upload_id: str) -> list[UploadRow]:
        """Every vehicle's upload of this id (ids are unique per vehicle only), oldest first."""
        rows = conn.execute(
            text(f"SELECT {UPLOAD_COLS} FROM uploads WHERE upload_id = :u ORDER BY id"), {"u": upload_id}
        ).all()
        return [upload_row(r) for r in rows]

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
        per_vehicle: int | None = None,
        vehicle_id: str | None = None,
    ) -> tuple[list[UploadRow], list[UploadRow]]:
        """Candidates in ``box``: (other trips by approximate distance, same trip latest first).

        ``lon_scale`` = metres per degree of longitude / metres per degree of latitude at the query, so the
        SQL ordering is by (nearly) metric distance, the newest upload first at equal distance (a vehicle that
        drives the same poses again is served its latest map of them); callers re-rank exactly. ``per_vehicle``: at most that
        many of each vehicle's nearest among the others (so one vehicle's many uploads at the query point do not
        crowd everyone else out of the ``limit``). ``vehicle_id``: the same trip is that vehicle's only (trip ids
        are the vehicles' own names).
        """
        frm, where = self.dialect.bbox_join("uploads", "u")
        params: dict[str, Any] = {
            "minlon": box.minlon, "minlat": box.minlat, "maxlon": box.maxlon, "maxlat": box.maxlat,
            "lon": lon, "lat": lat, "k": lon_scale**2, "n": limit, "trip": trip_id or "", "min_ts": self.dialect.ts(min_ts),
            "per_vehicle": per_vehicle, "veh": vehicle_id,
        }  # fmt: skip
        age = " AND u.ts >= :min_ts" if min_ts is not None else ""
        cols = ", ".join(f"u.{c.strip()}" for c in UPLOAD_COLS.split(","))
        dist = "(u.lon - :lon) * (u.lon - :lon) * :k + (u.lat - :lat) * (u.lat - :lat)"
        frm_where = f"FROM {frm} WHERE {where}{age}"
        if per_vehicle is None:
            sql_others = f"SELECT {cols} {frm_where} AND u.trip_id <> :trip ORDER BY {dist}, u.id DESC LIMIT :n"
        else:
            inner = (f"SELECT {cols}, {dist} AS d, ROW_NUMBER() OVER (PARTITION BY u.vehicle_id ORDER BY {dist}, u.id DESC) "
                     f"AS rn {frm_where} AND u.trip_id <> :trip")  # fmt: skip
            outer = ", ".join(f"q.{c.strip()}" for c in UPLOAD_COLS.split(","))
            sql_others = f"SELECT {outer} FROM ({inner}) q WHERE q.rn <= :per_vehicle ORDER BY q.d, q.id DESC LIMIT :n"
        others = conn.execute(
            self.dialect.stmt(("others", age, str(per_vehicle is None)), lambda: sql_others), params
        ).all()
        same: Sequence[Any] = []
        if trip_id:
            own = " AND u.vehicle_id = :veh" if vehicle_id is not None else ""
            same = conn.execute(
                self.dialect.stmt(
                    ("same", age, own),
                    lambda: f"SELECT {cols} {frm_where} AND u.trip_id = :trip{own} ORDER BY u.ts DESC LIMIT :n",
                ),
                params,
            ).all()
        return [upload_row(r) for r in others], [upload_row(r) for r in same]

    def upload_elements(self, conn: Connection, upload_pks: Sequence[int]) -> list[ElementRow]:
        """The elements of these uploads' served maps, in upload order as given, each upload's in its order."""
        return self.served_maps(conn, upload_pks)[0]

    def served_maps(
        self, conn: Connection, upload_pks: Sequence[int]
    ) -> tuple[list[ElementRow], dict[int, tuple[int, str]]]:
        """The newest map of each upload (``newest_maps``): the elements in upload order as given, and per upload
        pk which map was served, (version, producer)."""
        newest = self.newest_maps(conn, upload_pks)
        out: list[ElementRow] = []
        for pk in upload_pks:
            m = newest.get(pk)
            if m is not None:
                out += m.elements
        return out, {pk: (m.version, m.producer) for pk, m in newest.items()}

    def newest_maps(self, conn: Connection, upload_pks: Sequence[int]) -> dict[int, ServedMap]:
        """THE rule for which map of an upload is served (GET /v1/priors, POST /v1/predict, consolidate, GET
        /v1/elements ``map=newest``, the viewer): its newest cloud-optimized version in ``upload_maps``, else the
        raw map it was uploaded with (version 0). Per upload pk found; unknown pks are absent."""
        if not upload_pks:
            return {}
        stmt = self.dialect.stmt(
            ("upload_elements",),
            lambda: (
                f"SELECT u.id, u.upload_id, u.model, {self.dialect.geom_out('u', 'geoms')} AS wkb, u.classes, u.scores, "
                "m.version AS m_version, m.producer AS m_producer, m.job_id AS m_job, m.geoms AS m_wkb, "
                "m.classes AS m_classes, m.scores AS m_scores FROM uploads u LEFT JOIN upload_maps m "
                "ON m.upload_pk = u.id AND m.version = "
                "(SELECT MAX(m2.version) FROM upload_maps m2 WHERE m2.upload_pk = u.id) "
                f"WHERE {self.dialect.in_list('u.id', 'pks')}"
            ),
        )
        out: dict[int, ServedMap] = {}
        for r in conn.execute(stmt, {"pks": self.dialect.list_param(upload_pks)}).all():
            if r.m_version is None:
                els, bounds = upload_row_elements(r)
                out[int(r.id)] = ServedMap(0, r.model, None, els, bounds)
            else:
                opt = SimpleNamespace(id=r.id, upload_id=r.upload_id, wkb=r.m_wkb, classes=r.m_classes,
                                      scores=r.m_scores)  # fmt: skip
                els, bounds = upload_row_elements(opt)
                out[int(r.id)] = ServedMap(int(r.m_version), r.m_producer, int(r.m_job), els, bounds)
        return out

    # ------------------------------------------------------------------------------------------- sweeps
    def put_sweep(self, conn: Connection, upload_pk: int, points: int, columns: int, codec: str, data: bytes,
                  sha256: str) -> bool:  # fmt: skip
        """Keep an upload's sweep once: True when stored now, False when the same sweep was there; another sweep
        for the upload is a conflict."""
        old = conn.execute(text("SELECT sha256 FROM upload_sweeps WHERE upload_pk = :pk"), {"pk": upload_pk}).first()
        if old is not None:
            if old.sha256 != sha256:
                raise StoreConflict("this upload has another sweep already")
            return False
        conn.execute(
            text("INSERT INTO upload_sweeps (upload_pk, points, columns, codec, data, bytes, sha256, received_at) "
                 "VALUES (:pk, :n, :c, :codec, :data, :b, :h, :t)"),
            {"pk": upload_pk, "n": points, "c": columns, "codec": codec, "data": data, "b": len(data), "h": sha256,
             "t": self.dialect.ts(now())},
        )  # fmt: skip
        return True

    def get_sweep(self, conn: Connection, upload_pk: int) -> tuple[int, int, str, bytes] | None:
        r = conn.execute(text("SELECT points, columns, codec, data FROM upload_sweeps WHERE upload_pk = :pk"),
                         {"pk": upload_pk}).first()  # fmt: skip
        return None if r is None else (int(r.points), int(r.columns), str(r.codec), bytes(r.data))

    def sweep_stats(self, conn: Connection) -> tuple[int, int]:
        """Stored sweeps and their compressed bytes."""
        r = conn.execute(text("SELECT COUNT(*) AS n, COALESCE(SUM(bytes), 0) AS b FROM upload_sweeps")).one()
        return int(r.n), int(r.b)
