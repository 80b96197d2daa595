"""A request to an endpoint with a unit of work (``conn = ReadConn / WriteConn``) costs ONE worker-thread hop:
the transaction is begun and ended inside the sync endpoint's own threadpool call (``UnitOfWorkRoute``). As a
sync generator dependency it took three (begin, endpoint, end), which cost server CPU and latency under
concurrent load."""

from __future__ import annotations

import functools
import importlib
import inspect
import pkgutil
from collections.abc import Iterator
from typing import Any

import anyio.to_thread
import pytest
from fastapi.routing import APIRoute

from service.deps import ReadConn, UnitOfWorkRoute, WriteConn
from tests.conftest import Live
from tests.helpers import upload_body


@pytest.fixture
def hops(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[str]]:
    """The names of the functions run in the threadpool (anyio.to_thread.run_sync, what Starlette uses)."""
    seen: list[str] = []
    real = anyio.to_thread.run_sync

    async def counting(func: Any, *args: Any, **kw: Any) -> Any:
        inner = func.keywords.get("function", func) if isinstance(func, functools.partial) else func
        seen.append(getattr(inner, "__name__", repr(inner)))
        return await real(func, *args, **kw)

    monkeypatch.setattr(anyio.to_thread, "run_sync", counting)
    yield seen


def test_every_endpoint_with_a_unit_of_work_is_on_a_unit_of_work_route() -> None:
    """Else its ``conn`` would be the pending unit, never begun (every router's routes, as the app includes them)."""
    import service

    with_conn: list[APIRoute] = []
    for mod in pkgutil.walk_packages(service.__path__, "service."):
        router = getattr(importlib.import_module(mod.name), "router", None) if mod.name.endswith(".endpoints") else None
        for r in getattr(router, "routes", []):
            params = inspect.signature(r.endpoint).parameters.values() if isinstance(r, APIRoute) else []
            if any(p.default is ReadConn or p.default is WriteConn for p in params):
                with_conn.append(r)
    assert len(with_conn) >= 9
    assert [r.path for r in with_conn if not isinstance(r, UnitOfWorkRoute)] == []


def test_priors_uploads_and_elements_cost_one_thread_hop(live: Live, hops: list[str]) -> None:
    place = {"lat": 47.14, "lon": 9.52, "yaw": 0.3}
    with live.client("vehicle") as veh, live.client("researcher") as res:
        for c in (veh, res):  # a key's first use looks it up (one more hop), then it is cached
            assert c.get("/v1/priors", params=place).status_code == 200
        hops.clear()
        assert res.get("/v1/priors", params=place).status_code == 200
        assert hops == ["get_priors"], hops
        hops.clear()
        assert veh.post("/v1/uploads", json=upload_body()).status_code == 201
        assert hops == ["post_upload"], hops
        hops.clear()
        feats = res.get("/v1/elements", params={"bbox": "9.51,47.13,9.53,47.15", "layer": "local"}).json()["features"]
        assert hops == ["get_elements"] and [f["id"] for f in feats] == ["veh42-trip7-000123/0"], hops
