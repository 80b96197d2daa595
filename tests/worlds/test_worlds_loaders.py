"""Loaders: counts on the real files (each loaded once per module), AV2 rules on small made-up archives,
format detection, and the MapWorld -> records -> MapWorld round trip."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from worlds_helpers import line, make_world, rect

from model.conventions import BOUNDARY, CENTERLINE, DIVIDER, LAYER_HD, LAYER_SD, PED_CROSSING
from model.geometry.frames import wgs84_to_ego
from model.worlds.av2 import CityFrame, load_av2
from model.worlds.errors import SourceUnavailable, WorldSourceError
from model.worlds.gt import frame_gt
from model.worlds.lanelet2_osm import lanelet2_available, lanelet2_records
from model.worlds.loader import detect_format, load_world
from model.worlds.osm import SKIP_SHORT_ROAD
from model.worlds.stats import world_stats
from model.worlds.world import SYNTHESIZED, MapWorld

AV2_A = "av2/3bffdcff-c3a7-38b6-a0f2-64196d130958"
LANELET2 = "lanelet2/mapping_example.osm"


@pytest.fixture(scope="module")
def av2_world(data: Path) -> MapWorld:
    return load_world(data / AV2_A)


@pytest.fixture(scope="module")
def lanelet2_world(data: Path) -> MapWorld:
    return load_world(data / LANELET2)


@pytest.fixture(scope="module")
def helsinki_hd(data: Path) -> MapWorld:
    return load_world(data / "osm/helsinki.osm.pbf", synthesize_hd=True)


def test_av2_counts(av2_world: MapWorld):
    assert world_stats(av2_world)["counts"] == {
        "ped_crossing": 14,  # the archive's pedestrian_crossings (recounted: test_worlds_loader_counts.py)
        "divider": 41,  # assembled from lane marks by the loader: pinned, no second source
        "boundary": 36,  # likewise
        "lane_centerline": 211,  # the archive's lane_segments (recounted)
    }
    assert av2_world.meta.licence.startswith("CC BY-NC-SA 4.0")
    lanes = av2_world.of(LAYER_HD, CENTERLINE)
    assert sum(bool(e.attributes["successors"]) for e in lanes) > 150


def test_av2_pose_yaw_is_true_north(av2_world: MapWorld, data: Path):
    """A point 10 m ahead of the vehicle in the city (UTM grid) frame lies 10 m straight ahead in the ego
    frame of the converted pose: the grid convergence (~0.6 deg here) is corrected."""
    import pyarrow.feather as feather

    t = feather.read_table(data / AV2_A / "city_SE3_egovehicle.feather").slice(0, 1).to_pylist()[0]
    qw, qx, qy, qz = t["qw"], t["qx"], t["qy"], t["qz"]
    yaw_grid = math.atan2(2 * (qx * qy + qw * qz), 1 - 2 * (qy * qy + qz * qz))
    ahead = np.array([[t["tx_m"] + 10 * math.cos(yaw_grid), t["ty_m"] + 10 * math.sin(yaw_grid)]])
    ll = CityFrame("PIT").to_lonlat(ahead)
    traj = av2_world.trajectory
    assert traj is not None and len(traj) == 2692  # rows of city_SE3_egovehicle.feather (recounted)
    i = int(np.argmin(traj.timestamps_ns - t["timestamp_ns"] != 0))
    x, y = wgs84_to_ego(traj.pose(i), ll[:, 0], ll[:, 1])
    assert float(x[0]) == pytest.approx(10.0 * 0.99969, abs=0.01)  # UTM scale factor near Pittsburgh
    assert float(y[0]) == pytest.approx(0.0, abs=0.01)


def test_av2_gt_along_the_log(av2_world: MapWorld):
    traj = av2_world.trajectory
    assert traj is not None
    g = frame_gt(av2_world, traj.pose(0))
    assert len(g) > 5 and g.points.shape[1:] == (20, 2)


def _archive(tmp_path: Path, lanes: list[dict], areas: list[np.ndarray]) -> Path:
    log = tmp_path / "log"
    (log / "map").mkdir(parents=True)

    def pts(a):
        return [{"x": float(x), "y": float(y), "z": 0.0} for x, y in a]

    doc = {
        "pedestrian_crossings": {},
        "lane_segments": {str(ln["id"]): ln for ln in lanes},
        "drivable_areas": {str(i): {"id": i, "area_boundary": pts(a)} for i, a in enumerate(areas)},
    }
    for ln in lanes:
        ln["left_lane_boundary"], ln["right_lane_boundary"] = pts(ln["left"]), pts(ln["right"])
    (log / "map" / "log_map_archive_x____PIT_city_1.json").write_text(json.dumps(doc, default=lambda o: None))
    return log


def _lane(i: int, left, right, lmark: str, rmark: str, succ=()) -> dict:
    return {
        "id": i, "left": left, "right": right, "left_lane_mark_type": lmark, "right_lane_mark_type": rmark,
        "successors": list(succ), "predecessors": [], "lane_type": "VEHICLE", "is_intersection": False,
    }  # fmt: skip


def test_av2_shared_boundary_once_unpainted_none_and_crop_edges(tmp_path: Path):
    y0, y1, y2 = [(0.0, 0.0), (50.0, 0.0)], [(0.0, 3.5), (50.0, 3.5)], [(0.0, 7.0), (50.0, 7.0)]
    lanes = [
        _lane(1, y1, y0, "DASHED_WHITE", "NONE", succ=[2, 99]),  # 99: not in the crop, dropped
        _lane(2, y1[::-1], y2[::-1], "DASHED_WHITE", "SOLID_WHITE"),  # shares y1, the other way round
    ]
    # Drivable area cut by the crop along x = 30 (a multiple of the 30 m tile): that edge is no boundary.
    log = _archive(tmp_path, lanes, [rect(-10.0, -1.0, 30.0, 8.0)])
    w = load_av2(log)
    divs = w.of(LAYER_HD, DIVIDER)
    assert sorted(e.attributes["mark_type"] for e in divs) == ["DASHED_WHITE", "SOLID_WHITE"]
    (b,) = w.of(LAYER_HD, BOUNDARY)  # one open line: the ring minus its x = 30 side
    assert not np.array_equal(b.xy[0], b.xy[-1])
    assert b.length_m == pytest.approx(40 + 9 + 40, abs=0.2)
    assert {tuple(e.attributes["successors"]) for e in w.of(LAYER_HD, CENTERLINE)} == {(2,), ()}


def test_av2_errors(tmp_path: Path):
    with pytest.raises(WorldSourceError, match="not an Argoverse 2 log"):
        load_av2(tmp_path)
    (tmp_path / "map").mkdir()
    (tmp_path / "map" / "log_map_archive_x____PIT_city_1.json").write_text("{not json")
    with pytest.raises(WorldSourceError, match="not a readable AV2 map archive"):
        load_av2(tmp_path)


def test_lanelet2_counts(lanelet2_world: MapWorld):
    assert world_stats(lanelet2_world)["counts"] == {
        "ped_crossing": 12,  # 4 crosswalk lanelets on the road + 8 zebra markings
        "divider": 187,  # line_thin/thick ways as the loader merges them: pinned, no second source
        "boundary": 563,  # road borders and curbs, likewise
        "lane_centerline": 371,  # every lanelet relation (recounted: test_worlds_loader_counts.py)
    }
    assert lanelet2_world.meta.licence == "BSD-3-Clause"


@pytest.mark.skipif(not lanelet2_available(), reason="the lanelet2 package is not installed")
def test_lanelet2_package_and_xml_paths_agree(data: Path):
    a, b = lanelet2_records(data / LANELET2, True), lanelet2_records(data / LANELET2, False)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.cls, x.attributes) == (y.cls, y.attributes)
        assert np.allclose(x.lonlat, y.lonlat, atol=1e-9)


def test_osm_sd_liechtenstein(data: Path):
    w = load_world(data / "osm/liechtenstein.osm.pbf")
    s = world_stats(w)
    assert s["counts"] == {"centerline": 3942}  # drivable ways (recounted with osmium: test_worlds_loader_counts.py)
    assert s["length_m"]["centerline"] == pytest.approx(479_000, rel=0.01)  # the data README's ~479 km
    assert not w.hd and w.sd[0].attributes["highway"]


def test_osm_synthesized_hd_helsinki(helsinki_hd: MapWorld):
    c = world_stats(helsinki_hd)["counts"]
    assert c["centerline"] == 960  # SD of the synthesized world: pinned from the loader
    assert c["ped_crossing"] > 300 and c["divider"] > 500 and c["boundary"] > 100
    assert helsinki_hd.meta.hd_provenance == SYNTHESIZED and "+synth" in helsinki_hd.meta.version
    assert all(e.attributes.get("synthesized") for e in helsinki_hd.hd)
    assert all(e.layer == LAYER_SD and "synthesized" not in e.attributes for e in helsinki_hd.sd)


def test_osm_finland_sd_keeps_ways_cut_by_the_extract(data: Path):
    world = load_world(data / "osm/finland-test.osm.pbf")
    assert world_stats(world)["counts"] == {"centerline": 207}  # 215 drivable ways cut to 207 runs (recounted)
    # the 8 ways that only touch the extract are counted, not dropped in silence
    assert dict(world.meta.skipped) == {SKIP_SHORT_ROAD: 8}


def test_nuscenes_optional():
    from model.worlds.nuscenes_map import load_nuscenes

    try:
        w = load_nuscenes("boston-seaport")
    except SourceUnavailable as exc:
        pytest.skip(f"nuScenes not available: {exc}")
    assert w.of(LAYER_HD, DIVIDER) and w.of(LAYER_HD, PED_CROSSING) and w.of(LAYER_HD, BOUNDARY)


def test_detect_format_errors(tmp_path: Path):
    with pytest.raises(WorldSourceError, match="no such file"):
        detect_format(tmp_path / "missing.osm")
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(WorldSourceError, match="unknown map format"):
        detect_format(tmp_path / "x.txt")
    with pytest.raises(WorldSourceError, match="not an Argoverse 2 log"):
        detect_format(tmp_path)


def test_round_trip_world_records_world():
    items = [
        (LAYER_HD, PED_CROSSING, rect(-3, -6, 2, 6), {"id": 1}),
        (LAYER_HD, DIVIDER, line((-50, 0), (50, 0)), {"mark_type": "DASHED_WHITE"}),
        (LAYER_HD, BOUNDARY, line((-50, 3.5), (50, 3.5)), {}),
        (LAYER_HD, CENTERLINE, line((-50, -1.75), (50, -1.75)), {"lane_id": 7, "successors": [8]}),
        (LAYER_SD, CENTERLINE, line((-50, 0), (50, 0)), {"highway": "residential", "lanes": "2"}),
    ]
    w = make_world(items)
    recs = w.to_records()
    assert [r.layer for r in recs] == [i[0] for i in items]
    assert np.array_equal(recs[0].lonlat[0], recs[0].lonlat[-1])
    back = MapWorld.from_records(recs, w.meta, origin=w.origin)
    for a, b in zip(w.elements, back.elements, strict=True):
        assert (a.layer, a.cls, a.attributes) == (b.layer, b.cls, b.attributes)
        assert np.array_equal(a.lonlat, b.lonlat)
        assert np.allclose(a.xy, b.xy, atol=1e-6)
    again = MapWorld.from_records(back.to_records(), w.meta, origin=w.origin)
    assert all(np.array_equal(a.xy, b.xy) for a, b in zip(back.elements, again.elements, strict=True))
    pose = w.world_to_pose(1.0, 0.5, 0.2)
    assert np.allclose(frame_gt(w, pose).points, frame_gt(back, pose).points, atol=1e-6)


def test_round_trip_real_world(lanelet2_world: MapWorld):
    back = MapWorld.from_records(lanelet2_world.to_records(), lanelet2_world.meta)
    assert back.origin == lanelet2_world.origin  # the default origin is the records' bbox centre
    assert all(np.array_equal(a.xy, b.xy) for a, b in zip(lanelet2_world.elements, back.elements, strict=True))


def test_near_query(lanelet2_world: MapWorld):
    w = lanelet2_world
    x, y = w.of(LAYER_HD, DIVIDER)[10].xy[0]
    pose = w.world_to_pose(float(x), float(y), 0.0)
    near = w.near(pose, 40.0)
    dist = [shapely.LineString(e.xy).distance(shapely.Point(x, y)) for e in w.elements]
    assert {id(e) for e in near} == {id(e) for e, d in zip(w.elements, dist, strict=True) if d <= 40.0}
    assert all(e.cls == DIVIDER for e in w.near(pose, 40.0, cls=DIVIDER))
