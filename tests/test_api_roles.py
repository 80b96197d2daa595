"""The role matrix: every endpoint x every role (and no key, and an unknown key)."""

from __future__ import annotations

from typing import Any

import pytest

from tests.conftest import Live
from tests.helpers import upload_body

FC = {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"class": "divider"},
      "geometry": {"type": "LineString", "coordinates": [[9.52, 47.14], [9.5201, 47.14]]}}]}  # fmt: skip

ENDPOINTS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "upload": ("POST", "/v1/uploads", {"json": upload_body()}),
    "priors": ("GET", "/v1/priors", {"params": {"lat": 47.14, "lon": 9.52, "yaw": 0}}),
    "elements": ("GET", "/v1/elements", {"params": {"bbox": "9.5,47.1,9.6,47.2"}}),
    "import": ("POST", "/v1/maps/import", {"json": {"source": "v", "layer": "hd", "version": "1", "data": FC}}),
    "health": ("GET", "/v1/health", {}),
    "capabilities": ("GET", "/v1/capabilities", {}),
    "models": ("GET", "/v1/models", {}),
    "predict": (
        "POST",
        "/v1/predict",
        {"json": {"pose": {"lat": 47.14, "lon": 9.52, "yaw": 0}, "sweep": [[1.0, 0.0, -1.5, 0.5]] * 8}},
    ),
    "encode": ("POST", "/v1/encode", {"json": {"vectors": [{"class": "divider", "points": [[0, 0], [5, 0]]}]}}),
}
OK = {200, 201}
# role -> endpoints it may use; everything else is 403 (401 without a valid key, except the public ones).
ALLOWED = {
    "vehicle": {"upload", "priors", "health", "capabilities", "models", "predict", "encode"},
    "researcher": {"priors", "elements", "health", "capabilities", "models", "predict", "encode"},
    "ops": {"priors", "elements", "import", "health", "capabilities", "models"},
}
PUBLIC = {"health", "capabilities"}


@pytest.mark.parametrize("endpoint", sorted(ENDPOINTS))
@pytest.mark.parametrize("role", ["vehicle", "researcher", "ops", None, "unknown"])
def test_role_matrix(live: Live, role: str | None, endpoint: str) -> None:
    method, path, kw = ENDPOINTS[endpoint]
    if role == "unknown":
        live.keys["unknown"] = "pd_not-a-real-key"
    with live.client(role) as c:
        r = c.request(method, path, **kw)
    if endpoint in PUBLIC:
        assert r.status_code == 200
    elif role in (None, "unknown"):
        assert r.status_code == 401 and r.json()["field"] == "Authorization"
        assert r.headers["www-authenticate"].startswith("Bearer")
    elif endpoint in ALLOWED[role]:
        assert r.status_code in OK, r.text
    else:
        assert r.status_code == 403 and r.json()["field"] == "Authorization"


def test_vehicle_uploads_only_as_itself(live: Live) -> None:
    with live.client("vehicle2") as c:  # bound to veh7
        r = c.post("/v1/uploads", json=upload_body(vehicle_id="veh42"))
    assert r.status_code == 403 and r.json()["field"] == "/vehicle_id"


def test_revoked_key_is_refused(live: Live) -> None:
    key = live.keys["researcher"]
    with live.tx() as c:
        live.backend.store.keys.revoke_key(c, key[:11])
    with live.client("researcher") as c:
        # This worker never cached the key (first use), so revocation applies at once.
        assert c.get("/v1/priors", params={"lat": 47.14, "lon": 9.52, "yaw": 0}).status_code == 401
