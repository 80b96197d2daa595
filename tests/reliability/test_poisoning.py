"""Local-prior poisoning (issue 21, defect 2): one vehicle with 30 trip ids, poses within 1 m of the query point
and far-future timestamps used to take 5 of 5 local-prior slots. Future frames are refused now, and a vehicle
gets at most limits.max_local_per_vehicle (1) of the k maps."""

from __future__ import annotations

import time
from datetime import UTC, datetime
from typing import Any

import httpx

from model.geometry import GeoPose, ego_to_wgs84
from service.auth.keys import Role
from tests.conftest import Live
from tests.helpers import upload_body

Q = GeoPose(47.14, 9.52, 0.0)
N_ATTACK = 30
HONEST = [("h1", 2.0), ("h2", 2.6), ("h3", 3.1), ("h4", 3.7), ("h5", 4.2)]  # vehicle, metres east of the query


def _post(live: Live, key: str, body: dict[str, object]) -> int:
    r = httpx.post(live.base_url + "/v1/uploads", json=body, headers={"Authorization": f"Bearer {key}"}, timeout=30)
    assert r.status_code in (201, 422), r.text[:300]
    return r.status_code


def _at(dx: float, dy: float = 0.0) -> tuple[float, float]:
    lon, lat = ego_to_wgs84(Q, dx, dy)
    return float(lat), float(lon)


def test_one_vehicle_gets_at_most_one_of_five_slots(live: Live) -> None:
    t0 = time.monotonic()
    now = datetime.now(UTC).isoformat()
    for vid, dx in HONEST:
        lat, lon = _at(dx)
        key = live.new_key(Role.VEHICLE, vid)
        assert (
            _post(live, key, upload_body(f"{vid}-1", vehicle_id=vid, trip_id="t", lat=lat, lon=lon, timestamp=now))
            == 201
        )
    attacker = live.new_key(Role.VEHICLE, "evil")
    future = [0, 0]  # refused, stored
    for i in range(N_ATTACK):
        lat, lon = _at(0.03 * (i % 30), 0.02 * (i % 7))  # within 1 m of the query point
        for ts in ("2099-01-01T00:00:00Z", now):
            code = _post(live, attacker, upload_body(f"evil-{i}-{ts[:4]}", vehicle_id="evil", trip_id=f"trip{i}",
                                                     lat=lat, lon=lon, timestamp=ts))  # fmt: skip
            if ts.startswith("2099"):
                future[code == 201] += 1
    assert future == [N_ATTACK, 0]  # every far-future frame refused
    for role in ("vehicle", "researcher"):
        with live.client(role) as c:
            for k in (5, 20):
                params: dict[str, Any] = {"lat": Q.lat, "lon": Q.lon, "yaw": 0.0, "layers": "local", "max_local": k}
                maps = c.get("/v1/priors", params=params).json()["layers"]["local"]
                dists = [m["distance_m"] for m in maps]
                attacker_slots = sum(d < 1.0 for d in dists)  # the honest vehicles are all >= 2 m away
                assert attacker_slots <= 1, (role, k, dists)
                assert len(maps) == min(k, len(HONEST) + 1)
                assert dists == sorted(dists)  # nearest first among the vehicles kept
                print(
                    f"\nRELIABILITY poisoning [{live.backend.name}] {role} k={k}: attacker {attacker_slots} of "
                    f"{len(maps)} slots"
                )
    assert time.monotonic() - t0 < 60
