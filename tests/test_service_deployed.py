"""The service as deployed: ``priordrive serve --workers 2`` as a subprocess on SQLite and PostGIS, concurrent
uploads across its workers, ``keys revoke`` and the per-worker key cache's TTL, plus the 500 handler and the
typed client's cursor paging on the in-process live server."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI
from sqlalchemy import Connection

from clients.prior_client import PriorClient
from service.app import create_app
from service.auth.keys import Role, create_key
from service.settings import Settings
from service.store import unit_of_work
from tests.conftest import REPO, Backend, Live, free_port
from tests.helpers import table_counts, upload_body
from tests.servers import run_together, serve_in_thread, start_serve_checked
from tests.test_cli import cli

TTL_S = 1.0  # the served key cache's TTL here (PRIORDRIVE_KEY_CACHE_TTL_S); the default is 30 s
WORKERS = 2


@dataclass
class Deployed:
    backend: Backend
    base_url: str

    def tx(self, write: bool = True) -> AbstractContextManager[Connection]:
        """A committed unit of work: the served processes see only what is committed."""
        return unit_of_work(self.backend.engine, write=write)

    def key(self, role: Role = Role.VEHICLE, vehicle_id: str | None = "veh42") -> str:
        with unit_of_work(self.backend.engine, write=True) as c:
            return create_key(self.backend.store, c, role, vehicle_id if role is Role.VEHICLE else None)[0]


@pytest.fixture(scope="module")
def deployed_server(backend: Backend, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Backend, str]]:
    env = {**os.environ, "PRIORDRIVE_KEY_CACHE_TTL_S": str(TTL_S)}
    log = tmp_path_factory.mktemp("deployed") / "serve.err"
    server = start_serve_checked(["--db", backend.url], WORKERS, env, log)
    try:
        yield backend, server.base
    finally:
        server.stop(15)


@pytest.fixture
def deployed(deployed_server: tuple[Backend, str]) -> Deployed:
    backend, url = deployed_server
    backend.reset()
    return Deployed(backend, url)


def _post(url: str, key: str, body: dict[str, object]) -> int:
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {key}"}, timeout=30) as c:
        return c.post("/v1/uploads", json=body).status_code


def test_concurrent_duplicates_across_workers_store_once(deployed: Deployed) -> None:
    key = deployed.key()
    body = upload_body(elements=[{"class": "divider", "points": [[float(i), 0.0], [float(i), 5.0]]} for i in range(10)])
    codes = run_together([lambda: _post(deployed.base_url, key, body)] * 8)
    assert sorted(codes) == [200] * 7 + [201]
    assert table_counts(deployed) == {"uploads": 1, "elements": 10}


def test_concurrent_same_id_different_bodies_one_wins(deployed: Deployed) -> None:
    """Two bodies under one upload id, four senders each: the first stored wins (201, its three copies 200),
    the other body is a conflict every time (409); the store holds the winner only."""
    key = deployed.key()
    bodies = {}
    for name, score in (("a", 0.3), ("b", 0.7)):
        bodies[name] = upload_body(elements=[{"class": "divider", "points": [[5.0, 1.0], [9.0, 1.0]], "score": score}])
    jobs = [lambda b=bodies[n]: _post(deployed.base_url, key, b) for n in ("a", "b") for _ in range(4)]  # type: ignore[misc]
    codes = run_together(jobs)
    a, b = sorted(codes[:4]), sorted(codes[4:])
    assert sorted([a, b]) == [[200, 200, 200, 201], [409, 409, 409, 409]], codes
    winner = "a" if a[-1] == 201 else "b"
    assert table_counts(deployed) == {"uploads": 1, "elements": 1}
    ops = deployed.key(Role.OPS)
    with httpx.Client(base_url=deployed.base_url, headers={"Authorization": f"Bearer {ops}"}) as c:
        feats = c.get("/v1/elements", params={"bbox": "9.51,47.13,9.53,47.15", "layer": "local"}).json()["features"]
    assert [f["properties"]["score"] for f in feats] == [bodies[winner]["elements"][0]["score"]]  # type: ignore[index]


def test_revoked_key_stops_working_within_the_ttl(deployed: Deployed) -> None:
    key = deployed.key(Role.RESEARCHER)
    params = {"lat": 47.14, "lon": 9.52, "yaw": 0.0}
    with httpx.Client(base_url=deployed.base_url, headers={"Authorization": f"Bearer {key}"}) as c:
        for _ in range(8):  # warm both workers' caches (connections may land on either)
            assert c.get("/v1/priors", params=params).status_code == 200
    r = cli("keys", "revoke", key[:11], "--db", deployed.backend.url)
    assert r.returncode == 0 and "revoked 1 key(s)" in r.stderr, r.stderr
    t0 = time.monotonic()
    deadline = t0 + TTL_S + 5.0  # the TTL plus slack for a loaded machine
    refused_in_a_row = 0
    while refused_in_a_row < 8:  # refused by every worker: eight fresh connections in a row
        with httpx.Client(base_url=deployed.base_url, headers={"Authorization": f"Bearer {key}"}) as c:
            code = c.get("/v1/priors", params=params).status_code
        assert code in (200, 401), code
        refused_in_a_row = refused_in_a_row + 1 if code == 401 else 0
        assert time.monotonic() < deadline, f"revoked key still accepted {time.monotonic() - t0:.1f} s later"
        time.sleep(0.05)


def test_keys_revoke_errors_are_clear(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'k.db'}"
    r = cli("keys", "revoke", "pd_notakey0", "--db", db)
    assert r.returncode == 2 and "no key with prefix 'pd_notakey0'" in r.stderr and "Traceback" not in r.stderr
    dead = f"postgresql+psycopg://nobody@127.0.0.1:{free_port()}/none"
    r = cli("keys", "revoke", "pd_notakey0", "--db", dead)
    assert r.returncode == 2 and "cannot revoke on 127.0.0.1" in r.stderr and "Traceback" not in r.stderr, r.stderr
    r = cli("keys", "revoke", "--db", db)  # no prefix: typer's usage error, also exit 2
    assert r.returncode == 2 and "missing argument" in r.stderr.lower() and "Traceback" not in r.stderr, r.stderr


def test_unhandled_error_is_a_500_problem_without_internals(backend: Backend) -> None:
    app: FastAPI = create_app(Settings(db=backend.url))

    @app.get("/v1/test-boom")
    def boom() -> None:
        raise RuntimeError("secret internal detail")

    with serve_in_thread(app, free_port(), log_level="critical") as url:
        r = httpx.get(f"{url}/v1/test-boom", timeout=30)
    assert r.status_code == 500 and r.headers["content-type"] == "application/problem+json"
    doc = r.json()
    assert doc["status"] == 500 and doc["title"] == "Internal server error" and doc["instance"] == "/v1/test-boom"
    assert "secret" not in r.text and "Traceback" not in r.text and "RuntimeError" not in r.text


def test_client_follows_the_cursor_over_several_pages(live: Live) -> None:
    n = 7
    with PriorClient(live.base_url, live.keys["vehicle"]) as c:
        for i in range(n):
            c.upload(upload_body(upload_id=f"veh42-trip7-{i:06d}", lat=47.14 + i * 1e-5))
    pages: list[str] = []
    hooks = {"request": [lambda req: pages.append(str(req.url))]}
    with PriorClient(live.base_url, live.keys["ops"], event_hooks=hooks) as c:
        feats = list(c.elements((9.51, 47.13, 9.53, 47.15), layer="local", limit=2))
    assert len(pages) == 4 and sum("cursor=" in p for p in pages) == 3  # 2 + 2 + 2 + 1
    assert sorted(f["id"] for f in feats) == [f"veh42-trip7-{i:06d}/0" for i in range(n)]


def test_worker_entry_point_freezes_its_start_up_objects(tmp_path: Path) -> None:
    """uvicorn's factory leaves the worker's start-up objects out of later full collections (a request that
    triggers one would otherwise walk all of them); a bare ``create_app`` (tests, embedders) freezes nothing."""
    code = ("import gc; from service.app import app_from_env, create_app; from service.settings import Settings; "
            "create_app(Settings()); a = gc.get_freeze_count(); app_from_env(); "
            "print(a, gc.get_freeze_count(), len(gc.get_objects()))")  # fmt: skip
    env = {**os.environ, "PRIORDRIVE_DB": f"sqlite:///{tmp_path / 'store.db'}"}
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    before, frozen, left = map(int, r.stdout.split())
    assert before == 0
    assert frozen > 100_000  # the weights' modules, the app and every import
    assert left < frozen / 10  # what a full collection still walks
