"""Every class of bad input answers a 4xx problem+json naming the field, never a 500, and stores nothing."""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest

from tests.conftest import Live
from tests.helpers import table_counts, upload_body


def _with(path: list[Any], value: Any) -> dict[str, Any]:
    body = upload_body()
    node: Any = body
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return body


def _post_raw(live: Live, content: bytes, content_type: str = "application/json") -> httpx.Response:
    with live.client() as c:
        return c.post("/v1/uploads", content=content, headers={"content-type": content_type})


CASES: dict[str, tuple[Any, int, str]] = {
    "nan": (b'{"upload_id": "u1", "vehicle_id": "veh42", "trip_id": "t", "timestamp": "2026-12-12T10:00:00Z", '
            b'"pose": {"lat": 47.1, "lon": 9.5, "yaw": 0.1}, "model": "m", '
            b'"elements": [{"class": "divider", "points": [[1, 2], [NaN, 3]]}]}', 422, "/elements/0/points/1/0"),
    "infinity": (b'{"upload_id": "u1", "vehicle_id": "veh42", "trip_id": "t", "timestamp": "2026-12-12T10:00:00Z", '
                 b'"pose": {"lat": 47.1, "lon": 9.5, "yaw": Infinity}, "model": "m", "elements": []}', 422, "/pose/yaw"),
    "point_outside_window": (_with(["elements", 0, "points"], [[5.0, 0.0], [41.0, 0.0]]), 422, "/elements/0/points/1"),
    "latitude_out_of_range": (_with(["pose", "lat"], 91.0), 422, "/pose/lat"),
    "longitude_out_of_range": (_with(["pose", "lon"], -181.0), 422, "/pose/lon"),
    "one_point": (_with(["elements", 0, "points"], [[1.0, 1.0]]), 422, "/elements/0/points"),
    "unknown_class": (_with(["elements", 0, "class"], "lane"), 422, "/elements/0/class"),
    "score_out_of_range": (_with(["elements", 0, "score"], 1.5), 422, "/elements/0/score"),
    "missing_field": ({k: v for k, v in upload_body().items() if k != "trip_id"}, 422, "/trip_id"),
    "extra_field": (_with(["colour"], "red"), 422, "/colour"),
    "bad_upload_id": (_with(["upload_id"], "has space"), 422, "/upload_id"),
    "naive_timestamp": (_with(["timestamp"], "2026-12-12T10:00:00"), 422, "/timestamp"),
    "points_not_pairs": (_with(["elements", 0, "points"], [[1.0, 2.0, 3.0], [1.0, 2.0]]), 422, "/elements/0/points/0"),
    "malformed_json": (b'{"upload_id": ', 400, "/"),
    "not_an_object": (b"[1, 2, 3]", 422, "/"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_upload_is_a_named_4xx_and_stores_nothing(live: Live, case: str) -> None:
    body, status, field = CASES[case]
    content = body if isinstance(body, bytes) else json.dumps(body).encode()
    r = _post_raw(live, content)
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/problem+json"
    problem = r.json()
    assert problem["status"] == status and problem["title"] and problem["type"].startswith("https://")
    assert problem["field"] == field, problem
    assert table_counts(live) == {"uploads": 0, "elements": 0}


def test_upload_that_is_not_json_is_415(live: Live) -> None:
    r = _post_raw(live, json.dumps(upload_body()).encode(), content_type="text/plain")
    assert r.status_code == 415 and r.json()["field"] == "Content-Type"
    assert _post_raw(live, json.dumps(upload_body()).encode(), "application/json; charset=utf-8").status_code == 201
    assert table_counts(live) == {"uploads": 1, "elements": 1}


def test_too_many_elements_and_points(live: Live) -> None:
    lim = live.settings.limits
    many = [{"class": "divider", "points": [[0.0, 0.0], [1.0, 0.0]]}] * (lim.max_elements_per_upload + 1)
    r = _post_raw(live, json.dumps(upload_body(elements=many)).encode())
    assert r.status_code == 422 and r.json()["field"] == "/elements"
    long = [{"class": "divider", "points": [[i * 1e-3, 0.0] for i in range(lim.max_points_per_element + 1)]}]
    r = _post_raw(live, json.dumps(upload_body(elements=long)).encode())
    assert r.status_code == 422 and r.json()["field"] == "/elements/0/points"
    assert table_counts(live) == {"uploads": 0, "elements": 0}


def test_body_over_the_cap_is_413(live: Live) -> None:
    cap = live.settings.limits.max_body_bytes
    r = _post_raw(live, b" " * (cap + 1))
    assert r.status_code == 413 and r.json()["field"] == "/"

    def chunks():  # type: ignore[no-untyped-def]
        for _ in range(cap // 65536 + 2):
            yield b" " * 65536

    with live.client() as c:
        r = c.post("/v1/uploads", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413 and r.headers["content-type"] == "application/problem+json"
    assert table_counts(live) == {"uploads": 0, "elements": 0}


def test_a_failing_element_rolls_back_the_whole_upload(live: Live) -> None:
    good = {"class": "divider", "points": [[0.0, 0.0], [5.0, 0.0]]}
    bad = {"class": "divider", "points": [[0.0, 0.0], [0.0, 99.0]]}
    r = _post_raw(live, json.dumps(upload_body(elements=[good] * 10 + [bad])).encode())
    assert r.status_code == 422 and r.json()["field"] == "/elements/10/points/1"
    assert table_counts(live) == {"uploads": 0, "elements": 0}


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"lat": 91, "lon": 9.5, "yaw": 0}, "lat"),
        ({"lat": 47, "lon": 9.5}, "yaw"),
        ({"lat": "nan", "lon": 9.5, "yaw": 0}, "lat"),
        ({"lat": 47, "lon": 9.5, "yaw": "inf"}, "yaw"),
        ({"lat": 47, "lon": 9.5, "yaw": 0, "layers": "sd,xx"}, "layers"),
        ({"lat": 47, "lon": 9.5, "yaw": 0, "range_x": 1000}, "range_x"),
        ({"lat": 47, "lon": 9.5, "yaw": 0, "points": 1}, "points"),
        ({"lat": 47, "lon": 9.5, "yaw": 0, "search_radius": -1}, "search_radius"),
        ({"lat": 47, "lon": 9.5, "yaw": 0, "max_local": 99}, "max_local"),
        ({"lat": 47, "lon": 9.5, "yaw": 0, "max_age_s": -5}, "max_age_s"),
    ],
)
def test_bad_priors_query(live: Live, params: dict[str, Any], field: str) -> None:
    with live.client() as c:
        r = c.get("/v1/priors", params=params)
    assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"
    assert r.json()["field"] == field


@pytest.mark.parametrize(
    ("params", "status", "field"),
    [
        ({"bbox": "1,2,3"}, 400, "bbox"),
        ({"bbox": "a,b,c,d"}, 400, "bbox"),
        ({"bbox": "9,47,10,48"}, 400, "bbox"),  # 1 square degree: over the cap
        ({"bbox": "9.5,47.1,9.4,47.2"}, 400, "bbox"),
        ({"bbox": "9.5,47.1,9.6,47.2", "limit": 0}, 422, "limit"),
        ({"bbox": "9.5,47.1,9.6,47.2", "limit": 10001}, 422, "limit"),
        ({"bbox": "9.5,47.1,9.6,47.2", "layer": "xx"}, 422, "layer"),
        ({"bbox": "9.5,47.1,9.6,47.2", "cursor": "garbage!"}, 400, "cursor"),
        ({"bbox": "9.5,47.1,9.6,47.2", "cursor": "eyJhZnRlciI6NX0"}, 400, "cursor"),  # {"after": 5}
        ({"bbox": "9.5,47.1,9.6,47.2", "cursor": "eyJhZnRlciI6WzIsMSwwXX0"}, 400, "cursor"),  # phase 2
    ],
)
def test_bad_elements_query(live: Live, params: dict[str, Any], status: int, field: str) -> None:
    with live.client("ops") as c:
        r = c.get("/v1/elements", params=params)
    assert r.status_code == status and r.json()["field"] == field


def test_bad_map_import(live: Live) -> None:
    bad_feature = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"class": "divider"}, "geometry": {"type": "Point", "coordinates": [9, 47]}}]}  # fmt: skip
    with live.client("ops") as c:
        r = c.post("/v1/maps/import", json={"source": "x", "layer": "hd", "version": "1", "data": bad_feature})
        assert (
            r.status_code == 422
            and r.json()["field"].startswith("/data/features/0")
            and "features[0]" in r.json()["detail"]
        )
        r = c.post("/v1/maps/import", json={"source": "bad name", "layer": "hd", "version": "1", "data": {}})
        assert r.status_code == 422 and r.json()["field"] == "/source"
        r = c.post("/v1/maps/import", json={"source": "x", "layer": "local", "version": "1", "data": {}})
        assert r.status_code == 422 and r.json()["field"] == "/layer"
    assert table_counts(live)["elements"] == 0
