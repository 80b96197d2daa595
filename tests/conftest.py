"""Shared fixtures: both store backends (embedded SQLite, real PostGIS), a live HTTP server per backend, keys.

PostGIS comes from ``PRIORDRIVE_TEST_PG_URL`` (scripts/test.sh starts a throwaway cluster and sets it). Outside
CI the PostGIS half skips when it is unset; in CI (``CI=true``) a missing server fails the run.
"""

from __future__ import annotations

import os
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import httpx
import pytest
import uvicorn
from fastapi import FastAPI
from sqlalchemy import Connection, Engine, create_engine, text
from sqlalchemy.engine import make_url

from clients.local_server import free_port
from model.data_paths import data_dir
from service.app import create_app
from service.auth.keys import Role, create_key
from service.deps import transactions
from service.repositories import Store
from service.settings import Settings
from service.store import make_engine, unit_of_work, upgrade_schema
from tests.data_required import in_ci, require_data

BACKENDS = ["sqlite", "postgis"]
REPO = Path(__file__).resolve().parent.parent
DATA_DIR = data_dir()


def _pg_admin_url() -> str | None:
    url = os.environ.get("PRIORDRIVE_TEST_PG_URL")
    if not url:
        if in_ci():
            pytest.fail("PRIORDRIVE_TEST_PG_URL is not set: the PostGIS tests must run in CI (use scripts/test.sh)")
        pytest.skip("PostGIS not configured (run the suite with scripts/test.sh)")
    return url


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The ``postgis`` marker (pyproject.toml) on every test run against the PostGIS backend: ``-m postgis``
    selects them, ``-m "not postgis"`` runs the suite without a server."""
    for item in items:
        params = getattr(getattr(item, "callspec", None), "params", {})
        if any(isinstance(v, str) and v == "postgis" for v in params.values()):
            item.add_marker(pytest.mark.postgis)


@dataclass
class Backend:
    name: str
    url: str
    engine: Engine
    store: Store

    def reset(self) -> None:
        with unit_of_work(self.engine, write=True) as conn:
            if self.name == "postgis":
                conn.execute(
                    text(
                        "TRUNCATE elements, uploads, map_versions, map_sources, api_keys, jobs RESTART IDENTITY CASCADE"
                    )
                )
            else:
                for t in (
                    "job_items",
                    "jobs",
                    "upload_maps",
                    "elements_rtree",
                    "uploads_rtree",
                    "upload_extents_rtree",
                    "upload_sweeps",
                    "elements",
                    "uploads",
                    "map_versions",
                    "map_sources",
                    "api_keys",
                ):
                    conn.execute(text(f"DELETE FROM {t}"))


def _make_backend(name: str, tmp: Path, revision: str = "head") -> Iterator[Backend]:
    """A new database of that backend at schema ``revision``, dropped afterwards."""
    if name == "sqlite":
        url = f"sqlite:///{tmp / 'store.db'}"
        upgrade_schema(url, revision)
        engine = make_engine(url)
        yield Backend(name, url, engine, Store("sqlite"))
        engine.dispose()
        return
    admin = _pg_admin_url()
    assert admin is not None
    db = f"pd_{uuid.uuid4().hex[:10]}"
    admin_engine = create_engine(admin, isolation_level="AUTOCOMMIT")
    with admin_engine.connect() as c:
        c.execute(text(f'CREATE DATABASE "{db}"'))
    url = make_url(admin).set(database=db).render_as_string(hide_password=False)
    upgrade_schema(url, revision)
    engine = make_engine(url)
    yield Backend(name, url, engine, Store("postgresql"))
    engine.dispose()
    with admin_engine.connect() as c:
        c.execute(text(f'DROP DATABASE IF EXISTS "{db}" WITH (FORCE)'))
    admin_engine.dispose()


@pytest.fixture(scope="session", params=BACKENDS)
def backend(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Backend]:
    yield from _make_backend(request.param, tmp_path_factory.mktemp(request.param))


@pytest.fixture
def conn(backend: Backend) -> Iterator[Connection]:
    """A transaction rolled back after the test: contract tests leave nothing behind. (The few tests that commit
    -- ``live_committed``, the CLI's -- empty the store after themselves, so every test starts from empty.)"""
    with backend.engine.connect() as c:
        tx = c.begin()
        try:
            yield c
        finally:
            tx.rollback()


@dataclass
class Live:
    backend: Backend
    base_url: str
    keys: dict[str, str]
    settings: Settings
    transactions: Callable[..., AbstractContextManager[Connection]]

    def client(self, role: str | None = "vehicle", **kw: object) -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.keys[role]}"} if role else {}
        return httpx.Client(base_url=self.base_url, headers=headers, timeout=30, **kw)  # type: ignore[arg-type]

    def tx(self, write: bool = True) -> AbstractContextManager[Connection]:
        """A unit of work as the server's requests see it (in ``live``: a savepoint of the test's transaction)."""
        return self.transactions(write=write)

    def new_key(self, role: Role, vehicle_id: str | None = None) -> str:
        with self.tx() as c:
            return create_key(self.backend.store, c, role, vehicle_id)[0]

    def with_keys(self) -> Live:
        """One key per role (vehicle key bound to veh42)."""
        self.keys = {
            "vehicle": self.new_key(Role.VEHICLE, "veh42"),
            "vehicle2": self.new_key(Role.VEHICLE, "veh7"),
            "researcher": self.new_key(Role.RESEARCHER),
            "ops": self.new_key(Role.OPS),
        }
        return self


@dataclass
class LiveServer:
    backend: Backend
    base_url: str
    settings: Settings
    app: FastAPI


@pytest.fixture(scope="session")
def live_server(backend: Backend) -> Iterator[LiveServer]:
    """A real uvicorn server on a free loopback port, in a thread, over the backend's database."""
    settings = Settings(db=backend.url)
    app = create_app(settings)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline:
            raise RuntimeError("test server did not start")
        time.sleep(0.02)
    yield LiveServer(backend, f"http://127.0.0.1:{port}", settings, app)
    server.should_exit = True
    thread.join(10)


@pytest.fixture
def live(live_server: LiveServer) -> Iterator[Live]:
    """The live server (real HTTP) with every request of the test in a savepoint of ONE transaction that is rolled
    back afterwards: nothing to delete between tests. Requests take turns on that connection (a lock), so tests of
    truly concurrent transactions use ``live_committed``."""
    srv = live_server
    with srv.backend.engine.connect() as conn:
        outer = conn.begin()
        turn = threading.Lock()

        @contextmanager
        def savepoint(write: bool = False, **_route: object) -> Iterator[Connection]:  # reader=, primary=
            # Entered and left in different worker threads; a plain Lock may be released by another thread.
            with turn, conn.begin_nested():
                yield conn

        async def transactions_override() -> Callable[..., AbstractContextManager[Connection]]:
            return savepoint

        srv.app.dependency_overrides[transactions] = transactions_override
        try:
            yield Live(srv.backend, srv.base_url, {}, srv.settings, savepoint).with_keys()
        finally:
            srv.app.dependency_overrides.pop(transactions, None)
            outer.rollback()


@pytest.fixture
def live_committed(live_server: LiveServer) -> Iterator[Live]:
    """The live server with real, committed, concurrent transactions; the store is emptied afterwards."""
    srv = live_server
    try:
        yield Live(srv.backend, srv.base_url, {}, srv.settings, partial(unit_of_work, srv.backend.engine)).with_keys()
    finally:
        srv.backend.reset()


@pytest.fixture(scope="session")
def small_bench(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``small`` PriorBench build (real maps of the data folder), built once per test session."""
    require_data()
    from model.priorbench.build import build_bench
    from model.priorbench.config import preset

    out = tmp_path_factory.mktemp("bench") / "small"
    build_bench(preset("small", 0), out)
    return out
