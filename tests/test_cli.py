"""The priordrive CLI as a user runs it (subprocesses): keys, schema, imports, clear errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from service.repositories import Store
from service.store import BBox, make_engine, unit_of_work
from tests.cli_checks import assert_clear_error
from tests.conftest import DATA_DIR, Backend
from tests.data_required import require_data

LIECHTENSTEIN = DATA_DIR / "osm" / "liechtenstein.osm.pbf"


def cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cli", *args], capture_output=True, text=True, timeout=300,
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
        row = Store("sqlite").keys.find_key(c, hash_key(key))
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
    assert_clear_error(r, "error")


def test_import_geojson_idempotent_and_bad_file(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'g.db'}"
    fc: dict[str, Any] = {"type": "FeatureCollection", "features": [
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
    fc["features"][0]["properties"]["class"] = "lane"
    path.write_text(json.dumps(fc))
    r = cli("import", "geojson", str(path), "--layer", "hd", "--source", "vendor", "--version", "2025", "--db", db)
    assert_clear_error(r, "features[0].properties.class")
    path.write_text("{not json")
    r = cli("import", "geojson", str(path), "--layer", "hd", "--source", "vendor", "--db", db)
    assert_clear_error(r, "malformed JSON")


def test_import_osm_liechtenstein(backend: Backend) -> None:
    require_data("osm/liechtenstein.osm.pbf")
    r = cli("import", "osm", str(LIECHTENSTEIN), "--db", backend.url)
    assert r.returncode == 0, r.stderr
    # 3942: Liechtenstein's drivable highway ways (recounted with osmium in worlds/test_worlds_loader_counts.py)
    assert "imported: 3942 sd elements of osm-liechtenstein-sd" in r.stderr
    r = cli("import", "osm", str(LIECHTENSTEIN), "--db", backend.url)
    assert "unchanged: 3942" in r.stderr
    with unit_of_work(backend.engine) as c:
        rows = backend.store.maps.map_elements(c, BBox(9.50, 47.13, 9.53, 47.15), ["sd"])  # Vaduz
        assert len(rows) > 50
        assert all(r.cls == "centerline" and r.attributes and "highway" in r.attributes for r in rows)
    backend.reset()


AV2_LOG = DATA_DIR / "av2" / "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"
LANELET2 = DATA_DIR / "lanelet2" / "mapping_example.osm"


def test_import_hd_worlds_and_serve_them_as_priors(backend: Backend) -> None:
    require_data(str(AV2_LOG.relative_to(DATA_DIR)))
    require_data(str(LANELET2.relative_to(DATA_DIR)))
    from model.conventions import Window
    from model.geometry import GeoPose
    from model.worlds import load_world
    from service.priors.service import PriorQuery, fused_priors

    r = cli("import", "av2", str(AV2_LOG), "--db", backend.url)
    assert r.returncode == 0 and "hd elements of av2-adcf7d18" in r.stderr, r.stderr
    r = cli("import", "lanelet2", str(LANELET2), "--db", backend.url)
    assert r.returncode == 0 and "hd elements of lanelet2-mapping_example-hd" in r.stderr, r.stderr
    traj = load_world(AV2_LOG).trajectory
    assert traj is not None
    pose = GeoPose(float(traj.lat[0]), float(traj.lon[0]), float(traj.yaw[0]))
    q = PriorQuery(pose, Window(), frozenset({"hd"}), 20, 5.0, 5, None, None)
    with unit_of_work(backend.engine) as c:
        out = fused_priors(c, backend.store, q)
    classes = {e["class"] for e in out["layers"]["hd"]}
    assert {"divider", "boundary"} <= classes
    assert all(abs(x) <= 30.0 + 1e-3 and abs(y) <= 15.0 + 1e-3 for e in out["layers"]["hd"] for x, y in e["points"])
    backend.reset()


CARLA_TOWN = DATA_DIR / "opendrive" / "carla" / "Town02.xodr"


def test_import_opendrive_idempotent_and_bad_file(backend: Backend, tmp_path: Path) -> None:
    require_data("opendrive/carla/Town02.xodr")
    from model.worlds import load_world

    n = len(load_world(CARLA_TOWN).elements)
    r = cli("import", "opendrive", str(CARLA_TOWN), "--db", backend.url)
    assert r.returncode == 0 and f"imported: {n} hd elements of opendrive-Town02-hd" in r.stderr, r.stderr
    r = cli("import", "opendrive", str(CARLA_TOWN), "--db", backend.url)
    assert r.returncode == 0 and f"unchanged: {n} hd elements" in r.stderr, r.stderr
    with unit_of_work(backend.engine) as c:  # the town lies at the file's own geoReference: (0 deg, 0 deg)
        rows = backend.store.maps.map_elements(c, BBox(-0.01, -0.01, 0.01, 0.01), ["hd"])
        assert len(rows) == n and {r.cls for r in rows} == {"divider", "boundary", "centerline"}
    cut = tmp_path / "cut.xodr"
    cut.write_bytes(CARLA_TOWN.read_bytes()[:30000])
    r = cli("import", "opendrive", str(cut), "--db", backend.url)
    assert r.returncode == 2 and "not readable XML" in r.stderr and "Traceback" not in r.stderr
    backend.reset()


def test_db_upgrade_and_unreachable_server(backend: Backend) -> None:
    r = cli("db", "upgrade", "--db", backend.url)
    assert r.returncode == 0 and "schema at head" in r.stderr, r.stderr
    r = cli("db", "upgrade", "--db", "postgresql+psycopg://nobody@127.0.0.1:1/none")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_every_command_reads_a_dataset_as_data_dir() -> None:
    """One convention: a built PriorBench dataset is ``--data DIR`` in every command (docs/conventions.md); the
    only other spelling is the deprecated, hidden positional of ``bench ...``."""
    import typer.main

    from cli.app import app

    def commands(group: Any, path: tuple[str, ...] = ()) -> Any:
        for name, sub in group.commands.items():
            if hasattr(sub, "commands"):
                yield from commands(sub, (*path, name))
            else:
                yield (*path, name), sub

    readers = []
    for path, command in commands(typer.main.get_command(app)):
        for param in command.params:
            if "dataset folder" in (getattr(param, "help", None) or "") and not getattr(param, "hidden", False):
                readers.append(" ".join(path))
                assert param.opts == ["--data"], (path, param.opts)
    assert {"train", "predict", "fleet run", "bench export-gt", "bench frame", "bench subsets"} <= set(readers)
