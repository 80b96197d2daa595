"""Hostile and broken inputs (issue 21), both backends over real HTTP: each is a clear 4xx problem+json naming
the field, never a 500, the same on PostGIS and SQLite; upload ids belong to their vehicle; vehicles see other
vehicles' ids only as opaque per-key ids."""

from __future__ import annotations

import base64
import json
from datetime import UTC, datetime, timedelta
from typing import Any

import httpx
import orjson
import pytest
from sqlalchemy import text

from service.auth.keys import Role
from tests.conftest import Live
from tests.helpers import table_counts, upload_body

PROBLEM = "application/problem+json"


def _now(delta_s: float = 0.0) -> str:
    return (datetime.now(UTC) + timedelta(seconds=delta_s)).isoformat()


def _problem(r: httpx.Response, status: int | tuple[int, ...], field: str | None = None) -> dict[str, Any]:
    statuses = (status,) if isinstance(status, int) else status
    assert r.status_code in statuses, (r.status_code, r.text)
    assert r.headers["content-type"] == PROBLEM
    body: dict[str, Any] = r.json()
    if field is not None:
        assert body.get("field") == field, body
    return body


@pytest.mark.parametrize(
    "ts", ["0001-01-01T00:00:00+01:00", "9999-12-31T23:59:59-01:00", "2099-01-01T00:00:00Z", "1990-01-01T00:00:00Z"]
)
def test_timestamps_out_of_range_or_window_are_422(live: Live, ts: str) -> None:
    with live.client() as c:
        _problem(c.post("/v1/uploads", json=upload_body("u-ts", timestamp=ts)), 422, "/timestamp")
        assert c.post("/v1/uploads", json=upload_body("u-ok", timestamp=_now())).status_code == 201
    assert table_counts(live)["uploads"] == 1


def test_nul_characters_are_422_naming_the_field(live: Live) -> None:
    with live.client() as c:
        body = upload_body("u-nul")
        body["model"] = "lidar\x00v1"
        _problem(c.post("/v1/uploads", json=body), 422, "/model")
        r = c.get("/v1/priors", params={"lat": 47.14, "lon": 9.52, "yaw": 0, "trip_id": "tr\x00ip"})
        _problem(r, 422, "trip_id")
    fc = {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"class": "divider",
          "ref": "a\x00b"}, "geometry": {"type": "LineString", "coordinates": [[9.52, 47.14], [9.521, 47.14]]}}]}  # fmt: skip
    with live.client("ops") as ops:
        r = ops.post("/v1/maps/import", json={"source": "nul", "layer": "hd", "version": "v1", "data": fc})
        _problem(r, 422, "/data/features/0/properties/ref")
        r = ops.post("/v1/maps/import", json={"source": "nul", "layer": "hd", "version": "v\x001", "data": fc})
        _problem(r, 422, "/version")
    assert table_counts(live) == {"uploads": 0, "elements": 0}


@pytest.mark.parametrize("after", [[0, 10**30, 0], [0, 1e300, 0], [1, 5, 2**63], [0, -1, 0], [0, 1.5, 0], [0, 1]])
def test_cursors_with_huge_or_odd_numbers_are_400(live: Live, after: list[Any]) -> None:
    raw = json.dumps({"after": after}).encode()  # 10**30 and 1e300 written as such
    cursor = base64.urlsafe_b64encode(raw).decode().rstrip("=")
    with live.client("researcher") as c:
        r = c.get("/v1/elements", params={"bbox": "9.5,47.1,9.6,47.2", "cursor": cursor})
        _problem(r, 400, "cursor")


def test_strict_types_missing_content_type_and_duplicate_keys(live: Live) -> None:
    with live.client() as c:
        body = upload_body("u-str", elements=[{"class": "divider", "points": [["5.0", -2.0], [25.0, -2.1]]}])
        _problem(c.post("/v1/uploads", json=body), 422, "/elements/0/points/0/0")
        body = upload_body("u-str", lat="47.14")  # type: ignore[arg-type]
        _problem(c.post("/v1/uploads", json=body), 422, "/pose/lat")
        raw = orjson.dumps(upload_body("u-ct"))
        _problem(c.post("/v1/uploads", content=raw), 415, "Content-Type")
        dup = raw[:-1] + b',"vehicle_id":"veh7"}'
        r = c.post("/v1/uploads", content=dup, headers={"content-type": "application/json"})
        assert "duplicate" in _problem(r, 422)["detail"]
        nested = raw.replace(b'"class":"divider"', b'"class":"divider","class":"boundary"')
        r = c.post("/v1/uploads", content=nested, headers={"content-type": "application/json"})
        assert "duplicate" in _problem(r, 422)["detail"]
        assert c.post("/v1/uploads", content=raw, headers={"content-type": "application/json"}).status_code == 201
    assert table_counts(live)["uploads"] == 1


def test_maps_import_body_that_does_not_parse_is_400_with_field(live: Live) -> None:
    with live.client("ops") as ops:
        r = ops.post(
            "/v1/maps/import", content=b'{"source": "x", "layer": ', headers={"content-type": "application/json"}
        )
        body = _problem(r, 400, "/")
        assert body["errors"][0]["field"] == "/"
        bad = {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"class": "divider"},
               "geometry": {"type": "LineString", "coordinates": [[9.52, 47.14], ["9.521", 47.14]]}}]}  # fmt: skip
        r = ops.post("/v1/maps/import", json={"source": "bad", "layer": "hd", "version": "v1", "data": bad})
        _problem(r, 422, "/data/features/0/geometry")  # the feature at fault, not just "/data"


def test_upload_bounds_vertices_and_density(live: Live) -> None:
    lim = live.settings.limits
    with live.client() as c:
        caps = c.get("/v1/capabilities").json()["limits"]
        for name in ("max_vertices_per_upload", "max_vertices_per_m", "max_answer_bytes", "max_answer_points",
                     "max_answer_elements_per_layer", "max_answer_elements_per_local_map", "max_local_per_vehicle",
                     "max_future_skew_s", "max_timestamp_age_s"):  # fmt: skip
            assert caps[name] == getattr(lim, name)
        per = lim.max_points_per_element
        n = lim.max_vertices_per_upload // per + 1  # legal elements, too many points in all
        els = [{"class": "divider", "points": [[-30 + 60 * j / (per - 1), -14 + i * 0.5] for j in range(per)]}
               for i in range(n)]  # fmt: skip
        _problem(c.post("/v1/uploads", json=upload_body("u-many", timestamp=_now(), elements=els)), 422, "/elements")
        # 100 points piled on 1 m: a scribble in place
        pile = [{"class": "divider", "points": [[5 + 0.01 * j, 1.0 + 0.001 * (j % 2)] for j in range(100)]}]
        r = c.post("/v1/uploads", json=upload_body("u-pile", timestamp=_now(), elements=pile))
        _problem(r, 422, "/elements/0/points")
    assert table_counts(live)["uploads"] == 0


def test_upload_ids_belong_to_their_vehicle(live: Live) -> None:
    """veh7 takes veh42's id pattern first: veh42's real upload still lands (201), and nothing veh7 can send
    tells it whether veh42 holds an id."""
    with live.client("vehicle2") as squatter:
        r = squatter.post("/v1/uploads", json=upload_body("veh42-trip7-000123", vehicle_id="veh7", timestamp=_now()))
        assert r.status_code == 201
    with live.client() as owner:
        first = owner.post("/v1/uploads", json=upload_body("veh42-trip7-000123", timestamp="2026-12-12T10:00:00Z"))
        assert first.status_code == 201, first.text
        assert owner.post("/v1/uploads", json=upload_body("veh42-trip7-000123")).status_code == 200
        other = upload_body("veh42-trip7-000123", yaw=1.0)
        _problem(owner.post("/v1/uploads", json=other), 409, "/upload_id")  # its own id, another body
    with live.client("vehicle2") as squatter:
        # veh42's id with a body that differs from veh42's: answered as any new id would be (201), not 409.
        r = squatter.post("/v1/uploads", json=upload_body("veh42-trip7-000999", vehicle_id="veh7", timestamp=_now()))
        assert r.status_code == 201
    with live.tx(write=False) as conn:
        rows = conn.execute(text("SELECT vehicle_id FROM uploads WHERE upload_id = 'veh42-trip7-000123'")).all()
    assert sorted(r.vehicle_id for r in rows) == ["veh42", "veh7"]


def test_vehicles_see_other_vehicles_ids_only_as_opaque_per_key_ids(live: Live) -> None:
    with live.client() as own:
        assert own.post("/v1/uploads", json=upload_body("veh42-secret-1", trip_id="home-to-work")).status_code == 201
    params: dict[str, Any] = {"lat": 47.14, "lon": 9.52, "yaw": 0.3, "layers": "local"}
    other2 = live.new_key(Role.VEHICLE, "veh7")

    def local(key: str) -> dict[str, Any]:
        r = httpx.get(live.base_url + "/v1/priors", params=params, headers={"Authorization": f"Bearer {key}"})
        assert r.status_code == 200
        (m,) = r.json()["layers"]["local"]
        return m  # type: ignore[no-any-return]

    seen = local(live.keys["vehicle2"])
    real = ("veh42-secret-1", "veh42", "home-to-work")
    got = (seen["upload_id"], seen["vehicle_id"], seen["trip_id"])
    assert not set(got) & set(real) and not any("veh42" in g or "home" in g for g in got)
    again = local(live.keys["vehicle2"])
    assert (again["upload_id"], again["vehicle_id"], again["trip_id"]) == got  # stable for the key
    assert local(other2)["vehicle_id"] != seen["vehicle_id"]  # unlinkable across keys
    for key in (live.keys["vehicle"], live.keys["researcher"], live.keys["ops"]):
        m = local(key)
        assert (m["upload_id"], m["vehicle_id"], m["trip_id"]) == real


def test_sqlite_commits_are_durable_synchronous_full(live: Live) -> None:
    if live.backend.name != "sqlite":
        pytest.skip("SQLite pragma")
    from service.store import make_engine

    engine = make_engine(live.backend.url)
    with engine.connect() as c:
        assert c.exec_driver_sql("PRAGMA synchronous").scalar_one() == 2  # FULL
    engine.dispose()
