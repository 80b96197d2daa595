"""Real answers of every endpoint validate against the server's own /openapi.json (both backends, real HTTP).

Each response is checked against the schema the document gives for its status (or ``default``) and media type,
with JSON Schema 2020-12 (what OpenAPI 3.1 uses), so the published schema cannot drift from what is sent.
"""

from __future__ import annotations

import base64
from typing import Any

import httpx
import numpy as np
import orjson
from jsonschema import Draft202012Validator

from service.inference.schemas import sweep_to_arrow
from tests.conftest import Live
from tests.helpers import upload_body

_METHODS = ("get", "post", "put", "patch", "delete")


class Contract:
    def __init__(self, document: dict[str, Any]) -> None:
        self.document = document
        self.seen: set[tuple[str, str]] = set()

    def check(self, template: str, r: httpx.Response) -> httpx.Response:
        method = r.request.method.lower()
        op = self.document["paths"][template][method]
        responses = op["responses"]
        response = responses.get(str(r.status_code), responses.get("default"))
        assert response is not None, f"{method} {template}: status {r.status_code} is not documented"
        media = r.headers["content-type"].split(";")[0].strip()
        content = response.get("content", {})
        assert media in content, f"{method} {template} {r.status_code}: {media} not documented ({list(content)})"
        schema = {**content[media].get("schema", {}), "components": self.document["components"]}
        body = r.json() if media.endswith("json") else r.text  # /metrics answers Prometheus text
        errors = sorted(Draft202012Validator(schema).iter_errors(body), key=lambda e: list(e.path))
        assert not errors, f"{method} {template} {r.status_code}: " + "; ".join(
            f"{'/'.join(map(str, e.path))}: {e.message}" for e in errors[:5]
        )
        self.seen.add((method, template))
        return r

    def operations(self) -> set[tuple[str, str]]:
        return {(m, p) for p, ops in self.document["paths"].items() for m in ops if m in _METHODS}


def _feature_collection(cls: str, lon: float, lat: float) -> dict[str, Any]:
    line = [[lon - 0.0002, lat], [lon + 0.0002, lat + 0.00005]]
    ring = [[lon, lat], [lon + 0.00005, lat], [lon + 0.00005, lat + 0.00005], [lon, lat]]
    geometry = {"type": "Polygon", "coordinates": [ring]} if cls == "ped_crossing" else {
        "type": "LineString", "coordinates": line}  # fmt: skip
    return {"type": "FeatureCollection",
            "features": [{"type": "Feature", "geometry": geometry, "properties": {"class": cls, "ref": "a1"}}]}  # fmt: skip


def test_every_endpoint_answers_what_openapi_says(live: Live) -> None:
    lat, lon = 47.14, 9.52
    with live.client(None) as anon:
        contract = Contract(anon.get("/openapi.json").json())
        contract.check("/v1/health", anon.get("/v1/health"))
        contract.check("/v1/capabilities", anon.get("/v1/capabilities"))
        contract.check("/v1/priors", anon.get("/v1/priors", params={"lat": lat, "lon": lon, "yaw": 0}))  # 401
    with live.client("ops") as ops:
        for layer, cls in (("sd", "centerline"), ("hd", "divider"), ("hd", "ped_crossing")):
            body = {"source": f"contract-{layer}-{cls}", "layer": layer, "version": "v1",
                    "data": _feature_collection(cls, lon, lat)}  # fmt: skip
            assert contract.check("/v1/maps/import", ops.post("/v1/maps/import", json=body)).status_code == 201
        again = contract.check("/v1/maps/import", ops.post("/v1/maps/import", json=body))
        assert again.status_code == 200
        body["data"] = _feature_collection("divider", lon + 0.001, lat)
        assert contract.check("/v1/maps/import", ops.post("/v1/maps/import", json=body)).status_code == 409
        body["data"] = {"type": "FeatureCollection", "features": [{"type": "Feature"}]}
        assert contract.check("/v1/maps/import", ops.post("/v1/maps/import", json=body)).status_code == 422
        assert contract.check("/metrics", ops.get("/metrics")).status_code == 200
    with live.client("vehicle") as veh:
        for i, trip in enumerate(("trip1", "trip2")):
            r = contract.check("/v1/uploads", veh.post("/v1/uploads", json=upload_body(f"u{i}", trip_id=trip)))
            assert r.status_code == 201
        assert (
            contract.check("/v1/uploads", veh.post("/v1/uploads", json=upload_body("u0", trip_id="trip1"))).status_code
            == 200
        )
        assert (
            contract.check("/v1/uploads", veh.post("/v1/uploads", json=upload_body("u0", yaw=1.0))).status_code == 409
        )
        bad = veh.post("/v1/uploads", json=upload_body("u3", timestamp="2026-12-12T10:00:00"))
        assert contract.check("/v1/uploads", bad).status_code == 422
        other = veh.post("/v1/uploads", json=upload_body("u4", vehicle_id="veh7"))
        assert contract.check("/v1/uploads", other).status_code == 403
        raw = veh.post("/v1/uploads", content=b"x", headers={"content-type": "text/plain"})
        assert contract.check("/v1/uploads", raw).status_code == 415
        bare = veh.post("/v1/uploads", content=orjson.dumps(upload_body("u5")))  # no Content-Type
        assert contract.check("/v1/uploads", bare).status_code == 415
        big = veh.post("/v1/uploads", content=b" " * (live.settings.limits.max_body_bytes + 1),
                       headers={"content-type": "application/json"})  # fmt: skip
        assert contract.check("/v1/uploads", big).status_code == 413
        broken = veh.post("/v1/uploads", content=b'{"upload_id": ', headers={"content-type": "application/json"})
        assert contract.check("/v1/uploads", broken).status_code == 400
        r = contract.check("/v1/priors", veh.get("/v1/priors", params={"lat": lat, "lon": lon, "yaw": 0.3,
                                                                         "trip_id": "trip1"}))  # fmt: skip
        layers = r.json()["layers"]
        assert layers["sd"] and layers["hd"] and layers["local"] and layers["local"][0]["elements"]
        assert contract.check("/v1/priors", veh.get("/v1/priors", params={"lat": lat, "lon": lon, "yaw": 0,
                                                                            "points": 1})).status_code == 422  # fmt: skip
    with live.client("researcher") as res:
        box = f"{lon - 0.01},{lat - 0.01},{lon + 0.01},{lat + 0.01}"
        page = contract.check("/v1/elements", res.get("/v1/elements", params={"bbox": box, "limit": 2}))
        assert page.status_code == 200 and "next" in page.json()
        last = contract.check(
            "/v1/elements", res.get("/v1/elements", params={"bbox": box, "cursor": page.json()["next"]})
        )
        assert last.status_code == 200 and "next" not in last.json()
        assert contract.check("/v1/elements", res.get("/v1/elements", params={"bbox": "1,2"})).status_code == 400
        huge = base64.urlsafe_b64encode(b'{"after":[0,1e300,0]}').decode()
        r = res.get("/v1/elements", params={"bbox": box, "cursor": huge})
        assert contract.check("/v1/elements", r).status_code == 400
        assert contract.check("/v1/maps/import", res.post("/v1/maps/import", json=body)).status_code == 403
        assert contract.check("/v1/models", res.get("/v1/models")).status_code == 200
        sweep = [[float(x), 1.0, -1.5, 0.5] for x in range(-20, 20)]
        pr = contract.check("/v1/predict", res.post("/v1/predict", json={"pose": {"lat": lat, "lon": lon, "yaw": 0},
                                                                          "sweep": sweep}))  # fmt: skip
        assert pr.status_code == 200
        bad = res.post("/v1/predict", json={"pose": {"lat": lat, "lon": lon, "yaw": 0}, "sweep": [[1.0, 2.0]]})
        assert contract.check("/v1/predict", bad).status_code == 422
        enc = res.post("/v1/encode", json={"vectors": [{"class": "divider", "points": [[0, 0], [5, 1]]}]})
        assert contract.check("/v1/encode", enc).status_code == 200
        sweep_body = sweep_to_arrow(np.asarray(sweep, np.float32), {})
        arrow = {"content-type": "application/vnd.apache.arrow.stream"}
    with live.client("vehicle") as veh, live.client("ops") as ops:
        put = veh.put("/v1/uploads/u0/sweep", content=sweep_body, headers=arrow)
        assert contract.check("/v1/uploads/{upload_id}/sweep", put).status_code == 201
        assert contract.check("/v1/uploads/{upload_id}/sweep", ops.get("/v1/uploads/u0/sweep")).status_code == 200
        assert contract.check("/v1/uploads/{upload_id}/sweep", ops.get("/v1/uploads/zz/sweep")).status_code == 404
        job = {"kind": "reencode", "bbox": [lon - 0.01, lat - 0.01, lon + 0.01, lat + 0.01]}
        first = contract.check("/v1/jobs", ops.post("/v1/jobs", json=job))
        assert (
            first.status_code == 201 and contract.check("/v1/jobs", ops.post("/v1/jobs", json=job)).status_code == 200
        )
        assert contract.check("/v1/jobs", ops.post("/v1/jobs", json={**job, "kind": "x"})).status_code == 422
        assert contract.check("/v1/jobs", ops.get("/v1/jobs")).status_code == 200
        one = "/v1/jobs/{job_id}"
        assert contract.check(one, ops.get(f"/v1/jobs/{first.json()['id']}")).status_code == 200
        assert contract.check(one, ops.get("/v1/jobs/99999")).status_code == 404
        assert contract.check(one, ops.delete(f"/v1/jobs/{first.json()['id']}")).status_code == 200
        assert contract.check(one, ops.delete(f"/v1/jobs/{first.json()['id']}")).status_code == 409
        all_layers: dict[str, str | float] = {"lat": lat, "lon": lon, "yaw": 0.3, "layers": "sd,hd,local,crowd"}
        r = contract.check("/v1/priors", ops.get("/v1/priors", params=all_layers))
        assert r.json()["layers"]["local"][0]["version"] == 0 and r.json()["layers"]["crowd"] == []
    assert contract.seen == contract.operations()


def test_openapi_declares_security_every_error_status_and_the_limits(live: Live) -> None:
    doc = httpx.get(live.base_url + "/openapi.json").json()
    assert doc["components"]["securitySchemes"]["bearer"] == {**doc["components"]["securitySchemes"]["bearer"],
                                                                "type": "http", "scheme": "bearer"}  # fmt: skip
    problem = {"$ref": "#/components/schemas/ProblemOut"}
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            responses = op["responses"]
            wanted = {"400", "422", "503"} | ({"401", "403"} if op.get("security") else set())
            if "requestBody" in op:
                wanted |= {"408", "409", "413", "415"}
            assert wanted <= set(responses), (method, path, sorted(wanted - set(responses)))
            for status in wanted:
                assert responses[status]["content"] == {"application/problem+json": {"schema": problem}}
            assert "Retry-After" in responses["503"]["headers"]
    assert {p for p, ops in doc["paths"].items() for op in ops.values() if op.get("security")} == {
        "/v1/uploads", "/v1/priors", "/v1/elements", "/v1/maps/import", "/metrics", "/v1/models", "/v1/predict",
        "/v1/encode", "/v1/uploads/{upload_id}/sweep", "/v1/jobs", "/v1/jobs/{job_id}"}  # fmt: skip
    lim = live.settings.limits
    params = {p["name"]: p["schema"] for p in doc["paths"]["/v1/priors"]["get"]["parameters"]}
    assert params["lat"]["minimum"] == -90 and params["lat"]["maximum"] == 90
    points = next(b for b in params["points"]["anyOf"] if b.get("type") == "integer")
    assert (points["minimum"], points["maximum"]) == (lim.min_points, lim.max_points)
    schemas = doc["components"]["schemas"]
    assert schemas["UploadIn"]["properties"]["elements"]["maxItems"] == lim.max_elements_per_upload
    assert schemas["UploadElement"]["properties"]["points"]["maxItems"] == lim.max_points_per_element
