"""A hung and a stopped PostgreSQL under the service (issue 21, defect 5), on a throwaway cluster of this test
alone: while every postgres process is SIGSTOPped, health answers 503 + Retry-After within 1 s and other requests
within timeouts.request_s (+ slack); when the database wakes, the service recovers by itself; the same after an
immediate shutdown and restart. The upload sent into the stall is stored once (or not at all), never half."""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator

import httpx
import pytest
from sqlalchemy import text

from service.auth.keys import Role, create_key
from service.repositories import Store
from service.settings import Settings, Timeouts
from service.store import make_engine, unit_of_work, upgrade_schema
from tests.helpers import upload_body
from tests.reliability.servers import PgCluster, available_pg, thread_server

REQUEST_S = 2.0
HEALTH_BOUND_S = 1.0
STALL_S = 4.0
RECOVER_S = 15.0


@pytest.fixture
def cluster() -> Iterator[PgCluster]:
    if not available_pg():
        pytest.skip("PostgreSQL 15 binaries (initdb, pg_ctl) not installed")
    pg = PgCluster()
    try:
        pg.init()
        upgrade_schema(pg.url)
        yield pg
    finally:
        pg.remove()  # SIGCONT first, whatever happened


def _timed(fn: object, *args: object, **kw: object) -> tuple[httpx.Response, float]:
    t0 = time.monotonic()
    r = fn(*args, **kw)  # type: ignore[operator]
    return r, time.monotonic() - t0


def _recovers(c: httpx.Client, body: dict[str, object]) -> float:
    t0 = time.monotonic()
    while time.monotonic() - t0 < RECOVER_S:
        try:
            if c.get("/v1/health").status_code == 200 and c.post("/v1/uploads", json=body).status_code in (200, 201):
                return time.monotonic() - t0
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise AssertionError(f"no recovery within {RECOVER_S} s")


def test_stalled_and_stopped_postgres(cluster: PgCluster) -> None:
    t_all = time.monotonic()
    engine = make_engine(cluster.url)
    with unit_of_work(engine, write=True) as conn:
        key = create_key(Store("postgresql"), conn, Role.VEHICLE, "veh42")[0]
    timeouts = Timeouts(request_s=REQUEST_S, health_s=0.8, db_statement_s=1.0, db_pool_s=1.0, db_connect_s=2)
    settings = Settings(db=cluster.url, timeouts=timeouts, db_pool_size=4)
    worst = {"health": 0.0, "other": 0.0}
    with thread_server(settings) as base, httpx.Client(base_url=base, timeout=10,
                                                         headers={"Authorization": f"Bearer {key}"}) as c:  # fmt: skip
        assert c.post("/v1/uploads", json=upload_body("before")).status_code == 201
        assert c.get("/v1/priors", params={"lat": 47.14, "lon": 9.52, "yaw": 0}).status_code == 200

        cluster.signal(signal.SIGSTOP)
        try:
            t0 = time.monotonic()
            while time.monotonic() - t0 < STALL_S:
                r, took = _timed(c.get, "/v1/health")
                assert r.status_code == 503 and r.headers["retry-after"], r.text
                assert r.headers["content-type"] == "application/problem+json"
                worst["health"] = max(worst["health"], took)
                for method, path, kw in (("GET", "/v1/priors", {"params": {"lat": 47.14, "lon": 9.52, "yaw": 0}}),
                                         ("POST", "/v1/uploads", {"json": upload_body("during")})):  # fmt: skip
                    r, took = _timed(c.request, method, path, **kw)
                    assert r.status_code == 503 and r.headers["retry-after"], (path, r.status_code, r.text)
                    worst["other"] = max(worst["other"], took)
        finally:
            cluster.signal(signal.SIGCONT)
        woke_s = _recovers(c, upload_body("during"))  # the stalled upload's retry: 201, or 200 if it landed

        cluster.stop()
        try:
            r, took = _timed(c.get, "/v1/health")
            assert r.status_code == 503 and r.headers["retry-after"] and took < HEALTH_BOUND_S
            r, took = _timed(c.post, "/v1/uploads", json=upload_body("down"))
            assert r.status_code == 503 and r.headers["retry-after"] and took < REQUEST_S + 1.0
        finally:
            cluster.start()
        restart_s = _recovers(c, upload_body("down"))
    engine.dispose()  # its pooled connection died with the server
    with unit_of_work(engine) as conn:
        rows = conn.execute(text("SELECT upload_id, element_count, ST_NumGeometries(geoms) AS parts FROM uploads "
                                 "ORDER BY upload_id")).all()  # fmt: skip
    engine.dispose()
    assert [(r.upload_id, r.element_count, r.parts) for r in rows] == [
        ("before", 1, 1),
        ("down", 1, 1),
        ("during", 1, 1),
    ]
    assert worst["health"] < HEALTH_BOUND_S, worst
    assert worst["other"] < REQUEST_S + 1.0, worst
    print(
        f"\nRELIABILITY stall: health worst {worst['health']:.3f} s, others worst {worst['other']:.3f} s, "
        f"recovered {woke_s:.2f} s after SIGCONT, {restart_s:.2f} s after restart"
    )
    assert time.monotonic() - t_all < 120
