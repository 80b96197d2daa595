"""The priordrive CLI as a user runs it (subprocesses): keys, schema, imports, clear errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from service.store import BBox, make_engine, unit_of_work
from service.store.store import Store
from tests.conftest import DATA_DIR, Backend

LIECHTENSTEIN = DATA_DIR / "osm" / "liechtenstein.osm.pbf"


def cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args], capture_output=True, text=True, timeout=300,
        env={**os.environ, **(env or {})},
    )  # fmt: skip


def test_keys_create_prints_the_key_last(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'k.db'}"
    r = cli("keys", "create", "--role", "vehicle", "--vehicle-id", "veh42", "--db", db)
    assert r.returncode == 0, r.stderr
    key = r.stdout.strip().splitlines()[-1]
    assert key.startswith("pd_") and len(key) > 40
    engine = make_engine(db)
    from service.auth.keys import hash_key

    with unit_of_work(engine) as c:
        row = Store("sqlite").find_key(c, hash_key(key))
    assert row is not None and row.role == "vehicle" and row.vehicle_id == "veh42"
    assert key not in (tmp_path / "k.db").read_bytes().decode("latin-1")  # stored hashed only


@pytest.mark.parametrize(
    "args",
    [
        ["keys", "create", "--role", "admin"],
        ["keys", "create", "--role", "vehicle"],
        ["keys", "create", "--role", "ops", "--vehicle-id", "v1"],
        ["import", "osm", "/no/such/file.pbf"],
        ["import", "geojson", "/no/such.json", "--layer", "hd", "--source", "s"],
        ["import", "geojson", "/no/such.json", "--layer", "local", "--source", "s"],
    ],
)
def test_cli_errors_are_clear(tmp_path: Path, args: list[str]) -> None:
    r = cli(*args, "--db", f"sqlite:///{tmp_path / 'e.db'}")
    assert r.returncode == 2
    assert "error" in r.stderr.lower() and "Traceback" not in r.stderr


def test_import_geojson_idempotent_and_bad_file(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'g.db'}"
    fc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"class": "divider", "colour": "white"},
         "geometry": {"type": "LineString", "coordinates": [[9.52, 47.14], [9.5201, 47.14]]}},
        {"type": "Feature", "properties": {"class": "ped_crossing"},
         "geometry": {"type": "Polygon", "coordinates": [[[9.52, 47.14], [9.5201, 47.14], [9.5201, 47.1401],
                                                          [9.52, 47.14]]]}}]}  # fmt: skip
    path = tmp_path / "hd.geojson"
    path.write_text(json.dumps(fc))
    r = cli("import", "geojson", str(path), "--layer", "hd", "--source", "vendor", "--version", "2024", "--db", db)
    assert r.returncode == 0 and "imported: 2" in r.stderr, r.stderr
    r = cli("import", "geojson", str(path), "--layer", "hd", "--source", "vendor", "--version", "2024", "--db", db)
    assert r.returncode == 0 and "unchanged: 2" in r.stderr
    fc["features"][0]["properties"]["class"] = "centerline"
    path.write_text(json.dumps(fc))
    r = cli("import", "geojson", str(path), "--layer", "hd", "--source", "vendor", "--version", "2025", "--db", db)
    assert r.returncode == 2 and "features[0].properties.class" in r.stderr
    path.write_text("{not json")
    r = cli("import", "geojson", str(path), "--layer", "hd", "--source", "vendor", "--db", db)
    assert r.returncode == 2 and "malformed JSON" in r.stderr


@pytest.mark.skipif(not LIECHTENSTEIN.is_file(), reason=f"real OSM data not found under {DATA_DIR}")
def test_import_osm_liechtenstein(backend: Backend) -> None:
    r = cli("import", "osm", str(LIECHTENSTEIN), "--db", backend.url)
    assert r.returncode == 0, r.stderr
    assert "imported: 3942 sd elements" in r.stderr
    r = cli("import", "osm", str(LIECHTENSTEIN), "--db", backend.url)
    assert "unchanged: 3942" in r.stderr
    with unit_of_work(backend.engine) as c:
        rows = backend.store.map_elements(c, BBox(9.50, 47.13, 9.53, 47.15), ["sd"])  # Vaduz
        assert len(rows) > 50
        assert all(r.cls == "centerline" and r.attributes and "highway" in r.attributes for r in rows)
    backend.reset()


def test_db_upgrade_and_unreachable_server(backend: Backend) -> None:
    r = cli("db", "upgrade", "--db", backend.url)
    assert r.returncode == 0 and "schema at head" in r.stderr, r.stderr
    r = cli("db", "upgrade", "--db", "postgresql+psycopg://nobody@127.0.0.1:1/none")
    assert r.returncode == 2 and "Traceback" not in r.stderr
