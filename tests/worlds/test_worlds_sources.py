"""AV2 forecasting scenarios, the six AV2 cities, and the Lanelet2 tagging styles of the real files.

Expected counts are derived here from the files themselves (pyarrow, json, xml.etree), not copied from the
loaders' output."""

from __future__ import annotations

import collections
import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import shapely
from typer.testing import CliRunner

from cli.app import app
from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, PED_CROSSING
from model.worlds.av2 import CITY_ORIGINS, FORECASTING, FORECASTING_CITIES, CityFrame, av2_layout
from model.worlds.errors import WorldSourceError
from model.worlds.gt import frame_gt
from model.worlds.lanelet2_osm import lanelet2_available, lanelet2_world_parts
from model.worlds.loader import detect_format, load_world
from model.worlds.stats import world_stats
from model.worlds.world import MapWorld

FORECAST = {
    "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca": ("PIT", 40.4418),
    "0a0af725-fbc3-41de-b969-3be718f694e2": ("ATX", 30.2746),
}
NEW_LANELET2 = [
    "istanbul-autoware.osm",
    "tfhrc-mclean.osm",
    "borregas-ave.osm",
    *(f"aachen-tactics2d/inD_{i}.osm" for i in range(1, 5)),
    *(f"aachen-tactics2d/rounD_{i}.osm" for i in range(3)),
]


def _scenario_rows(folder: Path) -> list[dict]:
    import pyarrow.parquet as pq

    return pq.read_table(next(folder.glob("scenario_*.parquet"))).to_pylist()


# ------------------------------------------------------------------------------------------ AV2
@pytest.mark.parametrize("city", sorted(CITY_ORIGINS))
def test_av2_city_zone_is_the_standard_utm_zone_and_origin_maps_back(city: str):
    lat, lon, zone = CITY_ORIGINS[city]
    assert zone == math.floor((lon + 180.0) / 6.0) + 1  # no city lies in a UTM exception zone
    ll = CityFrame(city).to_lonlat(np.zeros((1, 2)))
    assert ll[0] == pytest.approx([lon, lat], abs=1e-9)
    assert city in FORECASTING_CITIES.values()


@pytest.mark.parametrize("scenario", sorted(FORECAST))
def test_av2_forecasting_scenario(data: Path, scenario: str):
    folder = data / "av2-forecasting" / scenario
    city, lat0 = FORECAST[scenario]
    assert detect_format(folder) == "av2" and av2_layout(folder) == FORECASTING
    w = load_world(folder)
    doc = json.loads(next(folder.glob("log_map_archive_*.json")).read_text())
    c = world_stats(w)["counts"]
    assert c["ped_crossing"] == len(doc["pedestrian_crossings"])
    assert c["lane_centerline"] == len(doc["lane_segments"])
    assert c["divider"] > 0 and c["boundary"] > 0
    assert abs(w.origin[0] - lat0) < 0.05 and city in w.meta.version
    rows = _scenario_rows(folder)
    ego = sorted((r for r in rows if r["track_id"] == "AV"), key=lambda r: r["timestep"])
    tr = w.trajectory
    assert tr is not None and len(tr) == len(ego)
    assert np.all(np.diff(tr.timestamps_ns) == 100_000_000)  # 10 Hz
    # Real poses on the map: the ego drives on lane centerlines, and its heading is its direction of motion.
    x, y, yaw = w.geo_to_world(tr.lat, tr.lon, tr.yaw)
    lanes = shapely.MultiLineString([e.xy for e in w.of(LAYER_HD, CENTERLINE)])
    assert max(lanes.distance(shapely.Point(a, b)) for a, b in zip(x, y, strict=True)) < 1.0
    step = np.diff(np.stack([x, y], 1), axis=0)
    moving = np.linalg.norm(step, axis=1) > 0.3
    err = np.angle(np.exp(1j * (np.arctan2(step[:, 1], step[:, 0]) - yaw[:-1])))[moving]
    assert moving.sum() > 10 and np.degrees(np.median(np.abs(err))) < 2.0
    # Agents: every other track, with its type, per timestep.
    a = w.agents
    assert a is not None and len(a) == len(rows) - len(ego) and "AV" not in set(a.track_id.tolist())
    tracks = collections.Counter(
        r["object_type"] for r in {r["track_id"]: r for r in rows if r["track_id"] != "AV"}.values()
    )
    assert world_stats(w)["agents"] == dict(sorted(tracks.items()))
    first = a.at(int(tr.timestamps_ns[0]))
    assert len(first) == sum(r["timestep"] == 0 and r["track_id"] != "AV" for r in rows)
    ax, ay, _ = first.in_world(w)
    assert np.all(np.hypot(ax - x[0], ay - y[0]) < 300.0)  # the scenario's neighbourhood
    assert len(frame_gt(w, tr.pose(0))) > 3


def test_av2_forecasting_city_from_the_parquet(data: Path, tmp_path: Path):
    """The city comes from the parquet's ``city`` column: the same scenario labelled washington-dc lands in
    Washington's frame; an unknown city is a clear error."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    src = data / "av2-forecasting" / "0a0af725-fbc3-41de-b969-3be718f694e2"
    for city, expect in (("washington-dc", "WDC"), ("atlantis", None)):
        dst = tmp_path / city
        dst.mkdir()
        (dst / "log_map_archive_x.json").write_bytes(next(src.glob("log_map_archive_*.json")).read_bytes())
        t = pq.read_table(next(src.glob("scenario_*.parquet")))
        t = t.set_column(t.schema.get_field_index("city"), "city", pa.array([city] * t.num_rows))
        pq.write_table(t, dst / "scenario_x.parquet")
        if expect is None:
            with pytest.raises(WorldSourceError, match="city column"):
                load_world(dst)
            r = CliRunner().invoke(app, ["world", "stats", str(dst)])
            assert r.exit_code == 2 and "Traceback" not in r.output
            continue
        w = load_world(dst)
        lat, lon, _ = CITY_ORIGINS[expect]
        assert abs(w.origin[0] - lat) < 0.05 and abs(w.origin[1] - lon) < 0.05


def test_world_stats_cli_on_forecasting(data: Path):
    folder = data / "av2-forecasting" / "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"
    r = CliRunner().invoke(app, ["world", "stats", str(folder), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["agents"]["pedestrian"] > 0 and "forecasting" in s["notes"][0]
    assert s["skipped"]["lane boundary marked NONE (unpainted: no divider)"] == sum(
        ln[f"{side}_lane_mark_type"] == "NONE"
        for ln in json.loads(next(folder.glob("log_map_archive_*.json")).read_text())["lane_segments"].values()
        for side in ("left", "right")
    )


# ------------------------------------------------------------------------------------------ Lanelet2
def _xml(path: Path) -> ET.Element:
    return ET.fromstring(path.read_bytes().lstrip())


def _tags(el: ET.Element) -> dict[str, str]:
    return {t.get("k", ""): t.get("v", "") for t in el.iter("tag")}


def _ways_of(root: ET.Element, types: set[str]) -> set[int]:
    nodes = {n.get("id") for n in root.iter("node")}
    return {
        int(w.get("id", "0"))
        for w in root.iter("way")
        if _tags(w).get("type") in types and sum(nd.get("ref") in nodes for nd in w.iter("nd")) >= 2
    }


def _ids(world: MapWorld, cls: str) -> set[int]:
    return {int(e.attributes["id"]) for e in world.of(LAYER_HD, cls) if "lanelet_id" not in e.attributes}


@pytest.fixture(scope="module")
def l2(data: Path) -> dict[str, MapWorld]:
    return {name: load_world(data / "lanelet2" / name) for name in NEW_LANELET2}


def test_lanelet2_road_border_style_istanbul(l2: dict[str, MapWorld], data: Path):
    root = _xml(data / "lanelet2/istanbul-autoware.osm")
    w = l2["istanbul-autoware.osm"]
    assert _ids(w, BOUNDARY) == _ways_of(root, {"road_border"})
    assert _ids(w, DIVIDER) == _ways_of(root, {"line_thin", "line_thick"})
    crosswalks = [r for r in root.iter("relation") if _tags(r).get("subtype") == "crosswalk"]
    assert world_stats(w)["counts"]["ped_crossing"] == len(crosswalks)
    assert w.meta.licence == "Apache-2.0"


@pytest.mark.parametrize("name", [n for n in NEW_LANELET2 if "aachen" in n])
def test_lanelet2_curbstone_style_aachen(l2: dict[str, MapWorld], data: Path, name: str):
    root = _xml(data / "lanelet2" / name)
    w = l2[name]
    assert _ids(w, BOUNDARY) == _ways_of(root, {"road_border", "curbstone"})
    assert _ids(w, DIVIDER) == _ways_of(root, {"line_thin", "line_thick"})
    assert w.meta.licence == "GPL-3.0"
    # tactics2d chains several ways into one bound, which Lanelet2 cannot read: counted, not dropped silently.
    multi = len(
        [
            r
            for r in root.iter("relation")
            if _tags(r).get("type") == "lanelet"
            and sorted(
                m.get("role", "")
                for m in r.iter("member")
                if m.get("type") == "way" and m.get("role") in ("left", "right")
            )
            != ["left", "right"]
        ]
    )
    assert dict(w.meta.skipped).get("lanelet without exactly one left and one right bound", 0) == multi


def test_lanelet2_solid_lines_as_kerbs_mclean(l2: dict[str, MapWorld], data: Path):
    """No road_border/curbstone in the file: a solid line_thin with lanes on one side only is a kerb. The
    outermost solid line of the road (the one farthest from the lane network's centre on a cross-section)
    must be a boundary, a dashed line never is."""
    root = _xml(data / "lanelet2/tfhrc-mclean.osm")
    w = l2["tfhrc-mclean.osm"]
    assert not _ways_of(root, {"road_border", "curbstone"})
    solid = {int(x.get("id", "0")) for x in root.iter("way") if _tags(x).get("subtype") == "solid"}
    dashed = {int(x.get("id", "0")) for x in root.iter("way") if _tags(x).get("subtype") == "dashed"}
    bnd, div = _ids(w, BOUNDARY), _ids(w, DIVIDER)
    assert bnd | div == solid | dashed and not bnd & div and not bnd & dashed
    # A way used as a bound by two lanelets has lanes on both sides: never a kerb.
    uses = collections.Counter(
        int(m.get("ref", "0"))
        for r in root.iter("relation")
        if _tags(r).get("type") == "lanelet"
        for m in r.iter("member")
        if m.get("role") in ("left", "right")
    )
    assert not {i for i, n in uses.items() if n >= 2} & bnd
    assert 0 < len(bnd) < len(solid)
    # Kerbs are mostly the outside. Known limit (docs/worlds.md): the rule classifies whole lines, so a lane
    # bound that runs past a junction mouth, one-sided over most of its length, stays a kerb where junction
    # lanes cross it (42 of 132 kerbs have a lane centre within 1 m of their middle, measured).
    lanes = shapely.MultiLineString([e.xy for e in w.of(LAYER_HD, CENTERLINE)])
    on = [
        lanes.distance(shapely.LineString(e.xy).interpolate(0.5, normalized=True)) < 1.0
        for e in w.of(LAYER_HD, BOUNDARY)
    ]
    assert sum(on) < len(on) / 2
    assert any("one side only" in n for n in w.meta.notes)


def test_lanelet2_leading_blank_lines_and_untyped_bounds_borregas(l2: dict[str, MapWorld], data: Path):
    path = data / "lanelet2/borregas-ave.osm"
    assert path.read_bytes()[:1].isspace()  # the style under test: blank lines before <?xml
    root = _xml(path)
    w = l2["borregas-ave.osm"]
    lanelets = [r for r in root.iter("relation") if _tags(r).get("type") == "lanelet"]
    assert world_stats(w)["counts"]["lane_centerline"] == len(lanelets)
    assert world_stats(w)["counts"]["ped_crossing"] == sum(_tags(r).get("subtype") == "crosswalk" for r in lanelets)
    assert any("leading blank lines" in n for n in w.meta.notes)
    # All bounds are untyped: the outer ones become boundaries, the inner ones are counted (paint unknown).
    bounds = {int(m.get("ref", "0")) for r in lanelets for m in r.iter("member") if m.get("role") in ("left", "right")}
    bnd = _ids(w, BOUNDARY)
    assert bnd and bnd <= bounds and not w.of(LAYER_HD, DIVIDER)
    assert len(bnd) + dict(w.meta.skipped)["untyped lanelet bound between lanelets (paint unknown)"] <= len(bounds)
    assert 35.0 < w.origin[0] < 36.0  # Tokyo, as the file says


@pytest.mark.parametrize("variant", ["empty", "shifted"])
def test_lanelet2_local_xy_when_latlon_empty_or_wrong(data: Path, tmp_path: Path, variant: str):
    """Istanbul carries lat/lon and local_x/local_y (MGRS 35TPF). With lat/lon emptied or moved 1 km, the
    loader takes local_x/local_y and gives the same map."""
    src = data / "lanelet2/istanbul-autoware.osm"
    root = _xml(src)
    for n in root.iter("node"):
        if variant == "empty":
            n.set("lat", "")
            n.set("lon", "")
        else:
            n.set("lat", repr(float(n.get("lat", "0")) + 0.01))
    path = tmp_path / "istanbul.osm"
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    ref = lanelet2_world_parts(src, False)[0]
    paths = [False, True] if lanelet2_available() else [False]
    for use in paths:
        recs, unread, notes = lanelet2_world_parts(path, use)
        assert any("local_x/local_y" in n and "used" in n for n in notes)
        assert len(recs) == len(ref)
        for a, b in zip(recs, ref, strict=True):
            assert (a.cls, a.attributes) == (b.cls, b.attributes)
            assert np.allclose(a.lonlat, b.lonlat, atol=1e-8)  # ~1 mm
        assert "node without usable coordinates" not in unread


@pytest.mark.skipif(not lanelet2_available(), reason="the lanelet2 package is not installed")
@pytest.mark.parametrize("name", NEW_LANELET2)
def test_lanelet2_package_and_xml_paths_agree_on_new_files(data: Path, name: str):
    a, b = lanelet2_world_parts(data / "lanelet2" / name, True), lanelet2_world_parts(data / "lanelet2" / name, False)
    assert a[1] == b[1] and a[2] == b[2]
    assert len(a[0]) == len(b[0])
    for x, y in zip(a[0], b[0], strict=True):
        assert (x.cls, x.attributes) == (y.cls, y.attributes)
        assert np.allclose(x.lonlat, y.lonlat, atol=1e-9)


@pytest.mark.parametrize("name", [*NEW_LANELET2, "mapping_example.osm"])
def test_lanelet2_nothing_dropped_silently(data: Path, name: str):
    """Every way is an element, or counted; every relation is a loaded lanelet, or counted."""
    root = _xml(data / "lanelet2" / name)
    w = load_world(data / "lanelet2" / name)
    u = dict(w.meta.skipped)
    from_ways = sum(
        1
        for e in w.hd
        if e.cls in (DIVIDER, BOUNDARY) or (e.cls == PED_CROSSING and e.attributes["from"] != "crosswalk")
    )
    way_reasons = sum(n for k, n in u.items() if k.startswith(("linestring", "untyped")))
    assert from_ways + way_reasons == len(root.findall("way"))
    lanes = len(w.of(LAYER_HD, CENTERLINE))
    rel_reasons = sum(n for k, n in u.items() if k.startswith(("relation", "lanelet")))
    assert lanes + rel_reasons == len(root.findall("relation"))
