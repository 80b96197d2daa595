"""One contract for the store, run on embedded SQLite and on real PostGIS, each test in a rolled-back transaction."""

from __future__ import annotations

from dataclasses import replace
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from sqlalchemy import Connection

from service.store import BBox, ElementKey, NewElement, NewUpload, StoreConflict
from service.store.geometry import decode_lines
from tests.conftest import Backend

T0 = datetime(2026, 12, 12, 10, 0, tzinfo=UTC)


def upload(uid: str, lon: float = 9.52, lat: float = 47.14, trip: str = "t1", ts: datetime = T0, n: int = 2,
           body_hash: str = "h1") -> NewUpload:  # fmt: skip
    els = [NewElement("divider", np.array([[lon, lat], [lon + 1e-4 * (i + 1), lat]]), 0.5) for i in range(n)]
    return NewUpload(uid, "veh42", trip, ts, lat, lon, 0.3, "m1", body_hash, els)


def line(lon: float, lat: float, cls: str = "divider", attrs: dict | None = None) -> NewElement:  # type: ignore[type-arg]
    return NewElement(cls, np.array([[lon, lat], [lon + 2e-4, lat + 1e-4]]), None, attrs)


BOX = BBox(9.519, 47.139, 9.521, 47.141)


def test_upload_stored_once_with_elements(backend: Backend, conn: Connection) -> None:
    s = backend.store
    first = s.uploads.put_upload(conn, upload("u1"))
    assert first.created and first.row.element_count == 2
    again = s.uploads.put_upload(conn, upload("u1"))
    assert not again.created and again.row.pk == first.row.pk
    assert again.row.received_at == first.row.received_at
    rows = s.uploads.upload_elements(conn, [first.row.pk])
    assert [r.cls for r in rows] == ["divider", "divider"]
    coords = decode_lines([r.wkb for r in rows])
    assert np.allclose(coords[0], [[9.52, 47.14], [9.5201, 47.14]])


def test_upload_without_elements(backend: Backend, conn: Connection) -> None:
    s = backend.store
    empty = s.uploads.put_upload(conn, upload("u0", n=0))
    assert empty.created and empty.row.element_count == 0
    assert s.uploads.upload_elements(conn, [empty.row.pk]) == []
    assert s.maps.list_elements(conn, BOX, "local", ElementKey(0, 0), 10) == []
    others, _ = s.uploads.nearby_uploads(conn, BOX, 9.52, 47.14, 0.68, None, None, 10)
    assert [u.upload_id for u in others] == ["u0"]


def test_upload_same_id_other_body_conflicts(backend: Backend, conn: Connection) -> None:
    backend.store.uploads.put_upload(conn, upload("u1"))
    with pytest.raises(StoreConflict):
        backend.store.uploads.put_upload(conn, upload("u1", body_hash="other"))


def test_nearby_uploads_split_by_trip_and_filtered_by_box_and_age(backend: Backend, conn: Connection) -> None:
    s = backend.store
    s.uploads.put_upload(conn, upload("near-other", lon=9.52001, trip="tA"))
    s.uploads.put_upload(conn, upload("near-same-old", lon=9.52002, trip="me", ts=T0))
    s.uploads.put_upload(conn, upload("near-same-new", lon=9.52003, trip="me", ts=T0 + timedelta(seconds=5)))
    s.uploads.put_upload(conn, upload("far", lon=9.60, trip="tA"))
    box = BBox(9.5199, 47.1399, 9.5201 + 1e-4, 47.1401)
    others, same = s.uploads.nearby_uploads(conn, box, 9.52, 47.14, 0.68, "me", None, 10)
    assert [u.upload_id for u in others] == ["near-other"]
    assert [u.upload_id for u in same] == ["near-same-new", "near-same-old"]
    others, same = s.uploads.nearby_uploads(conn, box, 9.52, 47.14, 0.68, "me", T0 + timedelta(seconds=1), 10)
    assert others == [] and [u.upload_id for u in same] == ["near-same-new"]


def test_import_idempotent_and_versions(backend: Backend, conn: Connection) -> None:
    s = backend.store
    v1 = [line(9.52, 47.14, attrs={"k": 1}), line(9.5201, 47.1401)]
    r1 = s.maps.import_map(conn, "vendor", "hd", "2024.1", v1)
    assert (r1.status, r1.elements) == ("imported", 2)
    assert s.maps.import_map(conn, "vendor", "hd", "2024.1", v1).status == "unchanged"
    with pytest.raises(StoreConflict):
        s.maps.import_map(conn, "vendor", "hd", "2024.1", v1[:1])
    with pytest.raises(StoreConflict):
        s.maps.import_map(conn, "vendor", "sd", "2025.1", v1)
    rows = s.maps.map_elements(conn, BOX, ["hd"])
    assert len(rows) == 2 and {r.version for r in rows} == {"2024.1"}
    assert any(r.attributes == {"k": 1} for r in rows)
    s.maps.import_map(conn, "vendor", "hd", "2025.1", [line(9.52, 47.14, cls="boundary")])
    rows = s.maps.map_elements(conn, BOX, ["hd"])
    assert [(r.cls, r.version, r.source) for r in rows] == [("boundary", "2025.1", "vendor")]


def test_map_elements_bbox_and_layer(backend: Backend, conn: Connection) -> None:
    s = backend.store
    s.maps.import_map(conn, "osm", "sd", "v1", [line(9.52, 47.14, "centerline"), line(9.7, 47.3, "centerline")])
    s.maps.import_map(conn, "hd", "hd", "v1", [line(9.52, 47.14)])
    assert len(s.maps.map_elements(conn, BOX, ["sd"])) == 1
    assert len(s.maps.map_elements(conn, BOX, ["sd", "hd"])) == 2
    assert s.maps.map_elements(conn, BBox(0, 0, 1, 1), ["sd", "hd"]) == []


def test_list_elements_pages_in_key_order(backend: Backend, conn: Connection) -> None:
    s = backend.store
    s.maps.import_map(conn, "hd", "hd", "v1", [line(9.52 + i * 1e-6, 47.14) for i in range(7)])
    s.uploads.put_upload(conn, upload("u1"))
    s.uploads.put_upload(conn, upload("u2"))
    seen: list[ElementKey] = []
    after = ElementKey(0, 0)
    for limit in (3, 3, 3, 3, 3):
        page = s.maps.list_elements(conn, BOX, None, after, limit)
        if not page:
            break
        seen += [r.key for r in page]
        after = page[-1].key
    assert len(seen) == 11 and seen == sorted(seen) and len(set(seen)) == 11
    assert [k.phase for k in seen] == [0] * 7 + [1] * 4
    local = s.maps.list_elements(conn, BOX, "local", ElementKey(0, 0), 100)
    assert [(r.upload_id, r.index) for r in local] == [("u1", 0), ("u1", 1), ("u2", 0), ("u2", 1)]
    assert [r.cls for r in s.maps.list_elements(conn, BOX, "hd", ElementKey(0, 0), 100)] == ["divider"] * 7
    # an upload element outside the box is not listed, the one inside is
    far = upload("u3")
    far = replace(far, elements=[far.elements[0], NewElement("boundary", far.elements[1].lonlat + [0.5, 0.0])])
    s.uploads.put_upload(conn, far)
    assert [(r.upload_id, r.index) for r in s.maps.list_elements(conn, BOX, "local", local[-1].key, 100)] == [("u3", 0)]


def test_keys(backend: Backend, conn: Connection) -> None:
    s = backend.store
    kid = s.keys.add_key(conn, "a" * 64, "pd_abcdefgh", "vehicle", "veh42")
    row = s.keys.find_key(conn, "a" * 64)
    assert row is not None and row.id == kid and row.role == "vehicle" and row.vehicle_id == "veh42"
    assert s.keys.find_key(conn, "b" * 64) is None
    assert s.keys.revoke_key(conn, "pd_abcdefgh") == 1
    assert s.keys.find_key(conn, "a" * 64).revoked  # type: ignore[union-attr]
