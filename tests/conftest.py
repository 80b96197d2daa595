"""Shared fixtures: both store backends (embedded SQLite, real PostGIS), a live HTTP server per backend, keys.

PostGIS comes from ``PRIORDRIVE_TEST_PG_URL`` (scripts/test.sh starts a throwaway cluster and sets it). Outside
CI the PostGIS half skips when it is unset; in CI (``CI=true``) a missing server fails the run.
"""

from __future__ import annotations

import os
import socket
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
import uvicorn
from sqlalchemy import Connection, Engine, create_engine, text
from sqlalchemy.engine import make_url

from service.app import create_app
from service.auth.keys import Role, create_key
from service.settings import Settings
from service.store import Store, make_engine, unit_of_work, upgrade_schema

BACKENDS = ["sqlite", "postgis"]
REPO = Path(__file__).resolve().parent.parent
DATA_DIR = Path(os.environ.get("PRIORDRIVE_DATA_DIR", REPO.parent / "shared" / "data"))


def _pg_admin_url() -> str | None:
    url = os.environ.get("PRIORDRIVE_TEST_PG_URL")
    if not url:
        if os.environ.get("CI"):
            pytest.fail("PRIORDRIVE_TEST_PG_URL is not set: the PostGIS tests must run in CI (use scripts/test.sh)")
        pytest.skip("PostGIS not configured (run the suite with scripts/test.sh)")
    return url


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
                    text("TRUNCATE elements, uploads, map_versions, map_sources, api_keys RESTART IDENTITY CASCADE")
                )
            else:
                for t in (
                    "elements_rtree",
                    "uploads_rtree",
                    "upload_extents_rtree",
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
    """A transaction rolled back after the test, over an emptied store: contract tests leave nothing behind."""
    backend.reset()
    with backend.engine.connect() as c:
        tx = c.begin()
        try:
            yield c
        finally:
            tx.rollback()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Live:
    backend: Backend
    base_url: str
    keys: dict[str, str]
    settings: Settings

    def client(self, role: str | None = "vehicle", **kw: object) -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.keys[role]}"} if role else {}
        return httpx.Client(base_url=self.base_url, headers=headers, timeout=30, **kw)  # type: ignore[arg-type]

    def new_key(self, role: Role, vehicle_id: str | None = None) -> str:
        with unit_of_work(self.backend.engine, write=True) as c:
            return create_key(self.backend.store, c, role, vehicle_id)[0]


@pytest.fixture(scope="session")
def live_server(backend: Backend) -> Iterator[tuple[Backend, str, Settings]]:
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
    yield backend, f"http://127.0.0.1:{port}", settings
    server.should_exit = True
    thread.join(10)


@pytest.fixture
def live(live_server: tuple[Backend, str, Settings]) -> Live:
    """The live server over an emptied database, with one key per role (vehicle key bound to veh42)."""
    backend, url, settings = live_server
    backend.reset()
    lv = Live(backend, url, {}, settings)
    lv.keys = {
        "vehicle": lv.new_key(Role.VEHICLE, "veh42"),
        "vehicle2": lv.new_key(Role.VEHICLE, "veh7"),
        "researcher": lv.new_key(Role.RESEARCHER),
        "ops": lv.new_key(Role.OPS),
    }
    return lv


@pytest.fixture(scope="session")
def small_bench(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``small`` PriorBench build (real maps of the data folder), built once per test session."""
    if not DATA_DIR.exists():
        pytest.skip(f"no data folder at {DATA_DIR}")
    from model.priorbench.build import build
    from model.priorbench.config import preset

    out = tmp_path_factory.mktemp("bench") / "small"
    build(preset("small", 0), out)
    return out
