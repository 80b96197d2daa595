"""Request-scoped dependencies: the unit of work (commit or roll back) and the authenticated principal."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from fastapi import Depends, Request
from sqlalchemy import Connection, Engine
from starlette.concurrency import run_in_threadpool

from service.auth.keys import KeyCache, Role, hash_key
from service.problems import Problem
from service.settings import Settings
from service.store import Store, unit_of_work
from service.store.records import KeyRow


@dataclass
class AppState:
    settings: Settings
    engine: Engine
    store: Store
    key_cache: KeyCache


def state(request: Request) -> AppState:
    return request.app.state.priordrive  # type: ignore[no-any-return]


def read_conn(request: Request) -> Iterator[Connection]:
    with unit_of_work(state(request).engine) as conn:
        yield conn


def write_conn(request: Request) -> Iterator[Connection]:
    with unit_of_work(state(request).engine, write=True) as conn:
        yield conn


# scope="function": the transaction ends (commits) before the response is sent.
ReadConn = Depends(read_conn, scope="function")
WriteConn = Depends(write_conn, scope="function")


@dataclass(frozen=True)
class Principal:
    key_id: int
    role: Role
    vehicle_id: str | None


_AUTH_HEADERS = {"WWW-Authenticate": 'Bearer realm="priordrive"'}


async def authenticate(request: Request) -> Principal:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise Problem(401, "Unauthorized", "missing bearer API key", field="Authorization", headers=_AUTH_HEADERS)
    st = state(request)
    h = hash_key(token.strip())
    row = st.key_cache.get(h)
    if row is None:
        # Off the event loop: the database is only asked on a cache miss.
        row = await run_in_threadpool(_find_key, st, h)
        if row is None or row.revoked:
            raise Problem(401, "Unauthorized", "unknown or revoked API key", field="Authorization",
                          headers=_AUTH_HEADERS)  # fmt: skip
        st.key_cache.put(h, row)
    return Principal(row.id, Role(row.role), row.vehicle_id)


def _find_key(st: AppState, key_hash: str) -> KeyRow | None:
    with unit_of_work(st.engine) as conn:
        return st.store.find_key(conn, key_hash)


def require(*roles: Role) -> Depends:  # type: ignore[valid-type]
    allowed = frozenset(roles)

    async def _check(principal: Principal = Depends(authenticate)) -> Principal:
        if principal.role not in allowed:
            names = ", ".join(sorted(r.value for r in allowed))
            raise Problem(403, "Forbidden", f"role {principal.role.value!r} may not do this (needs {names})",
                          field="Authorization")  # fmt: skip
        return principal

    return Depends(_check)
