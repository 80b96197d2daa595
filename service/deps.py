"""Request-scoped dependencies: the unit of work (commit or roll back) and the authenticated principal."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from fastapi import Depends, Request
from sqlalchemy import Engine
from starlette.concurrency import run_in_threadpool

from service.auth.keys import KeyCache, Role, hash_key
from service.observability.metrics import observe_auth_failure
from service.observability.middleware import PRINCIPAL_ID, PRINCIPAL_ROLE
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


T = TypeVar("T")


@dataclass(frozen=True)
class UnitOfWork:
    """The request's transaction: ``uow(fn, ...)`` runs ``fn(conn, ...)`` in one transaction that commits when
    ``fn`` returns and rolls back when it raises, before the response is built.

    Handed out by an async dependency that does no I/O; the work runs inside the (sync) endpoint's own
    worker thread, so a request costs one thread hop rather than one per dependency step.
    """

    engine: Engine
    write: bool

    def __call__(self, fn: Callable[..., T], *args: Any) -> T:
        with unit_of_work(self.engine, write=self.write) as conn:
            return fn(conn, *args)


async def read_uow(request: Request) -> UnitOfWork:
    return UnitOfWork(state(request).engine, write=False)


async def write_uow(request: Request) -> UnitOfWork:
    return UnitOfWork(state(request).engine, write=True)


ReadUow = Depends(read_uow)
WriteUow = Depends(write_uow)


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
        observe_auth_failure("missing_key")
        raise Problem(401, "Unauthorized", "missing bearer API key", field="Authorization", headers=_AUTH_HEADERS)
    st = state(request)
    h = hash_key(token.strip())
    row = st.key_cache.get(h)
    if row is None:
        # Off the event loop: the database is only asked on a cache miss.
        row = await run_in_threadpool(_find_key, st, h)
        if row is None or row.revoked:
            observe_auth_failure("unknown_or_revoked_key")
            raise Problem(401, "Unauthorized", "unknown or revoked API key", field="Authorization",
                          headers=_AUTH_HEADERS)  # fmt: skip
        st.key_cache.put(h, row)
    setattr(request.state, PRINCIPAL_ID, row.id)  # for the request log line
    setattr(request.state, PRINCIPAL_ROLE, row.role)
    return Principal(row.id, Role(row.role), row.vehicle_id)


def _find_key(st: AppState, key_hash: str) -> KeyRow | None:
    with unit_of_work(st.engine) as conn:
        return st.store.find_key(conn, key_hash)


def require(*roles: Role) -> Depends:  # type: ignore[valid-type]
    allowed = frozenset(roles)

    async def _check(principal: Principal = Depends(authenticate)) -> Principal:
        if principal.role not in allowed:
            observe_auth_failure("forbidden_role")
            names = ", ".join(sorted(r.value for r in allowed))
            raise Problem(403, "Forbidden", f"role {principal.role.value!r} may not do this (needs {names})",
                          field="Authorization")  # fmt: skip
        return principal

    return Depends(_check)
