"""The prior loop through real HTTP: uploads (idempotent), fused priors in the ego frame, raw elements."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import httpx
import numpy as np

from model.conventions import SERVED_LAYERS
from model.geometry import GeoPose
from service.auth.keys import Role
from service.maps.importers import run_import
from service.store import NewElement
from tests.conftest import Live
from tests.geodesy import ego_to_lonlat, lonlat_line, lonlat_to_ego
from tests.helpers import table_counts, upload_body
from tests.servers import run_together


def _import_hd(live: Live, version: str, elements: list[NewElement], source: str = "vendor") -> None:
    with live.tx() as conn:
        run_import(conn, live.backend.store, source, "hd", version, elements)


def _wgs(pose: GeoPose, pts: Sequence[Sequence[float]]) -> np.ndarray:
    """Ego points -> (N, 2) lon, lat by geodesics (tests/geodesy.py), not by the frames under test."""
    return lonlat_line(pose.lat, pose.lon, pose.yaw, pts)


def test_upload_201_then_200_then_409(live: Live) -> None:
    with live.client() as c:
        r = c.post("/v1/uploads", json=upload_body())
        assert r.status_code == 201, r.text
        assert r.json()["upload_id"] == "veh42-trip7-000123" and r.json()["elements"] == 1
        r2 = c.post("/v1/uploads", json=upload_body())
        assert r2.status_code == 200 and r2.json() == r.json()
        other = upload_body()
        other["elements"][0]["score"] = 0.5
        r3 = c.post("/v1/uploads", json=other)
        assert r3.status_code == 409 and r3.headers["content-type"] == "application/problem+json"
        assert r3.json()["field"] == "/upload_id"
    assert table_counts(live) == {"uploads": 1, "elements": 1}


def test_concurrent_duplicates_store_exactly_once(live_committed: Live) -> None:
    live = live_committed  # eight real transactions racing on the database
    body = upload_body(elements=[{"class": "divider", "points": [[float(i), 0.0], [float(i), 5.0]]} for i in range(20)])

    def send() -> int:
        with live.client() as c:
            return c.post("/v1/uploads", json=body).status_code

    codes = run_together([send] * 8)
    assert sorted(codes) == [200] * 7 + [201]
    assert table_counts(live) == {"uploads": 1, "elements": 20}


def test_hd_line_due_north_seen_facing_north_is_on_plus_x(live: Live) -> None:
    pose = GeoPose(47.14, 9.52, math.pi / 2)
    lat = 47.14 + np.linspace(-0.001, 0.001, 5)
    _import_hd(live, "v1", [NewElement("divider", np.stack([np.full(5, 9.52), lat], axis=1))])
    with live.client("researcher") as c:
        r = c.get("/v1/priors", params={"lat": pose.lat, "lon": pose.lon, "yaw": pose.yaw, "layers": "hd"})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["frame"] == {"x": "forward", "y": "left", "range_x": 30.0, "range_y": 15.0, "points": 20}
    (el,) = out["layers"]["hd"]
    pts = np.asarray(el["points"])
    assert pts.shape == (20, 2) and el["class"] == "divider" and el["version"] == "v1"
    assert np.allclose(pts[:, 1], 0.0, atol=2e-3)
    assert math.isclose(pts[0, 0], -30.0, abs_tol=2e-3) and math.isclose(pts[-1, 0], 30.0, abs_tol=2e-3)


def test_only_latest_hd_version_is_served(live: Live) -> None:
    pose = GeoPose(47.14, 9.52, 0.0)
    _import_hd(live, "2024", [NewElement("divider", _wgs(pose, [[-5, 1], [5, 1]]))])
    _import_hd(live, "2025", [NewElement("boundary", _wgs(pose, [[-5, 7], [5, 7]]))])
    with live.client() as c:
        r = c.get("/v1/priors", params={"lat": pose.lat, "lon": pose.lon, "yaw": 0.0, "layers": "hd,sd"})
    hd = r.json()["layers"]["hd"]
    assert [(e["class"], e["version"]) for e in hd] == [("boundary", "2025")]
    assert r.json()["layers"]["sd"] == [] and "local" not in r.json()["layers"]


def test_ped_crossing_clipped_stays_a_closed_ring(live: Live) -> None:
    pose = GeoPose(47.14, 9.52, 0.0)
    ring = [[25, -4], [40, -4], [40, 4], [25, 4], [25, -4]]  # crosses the window's front edge x = 30
    _import_hd(live, "v1", [NewElement("ped_crossing", _wgs(pose, ring))])
    with live.client() as c:
        r = c.get("/v1/priors", params={"lat": pose.lat, "lon": pose.lon, "yaw": 0.0, "layers": "hd"})
    (el,) = r.json()["layers"]["hd"]
    pts = np.asarray(el["points"])
    assert np.allclose(pts[0], pts[-1]) and pts[:, 0].max() <= 30.0 + 1e-6 and pts[:, 0].min() >= 25 - 1e-3


def test_local_priors_transformed_into_the_query_frame(live: Live) -> None:
    a = GeoPose(47.14, 9.52, 0.0)
    lon_b, lat_b = ego_to_lonlat(a.lat, a.lon, a.yaw, 1.0, 2.0)
    b = GeoPose(float(lat_b), float(lon_b), 0.2)
    pts = [[10.0, 2.0], [20.0, 2.0]]
    with live.client() as c:
        body = upload_body(
            lat=a.lat, lon=a.lon, yaw=a.yaw, elements=[{"class": "divider", "points": pts, "score": 0.8}]
        )
        assert c.post("/v1/uploads", json=body).status_code == 201
        r = c.get("/v1/priors", params={"lat": b.lat, "lon": b.lon, "yaw": b.yaw, "layers": "local", "points": 2})
    (m,) = r.json()["layers"]["local"]
    assert m["upload_id"] == "veh42-trip7-000123" and math.isclose(m["distance_m"], math.sqrt(5), abs_tol=2e-3)
    assert m["age_s"] > 0
    got = np.asarray(m["elements"][0]["points"])
    ex, ey = lonlat_to_ego(b.lat, b.lon, b.yaw, *ego_to_lonlat(a.lat, a.lon, a.yaw, [10.0, 20.0], [2.0, 2.0]))
    assert np.allclose(got, np.stack([ex, ey], axis=1), atol=2e-3)
    assert m["elements"][0]["score"] == 0.8


def test_local_prior_order_other_trips_nearest_then_same_trip_latest(live: Live) -> None:
    """Other trips (here: other vehicles, one map each) nearest first, then the caller's own trip latest first.
    Other vehicles' ids are opaque to a vehicle key, so the maps are told apart by their distances."""
    q = GeoPose(47.14, 9.52, 0.0)
    plan = [  # (upload id, vehicle, trip, metres east of the query, seconds)
        ("o-far", "vA1", "A", 4.0, 0), ("o-near", "vB", "B", 1.0, 0), ("o-mid", "vA2", "A", 2.5, 0),
        ("o-out", "vC", "C", 7.0, 0), ("s-old", "veh42", "me", 0.5, 0), ("s-new", "veh42", "me", 0.7, 30),
    ]  # fmt: skip
    by_distance = {dx: uid for uid, _, _, dx, _ in plan}
    for uid, vid, trip, dx, dt in plan:
        key = live.keys["vehicle"] if vid == "veh42" else live.new_key(Role.VEHICLE, vid)
        lon, lat = ego_to_lonlat(q.lat, q.lon, q.yaw, dx, 0.0)
        ts = f"2026-12-12T10:00:{dt:02d}Z"
        body = upload_body(upload_id=uid, vehicle_id=vid, trip_id=trip, lat=float(lat), lon=float(lon), timestamp=ts)
        r = httpx.post(live.base_url + "/v1/uploads", json=body, headers={"Authorization": f"Bearer {key}"})
        assert r.status_code == 201, r.text

    def names(maps: list[dict[str, Any]]) -> list[str]:
        return [by_distance[min(by_distance, key=lambda d: abs(d - m["distance_m"]))] for m in maps]

    with live.client() as c:
        params: dict[str, Any] = {"lat": q.lat, "lon": q.lon, "yaw": 0.0, "layers": "local", "trip_id": "me"}
        maps = c.get("/v1/priors", params=params).json()["layers"]["local"]
        assert names(maps) == ["o-near", "o-mid", "o-far", "s-new", "s-old"]
        assert [m["upload_id"] for m in maps[3:]] == ["s-new", "s-old"]  # its own: real ids
        params["max_local"] = 2
        assert names(c.get("/v1/priors", params=params).json()["layers"]["local"]) == ["o-near", "o-mid"]
        params.update(max_local=5, search_radius=10)
        order = names(c.get("/v1/priors", params=params).json()["layers"]["local"])
        assert order == ["o-near", "o-mid", "o-far", "o-out", "s-new"]


def test_a_vehicle_at_the_same_poses_again_is_served_its_newest_map(live: Live) -> None:
    """One map per vehicle, and a vehicle that drives the same poses again (a fleet lap) ties with itself on
    distance: the newer upload wins, so the next vehicle gets the latest map, not the first one ever."""
    q = GeoPose(47.14, 9.52, 0.0)
    key = live.new_key(Role.VEHICLE, "vLap")
    lon, lat = ego_to_lonlat(q.lat, q.lon, q.yaw, 1.0, 0.0)
    for lap, score in ((1, 0.5), (2, 0.9)):
        els = [{"class": "divider", "points": [[5.0, -2.0], [25.0, -2.0]], "score": score}]
        body = upload_body(upload_id=f"lap{lap}", vehicle_id="vLap", trip_id=f"lap{lap}", lat=float(lat),
                           lon=float(lon), timestamp=f"2026-12-12T10:0{lap}:00Z", elements=els)  # fmt: skip
        r = httpx.post(live.base_url + "/v1/uploads", json=body, headers={"Authorization": f"Bearer {key}"})
        assert r.status_code == 201, r.text
    with live.client() as c:
        maps = c.get("/v1/priors", params={"lat": q.lat, "lon": q.lon, "yaw": 0.0, "layers": "local"}).json()
    (only,) = maps["layers"]["local"]
    assert only["elements"][0]["score"] == 0.9  # lap 2's map


def test_elements_geojson_pages_with_cursor(live: Live) -> None:
    pose = GeoPose(47.14, 9.52, 0.0)
    _import_hd(live, "v1", [NewElement("divider", _wgs(pose, [[i, 0], [i, 3]])) for i in range(5)]
               + [NewElement("ped_crossing", _wgs(pose, [[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]]))])  # fmt: skip
    ring = [[1.0, 1.0], [4.0, 1.0], [4.0, 3.0], [1.0, 3.0], [1.0, 1.0]]
    els = [{"class": "divider", "points": [[5.0, -2.0], [25.0, -2.1]], "score": 0.9},
           {"class": "ped_crossing", "points": ring, "score": 0.8}]  # fmt: skip
    with live.client() as c:
        assert c.post("/v1/uploads", json=upload_body(elements=els)).status_code == 201
    bbox = "9.519,47.139,9.521,47.141"
    feats, cursor = [], None
    with live.client("ops") as c:
        while True:
            params: dict[str, Any] = {"bbox": bbox, "limit": 3, **({"cursor": cursor} if cursor else {})}
            r = c.get("/v1/elements", params=params)
            assert r.status_code == 200 and r.headers["content-type"] == "application/geo+json"
            page = r.json()
            assert page["type"] == "FeatureCollection"
            feats += page["features"]
            cursor = page.get("next")
            if not cursor:
                break
        local = c.get("/v1/elements", params={"bbox": bbox, "layer": "local"}).json()["features"]
        hd = c.get("/v1/elements", params={"bbox": bbox, "layer": "hd"}).json()["features"]
    assert len(feats) == 8 and len({f["id"] for f in feats}) == 8
    assert [f["properties"]["layer"] for f in feats] == ["hd"] * 6 + ["local"] * 2
    assert sorted(f["geometry"]["type"] for f in feats[:6]) == ["LineString"] * 5 + ["Polygon"]
    assert all(f["properties"]["version"] == "v1" for f in feats[:6])
    assert [f["id"] for f in local] == ["veh42-trip7-000123/0", "veh42-trip7-000123/1"] == [f["id"] for f in feats[6:]]
    assert [f["geometry"]["type"] for f in local] == ["LineString", "Polygon"]
    props = local[1]["properties"]
    assert isinstance(props.pop("age_s"), float)  # seconds since the frame's timestamp
    assert props == {"layer": "local", "class": "ped_crossing", "score": 0.8, "upload_id": "veh42-trip7-000123",
                     "index": 1, "vehicle_id": "veh42", "trip_id": "trip7",
                     "timestamp": "2026-12-12T10:00:00+00:00",
                     "version": 0, "producer": "priordrive-lidar-v1", "latest_version": 0}  # fmt: skip
    assert all("timestamp" in f["properties"] and f["properties"]["age_s"] >= 0 for f in hd)  # the import time
    assert [f["id"] for f in hd] == [f["id"] for f in feats[:6]]


def test_capabilities_list_every_layer_priors_and_elements_take(live: Live) -> None:
    """GET /v1/capabilities ``layers`` is what GET /v1/priors and GET /v1/elements take (crowd included): the one
    constant all three read; every listed layer is served, a name outside the list is refused by both."""
    pose = {"lat": 47.14, "lon": 9.52, "yaw": 0.3}
    with live.client(None) as anon, live.client("researcher") as c:
        caps = anon.get("/v1/capabilities").json()["layers"]
        assert caps == list(SERVED_LAYERS) and "crowd" in caps
        for name in caps:
            r = c.get("/v1/priors", params={**pose, "layers": name})
            assert r.status_code == 200 and list(r.json()["layers"]) == [name], (name, r.text)
            assert c.get("/v1/elements", params={"bbox": "9.51,47.13,9.53,47.15", "layer": name}).status_code == 200
        every = c.get("/v1/priors", params={**pose, "layers": ",".join(caps)}).json()["layers"]
        assert set(every) == set(caps)
        for bad in ("lanes", "crowds"):
            r = c.get("/v1/priors", params={**pose, "layers": bad})
            assert r.status_code == 422 and r.json()["errors"][0]["field"] == "layers"
            r = c.get("/v1/elements", params={"bbox": "9.51,47.13,9.53,47.15", "layer": bad})
            assert r.status_code == 422 and r.json()["errors"][0]["field"] == "layer"
        schemas = anon.get("/openapi.json").json()["components"]["schemas"]
        assert schemas["ElementProperties"]["properties"]["layer"]["enum"] == caps


def test_health_and_capabilities(live: Live) -> None:
    with live.client(None) as c:
        h = c.get("/v1/health")
        assert h.status_code == 200 and h.json()["status"] == "ok"
        cap = c.get("/v1/capabilities").json()
        assert cap["limits"]["max_elements_per_upload"] == live.settings.limits.max_elements_per_upload
        assert cap["limits"]["elements_max_limit"] == 10_000
        openapi = c.get("/openapi.json").json()
        assert {
            "/v1/uploads",
            "/v1/priors",
            "/v1/elements",
            "/v1/health",
            "/v1/capabilities",
            "/v1/maps/import",
        } <= set(openapi["paths"])
        # the upload body is read as raw JSON, and still documented
        ref = openapi["paths"]["/v1/uploads"]["post"]["requestBody"]["content"]["application/json"]["schema"]["$ref"]
        schemas = openapi["components"]["schemas"]
        upload = schemas[ref.rsplit("/", 1)[1]]
        assert {"upload_id", "pose", "elements"} <= set(upload["properties"]) and "Pose" in schemas
        assert "class" in schemas["UploadElement"]["properties"]
