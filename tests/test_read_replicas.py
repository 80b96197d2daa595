"""Reads from a real streaming-replication hot standby (``PRIORDRIVE_DB_READ``), started here beside its own primary.

The pair is a throwaway cluster of its own (tests/pgcluster.py: initdb, ``pg_basebackup -R``, loopback ports), so
the shared cluster is untouched. Reads are shown to come from the standby by pausing its replay: another vehicle
does not see a new upload yet, while the uploader does (read your writes). A standby that falls behind more than
the bound, or goes away, is skipped (reads see the primary) and GET /v1/health says degraded.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from prometheus_client import REGISTRY

from service.app import create_app
from service.auth.keys import Role, create_key
from service.repositories import Store
from service.settings import Limits, Settings
from service.store import make_engine, unit_of_work, upgrade_schema
from service.store.replicas import Databases, parse_lsn, read_urls
from tests.conftest import free_port
from tests.helpers import upload_body
from tests.pgcluster import Primary, Standby, missing_tools
from tests.servers import serve_in_thread

MAX_LAG_S = 3.0
CHECK_S = 0.2
WAIT_S = 30.0
POSE = {"lat": 47.14, "lon": 9.52, "yaw": 0.3}


@dataclass
class Pair:
    primary: Primary
    standby: Standby


@pytest.fixture(scope="module")
def pair() -> Iterator[Pair]:
    if missing := missing_tools():
        reason = f"PostgreSQL programs missing: {', '.join(missing)} (Debian postgresql-15)"
        if os.environ.get("CI"):
            pytest.fail(reason)
        pytest.skip(reason)
    with Primary.create() as primary, primary.create_standby() as standby:
        upgrade_schema(primary.url())
        yield Pair(primary, standby)


@dataclass
class Server:
    base: str
    keys: dict[str, str]

    def client(self, role: str) -> httpx.Client:
        return httpx.Client(base_url=self.base, headers={"Authorization": f"Bearer {self.keys[role]}"}, timeout=30)

    def health(self) -> dict[str, Any]:
        r = httpx.get(self.base + "/v1/health", timeout=10)
        assert r.status_code == 200, r.text
        return r.json()  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def server(pair: Pair) -> Iterator[Server]:
    engine = make_engine(pair.primary.url())
    store = Store("postgresql")
    with unit_of_work(engine, write=True) as c:
        keys = {"veh42": create_key(store, c, Role.VEHICLE, "veh42")[0],
                "veh7": create_key(store, c, Role.VEHICLE, "veh7")[0]}  # fmt: skip
    engine.dispose()
    # Every map of one vehicle may be served here (the per-vehicle cap against poisoning is tested elsewhere):
    # veh7 has to see each of veh42's uploads as they replicate.
    settings = Settings(db=pair.primary.url(), db_read=pair.standby.url(), db_read_max_lag_s=MAX_LAG_S,
                        db_read_check_interval_s=CHECK_S, limits=Limits(max_local_per_vehicle=20))  # fmt: skip
    with serve_in_thread(create_app(settings), free_port()) as base:
        pair.standby.wait_caught_up()  # the keys
        yield Server(base, keys)


def wait_for(what: str, ok: Callable[[], bool], timeout: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout
    while not ok():
        assert time.monotonic() < deadline, f"no {what} within {timeout} s"
        time.sleep(CHECK_S / 2)


def local_uploads(c: httpx.Client) -> set[str]:
    r = c.get("/v1/priors", params={**POSE, "layers": "local"})
    assert r.status_code == 200, r.text
    # By the model string the upload carries: another vehicle's upload ids reach a vehicle key as opaque ids.
    return {m["model"] for m in r.json()["layers"]["local"]}


def upload(c: httpx.Client, upload_id: str, vehicle: str) -> None:
    body = upload_body(upload_id=upload_id, vehicle_id=vehicle, trip_id=f"trip-{upload_id}", lat=POSE["lat"],
                       lon=POSE["lon"], yaw=POSE["yaw"])  # fmt: skip
    body["model"] = upload_id  # what local_uploads identifies it by
    r = c.post("/v1/uploads", json=body)
    assert r.status_code == 201, r.text


def reads_by_target() -> dict[str, float]:
    """priordrive_db_reads_total by target (the in-thread server counts in this process's registry)."""
    targets = ("standby", "primary_own_write", "primary_no_standby", "primary_pinned")
    return {t: REGISTRY.get_sample_value("priordrive_db_reads_total", {"target": t}) or 0.0 for t in targets}


def replica(server: Server) -> dict[str, Any]:
    (only,) = server.health()["replicas"]
    return only  # type: ignore[no-any-return]


def test_lsn_and_settings() -> None:
    assert parse_lsn("16/B374D848") == (0x16 << 32) | 0xB374D848 and parse_lsn(None) is None
    assert read_urls(" postgresql://a/x, postgresql://b/x ,") == ["postgresql://a/x", "postgresql://b/x"]
    assert read_urls(None) == read_urls("") == []
    with pytest.raises(ValueError, match="PostgreSQL primary"):
        Databases(make_engine("sqlite://"), ["postgresql+psycopg://u@127.0.0.1:1/x"])


@pytest.mark.postgis  # its own PostgreSQL pair (the PostgreSQL 15 programs)
def test_idle_standby_is_ok_and_reads_scale_out(server: Server, pair: Pair) -> None:
    time.sleep(MAX_LAG_S + 0.5)  # an idle primary: no WAL the standby lacks, so no lag however long
    body = server.health()
    assert body["status"] == "ok" and body["database"] == "postgresql"
    (rep,) = body["replicas"]
    assert rep["state"] == "ok" and rep["lag_s"] == 0.0 and rep["host"] == f"127.0.0.1:{pair.standby.port}"
    assert rep["checked_s_ago"] < 5 and rep["error"] is None


@pytest.mark.postgis  # its own PostgreSQL pair (the PostgreSQL 15 programs)
def test_paused_replay_uploader_reads_its_own_write_others_the_standby(server: Server, pair: Pair) -> None:
    with server.client("veh42") as veh42, server.client("veh7") as veh7:
        upload(veh42, "before-pause", "veh42")
        pair.standby.wait_caught_up()
        assert "before-pause" in local_uploads(veh7)
        pair.standby.pause_replay()
        try:
            paused_at = time.monotonic()
            upload(veh42, "during-pause", "veh42")
            before = reads_by_target()
            own, other = local_uploads(veh42), local_uploads(veh7)
            delta = {t: n - before[t] for t, n in reads_by_target().items()}
            # Only meaningful while the standby is still within the bound (reads then go to it).
            assert time.monotonic() - paused_at < MAX_LAG_S, "machine too slow for the lag bound of this test"
            assert "during-pause" in own, "the uploader must read its own upload at once (primary, by LSN)"
            assert "during-pause" not in other and "before-pause" in other, "veh7 reads the paused standby"
            assert replica(server)["state"] == "ok"
            # (key lookups, "primary_pinned", depend on the key cache's age: not counted here)
            assert {t: delta[t] for t in ("standby", "primary_own_write", "primary_no_standby")} == {
                "standby": 1, "primary_own_write": 1, "primary_no_standby": 0}  # fmt: skip
            # Past the bound: the standby is skipped, everyone reads the primary, health says degraded.
            wait_for("degraded health", lambda: server.health()["status"] == "degraded")
            rep = replica(server)
            assert rep["state"] == "paused" and rep["lag_s"] > MAX_LAG_S and rep["lag_bytes"] > 0
            assert "during-pause" in local_uploads(veh7)
        finally:
            pair.standby.resume_replay()
        wait_for("healthy standby after resume", lambda: server.health()["status"] == "ok")
        assert replica(server)["lag_s"] < MAX_LAG_S
        assert "during-pause" in local_uploads(veh7)  # from the standby again, now caught up


@pytest.mark.postgis  # its own PostgreSQL pair (the PostgreSQL 15 programs)
def test_standby_gone_reads_fall_back_to_the_primary(server: Server, pair: Pair) -> None:
    with server.client("veh42") as veh42, server.client("veh7") as veh7:
        assert local_uploads(veh7) is not None  # pooled standby connections exist
        pair.standby.stop("immediate")
        upload(veh42, "standby-gone", "veh42")
        # No failed read while the monitor has not noticed yet: checkout pings the pooled connection.
        assert "standby-gone" in local_uploads(veh7)
        wait_for("degraded health", lambda: server.health()["status"] == "degraded")
        rep = replica(server)
        assert rep["state"] == "unreachable" and rep["error"]
        assert "standby-gone" in local_uploads(veh7) and "standby-gone" in local_uploads(veh42)


def test_compose_standby_streams_from_the_primary_and_serves_reads() -> None:
    """docker-compose.yml is not run in CI: its replication wiring is checked for consistency here."""
    import yaml
    from sqlalchemy.engine import make_url

    repo = Path(__file__).resolve().parent.parent
    svc = yaml.safe_load((repo / "docker-compose.yml").read_text())["services"]
    env = svc["priordrive"]["environment"]
    (read,) = read_urls(env["PRIORDRIVE_DB_READ"])
    assert make_url(read).host == "db-standby" and make_url(env["PRIORDRIVE_DB"]).host == "db"
    assert "db-standby" in svc["priordrive"]["depends_on"]
    script = " ".join(svc["db-standby"]["command"])
    assert "pg_basebackup -h db -U replicator" in script and " -R " in script
    (init,) = [v for v in svc["db"]["volumes"] if "/docker-entrypoint-initdb.d/" in v]
    text_ = (repo / init.split(":")[0]).read_text()
    assert "CREATE ROLE replicator WITH REPLICATION LOGIN" in text_ and "host replication replicator" in text_
    assert svc["db"]["environment"]["REPLICATION_PASSWORD"] == svc["db-standby"]["environment"]["PGPASSWORD"]
