"""Heavy uploads (issue 21, defect 1): whatever vehicles upload at a place, a priors answer there stays under
limits.max_answer_bytes (1 MB) and 100 ms of server time. The issue's 8 x 400 x 1,000 is scaled down so the test
is quick yet still far over both bounds without them."""

from __future__ import annotations

import time
from datetime import UTC, datetime
from typing import Any

import httpx
import numpy as np

from service.auth.keys import Role
from service.priors.endpoints import build_query
from service.priors.service import answer_bytes, fused_priors
from tests.conftest import Live
from tests.helpers import upload_body

MAX_SERVER_S = 0.100  # CPU time of the answering thread (the shared machine's wall time varies with its load)
MAX_BYTES = 1_000_000


def _now() -> str:
    return datetime.now(UTC).isoformat()


def _compact(n_el: int, n_pts: int) -> list[dict[str, Any]]:
    """Long straight dividers across the whole upload window, one every few decimetres."""
    xs = np.linspace(-30.0, 30.0, n_pts)
    return [{"class": "divider", "points": np.stack([xs, np.full(n_pts, -14.0 + 28.0 * i / n_el)], 1).round(3).tolist()}
            for i in range(n_el)]  # fmt: skip


def _zigzag(n_el: int, n_pts: int) -> list[dict[str, Any]]:
    """Lines that leave and re-enter the query window at every vertex (x = 29 / 31 across its front edge):
    each stay inside is one piece, and every piece used to be resampled to `points`."""
    out = []
    for i in range(n_el):
        x = np.where(np.arange(n_pts) % 2 == 0, 29.0, 31.0)
        y = np.linspace(-14.0, 14.0, n_pts) + 0.01 * i
        out.append({"class": "boundary", "points": np.stack([x, y], 1).round(3).tolist()})
    return out


def _post_each_as_its_vehicle(live: Live, bodies: list[dict[str, Any]]) -> int:
    """Each body under a key of its own vehicle (one vehicle gets one local map of an answer anyway)."""
    ok = 0
    for b in bodies:
        key = live.new_key(Role.VEHICLE, b["vehicle_id"])
        r = httpx.post(live.base_url + "/v1/uploads", json=b, headers={"Authorization": f"Bearer {key}"}, timeout=60)
        assert r.status_code in (201, 422), r.text[:300]  # refused whole, or stored
        ok += r.status_code == 201
    return ok


def _answer(live: Live, max_local: int, points: int) -> tuple[int, float, dict[str, Any]]:
    params: dict[str, Any] = {
        "lat": 47.14,
        "lon": 9.52,
        "yaw": 0.3,
        "max_local": max_local,
        "points": points,
        "layers": "local",
    }
    with live.client() as c:
        r = c.get("/v1/priors", params=params, timeout=120)
    assert r.status_code == 200, r.text[:300]
    # Server time, measured in process on the same data: CPU time of the thread that answers (SQLite runs in it;
    # PostGIS's share is its own process's), the best of three; the wall time of the same calls must stay < 1 s.
    limits = live.settings.limits
    q = build_query(limits, 47.14, 9.52, 0.3, "local", None, None, None, max_local, points, None, None)
    best = float("inf")
    for _ in range(3):
        with live.tx(write=False) as conn:
            t0, w0 = time.thread_time(), time.perf_counter()
            answer_bytes(fused_priors(conn, live.backend.store, q, limits), limits.max_answer_bytes)
            best = min(best, time.thread_time() - t0)
            assert time.perf_counter() - w0 < 1.0
    return len(r.content), best, r.json()


def test_the_issues_heavy_uploads_scaled(live: Live) -> None:
    """4 zigzag lines of 1,000 points and 8 uploads of 60 x 100 points (the issue: 400 x 1,000) at one place.
    Without the bounds all are stored and the answer is ~1.4 MB, ~0.3 s here."""
    t0 = time.monotonic()
    bodies = [upload_body("zigzag", vehicle_id="vz", trip_id="tz", timestamp=_now(), elements=_zigzag(4, 1000))]
    bodies += [upload_body(f"heavy-{i}", vehicle_id=f"v{i}", trip_id=f"t{i}", timestamp=_now(),
                           elements=_compact(60, 100)) for i in range(8)]  # fmt: skip
    stored = _post_each_as_its_vehicle(live, bodies)  # over limits.max_vertices_per_upload now: refused whole
    size, server_s, body = _answer(live, max_local=8, points=200)
    assert size < MAX_BYTES and server_s < MAX_SERVER_S, (size, server_s)
    assert len(body["layers"]["local"]) == stored
    print(
        f"\nRELIABILITY heavy [{live.backend.name}]: {stored} of {len(bodies)} stored, answer {size:,} bytes, "
        f"{1000 * server_s:.1f} ms server CPU time"
    )
    n_points = sum(len(e["points"]) for m in body["layers"]["local"] for e in m["elements"])
    assert n_points <= live.settings.limits.max_answer_points
    assert time.monotonic() - t0 < 60


def test_the_heaviest_legal_uploads(live: Live) -> None:
    """As many uploads as one answer may hold, each at the upload limits (every vertex allowed, in zigzags),
    from distinct vehicles and trips: the answer is still bounded."""
    lim = live.settings.limits
    per = lim.max_points_per_element
    n_el = min(lim.max_vertices_per_upload // per, lim.max_elements_per_upload)
    t0 = time.monotonic()
    bodies = [upload_body(f"max-{i}", vehicle_id=f"heavy{i}", trip_id=f"t{i}", timestamp=_now(),
                          elements=_zigzag(n_el, per)) for i in range(lim.max_max_local)]  # fmt: skip
    ok = _post_each_as_its_vehicle(live, bodies)
    size, server_s, body = _answer(live, max_local=lim.max_max_local, points=lim.max_points)
    assert ok == lim.max_max_local and len(body["layers"]["local"]) == lim.max_max_local
    assert size < MAX_BYTES and server_s < MAX_SERVER_S, (size, server_s)
    print(
        f"\nRELIABILITY heaviest legal [{live.backend.name}]: {ok} uploads x {n_el * per:,} vertices, answer "
        f"{size:,} bytes (truncated: {body['truncated']}), {1000 * server_s:.1f} ms server CPU time"
    )
    assert time.monotonic() - t0 < 90
