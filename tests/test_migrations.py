"""Schema migrations on both backends: data written under 0001 reads back the same after upgrading to head,
and a downgrade restores the 0001 layout with the same data."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import shapely
from alembic import command
from sqlalchemy import text
from sqlalchemy.exc import IntegrityError

from service.store import BBox, ElementKey, unit_of_work, upgrade_schema
from service.store.engine import alembic_config
from service.store.geometry import decode_lines
from tests.conftest import BACKENDS, Backend, _make_backend
from tests.test_store_contract import upload

LINES = [np.array([[9.52, 47.14], [9.5201, 47.1401], [9.5202, 47.1401]]), np.array([[9.5203, 47.14], [9.5204, 47.14]])]
BOX = BBox(9.519, 47.139, 9.521, 47.141)


@pytest.fixture(params=BACKENDS)
def old(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Backend]:
    yield from _make_backend(request.param, tmp_path, revision="0001")


def _write_0001(b: Backend) -> None:
    """One upload with two elements and one imported element, written as the 0001 store wrote them."""
    pg = b.name == "postgis"
    geom = "ST_GeomFromWKB(:g, 4326)" if pg else ":g"
    with unit_of_work(b.engine, write=True) as c:
        c.execute(text(
            "INSERT INTO uploads (id, upload_id, vehicle_id, trip_id, ts, lat, lon, yaw, model, received_at, "
            "body_hash, element_count) VALUES (7, 'u7', 'veh', 't', '2026-12-12 10:00:00+00', 47.14, 9.52, 0.1, "
            "'m', '2026-12-12 10:00:01+00', 'h', 2)"
        ))  # fmt: skip
        c.execute(text("INSERT INTO map_sources (id, name, layer, created_at, latest_version_id) "
                       "VALUES (1, 'vendor', 'hd', '2026-12-12 10:00:00+00', 1)"))  # fmt: skip
        c.execute(text("INSERT INTO map_versions (id, source_id, version, imported_at, element_count, content_hash) "
                       "VALUES (1, 1, 'v1', '2026-12-12 10:00:00+00', 1, 'x')"))  # fmt: skip
        rows = [("local", "divider", LINES[0], 0.9, 7, None), ("hd", "boundary", LINES[1], None, None, 1),
                ("local", "ped_crossing", LINES[1], 0.4, 7, None)]  # fmt: skip
        for i, (layer, cls, ll, score, upk, ver) in enumerate(rows, start=1):
            g = shapely.to_wkb(shapely.linestrings(ll))
            x0, y0 = ll.min(axis=0)
            x1, y1 = ll.max(axis=0)
            c.execute(
                text(
                    f"INSERT INTO elements (id, layer, cls, geom, minx, miny, maxx, maxy, score, upload_pk, version_id) "
                    f"VALUES (:id, :l, :c, {geom}, :x0, :y0, :x1, :y1, :s, :u, :v)"
                ),  # fmt: skip
                {
                    "id": i,
                    "l": layer,
                    "c": cls,
                    "g": g,
                    "x0": x0,
                    "y0": y0,
                    "x1": x1,
                    "y1": y1,
                    "s": score,
                    "u": upk,
                    "v": ver,
                },  # fmt: skip
            )
            if not pg:
                c.execute(text("INSERT INTO elements_rtree VALUES (:id, :x0, :x1, :y0, :y1)"),
                          {"id": i, "x0": x0, "x1": x1, "y0": y0, "y1": y1})  # fmt: skip
        if pg:  # the explicit ids above do not advance the sequences
            for table in ("uploads", "elements", "map_sources", "map_versions"):
                c.execute(text(f"SELECT setval(pg_get_serial_sequence('{table}', 'id'), 100)"))


def test_upgrade_moves_upload_elements_into_the_upload_row_and_downgrade_restores(old: Backend) -> None:
    _write_0001(old)
    upgrade_schema(old.url)
    with unit_of_work(old.engine) as c:
        els = old.store.uploads.upload_elements(c, [7])
        assert [(e.cls, e.score, e.index, e.upload_id) for e in els] == [("divider", 0.9, 0, "u7"),
                                                                          ("ped_crossing", 0.4, 1, "u7")]  # fmt: skip
        got = decode_lines([e.wkb for e in els])
        assert np.allclose(got[0], LINES[0]) and np.allclose(got[1], LINES[1])
        listed = old.store.maps.list_elements(c, BOX, None, ElementKey(0, 0), 10)
        assert [(r.layer, r.cls) for r in listed] == [
            ("hd", "boundary"),
            ("local", "divider"),
            ("local", "ped_crossing"),
        ]
        assert old.store.maps.counts(c) == {"hd": 1, "local": 2}
    # new uploads land in the migrated schema
    with unit_of_work(old.engine, write=True) as c:
        assert old.store.uploads.put_upload(c, upload("u8")).created
    command.downgrade(alembic_config(old.url), "0001")
    with old.engine.connect() as c:
        rows = c.execute(text("SELECT cls, score, upload_pk FROM elements WHERE layer = 'local' ORDER BY id")).all()
    assert [(r.cls, r.score) for r in rows[:2]] == [("divider", 0.9), ("ped_crossing", 0.4)] and len(rows) == 4
    assert {r.upload_pk for r in rows[:2]} == {7}
    upgrade_schema(old.url)  # and up again
    with unit_of_work(old.engine) as c:
        assert old.store.maps.counts(c) == {"hd": 1, "local": 4}
        assert [e.cls for e in old.store.uploads.upload_elements(c, [7])] == ["divider", "ped_crossing"]


def test_head_has_no_per_element_upload_rows(old: Backend) -> None:
    upgrade_schema(old.url)
    sql = (
        "SELECT column_name, is_nullable = 'YES' FROM information_schema.columns WHERE table_name = 'elements'"
        if old.name == "postgis" else "SELECT name, \"notnull\" = 0 FROM pragma_table_info('elements')"
    )  # fmt: skip
    with old.engine.connect() as c:
        nullable = {r[0]: bool(r[1]) for r in c.execute(text(sql))}
    assert "upload_pk" not in nullable and nullable["version_id"] is False and nullable["geom"] is False


def test_tables_py_is_what_the_migrations_build(backend: Backend) -> None:
    """service/store/tables.py describes the head schema exactly: alembic autogenerate finds nothing to change."""
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from service.store.tables import autogenerate_includes, metadata

    with backend.engine.connect() as c:
        opts = {"compare_type": True, "include_object": autogenerate_includes(c.dialect.name)}
        diff = compare_metadata(MigrationContext.configure(c, opts=opts), metadata)
    assert diff == [], diff


@pytest.fixture(params=BACKENDS)
def at_0002(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Backend]:
    yield from _make_backend(request.param, tmp_path, revision="0002")


def test_0003_scopes_upload_ids_to_their_vehicle_and_downgrade_restores(at_0002: Backend) -> None:
    """Under 0002 a second vehicle's upload under a taken id conflicts; after 0003 it is its own upload; the
    downgrade restores the global key (and refuses while two vehicles share an id)."""
    b = at_0002
    cols = "upload_id, vehicle_id, trip_id, ts, lat, lon, yaw, model, received_at, body_hash, element_count"
    insert = text(f"INSERT INTO uploads ({cols}) VALUES (:u, :v, 't', '2026-12-12 10:00:00+00', 47.14, 9.52, 0.1, "
                  "'m', '2026-12-12 10:00:01+00', 'h', 0)")  # fmt: skip
    with unit_of_work(b.engine, write=True) as c:
        c.execute(insert, {"u": "shared-id", "v": "veh42"})
    with pytest.raises(IntegrityError), unit_of_work(b.engine, write=True) as c:
        c.execute(insert, {"u": "shared-id", "v": "veh7"})
    upgrade_schema(b.url)
    with unit_of_work(b.engine, write=True) as c:
        c.execute(insert, {"u": "shared-id", "v": "veh7"})
    with pytest.raises(IntegrityError), unit_of_work(b.engine, write=True) as c:
        c.execute(insert, {"u": "shared-id", "v": "veh7"})  # the vehicle's own key is still unique
    with b.engine.connect() as c:
        assert b.store.uploads.get_upload(c, "veh7", "shared-id") is not None
    b.engine.dispose()
    with pytest.raises(RuntimeError, match="several vehicles"):
        command.downgrade(alembic_config(b.url), "0002")
    with unit_of_work(b.engine, write=True) as c:
        c.execute(text("DELETE FROM uploads WHERE vehicle_id = 'veh7'"))
    b.engine.dispose()
    command.downgrade(alembic_config(b.url), "0002")
    with pytest.raises(IntegrityError), unit_of_work(b.engine, write=True) as c:
        c.execute(insert, {"u": "shared-id", "v": "veh7"})
    with unit_of_work(b.engine) as c:
        assert c.execute(text("SELECT vehicle_id FROM uploads")).scalars().all() == ["veh42"]
