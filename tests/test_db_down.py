"""With the database down the API answers 503 problem+json (health, and any request that needs it), never 500."""

from __future__ import annotations

import time
from collections.abc import Iterator

import httpx
import pytest

from service.app import create_app
from service.settings import Settings
from tests.conftest import free_port
from tests.helpers import upload_body
from tests.servers import serve_in_thread


@pytest.fixture(scope="module")
def down_server() -> Iterator[str]:
    dead = f"postgresql+psycopg://nobody@127.0.0.1:{free_port()}/none"
    app = create_app(Settings(db=dead))
    with serve_in_thread(app, free_port(), log_level="critical") as url:
        yield url


def test_health_is_503_with_retry_after(down_server: str) -> None:
    t0 = time.monotonic()
    r = httpx.get(down_server + "/v1/health")
    assert r.status_code == 503 and r.headers["content-type"] == "application/problem+json"
    assert int(r.headers["retry-after"]) > 0 and time.monotonic() - t0 < 1.0


def test_requests_needing_the_database_are_503(down_server: str) -> None:
    h = {"Authorization": "Bearer pd_some-key"}
    r = httpx.get(down_server + "/v1/priors", params={"lat": 47, "lon": 9, "yaw": 0}, headers=h)
    assert r.status_code == 503 and r.headers["retry-after"] == "5"
    r = httpx.post(down_server + "/v1/uploads", json=upload_body(), headers=h)
    assert r.status_code == 503
    assert httpx.get(down_server + "/v1/capabilities").status_code == 200
