"""Request-scoped dependencies: the unit of work (a connection in one transaction) and the principal."""

from __future__ import annotations

import functools
import inspect
from collections.abc import Awaitable, Callable, Hashable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any

from fastapi import Depends, Request
from fastapi.concurrency import contextmanager_in_threadpool
from fastapi.routing import APIRoute
from fastapi.security import HTTPBearer
from sqlalchemy import Connection, Engine
from starlette.concurrency import run_in_threadpool

from service.auth.keys import KeyCache, Role, hash_key
from service.inference.pool import InferencePool
from service.inference.registry import ModelRegistry
from service.observability.metrics import observe_auth_failure
from service.observability.middleware import PRINCIPAL_ID, PRINCIPAL_ROLE
from service.problems import Problem
from service.repositories import Store
from service.settings import Settings
from service.store.records import KeyRow
from service.store.replicas import Databases


@dataclass
class AppState:
    settings: Settings
    engine: Engine  # the primary
    databases: Databases  # the primary and the hot standbys: where each unit of work runs
    store: Store
    key_cache: KeyCache
    models: ModelRegistry  # loaded once per worker (Settings.models)
    pool: InferencePool  # the bounded threads model calls run in


def state(request: Request) -> AppState:
    return request.app.state.priordrive  # type: ignore[no-any-return]


Transactions = Callable[..., AbstractContextManager[Connection]]
"""``tx(write=..., reader=..., primary=...)`` opens one unit of work: a transaction that commits when its block
ends, rolls back on error. Reads may run on a hot standby; ``reader`` (the principal) then still sees its own
writes, ``primary=True`` reads the primary (service/store/replicas.py)."""


async def transactions(request: Request) -> Transactions:
    """How this app opens units of work (no I/O here). The one dependency to override: the tests run every
    request of a test in a savepoint of one connection whose transaction is rolled back afterwards."""
    return state(request).databases.unit_of_work


@dataclass(frozen=True)
class Principal:
    key_id: int
    role: Role
    vehicle_id: str | None

    @property
    def reader(self) -> Hashable:
        """Whose writes its reads must see: the vehicle's (any of its keys), else the key's."""
        return ("vehicle", self.vehicle_id) if self.vehicle_id is not None else ("key", self.key_id)


_AUTH_HEADERS = {"WWW-Authenticate": 'Bearer realm="priordrive"'}
# Declares the bearer scheme on every operation that authenticates (OpenAPI `security`); the header is read below.
_BEARER = HTTPBearer(auto_error=False, scheme_name="bearer")


async def authenticate(
    request: Request, tx: Transactions = Depends(transactions), _declared: object = Depends(_BEARER)
) -> Principal:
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
        row = await run_in_threadpool(_find_key, tx, st.store, h)
        if row is None or row.revoked:
            observe_auth_failure("unknown_or_revoked_key")
            raise Problem(401, "Unauthorized", "unknown or revoked API key", field="Authorization",
                          headers=_AUTH_HEADERS)  # fmt: skip
        st.key_cache.put(h, row)
    setattr(request.state, PRINCIPAL_ID, row.id)  # for the request log line
    setattr(request.state, PRINCIPAL_ROLE, row.role)
    return Principal(row.id, Role(row.role), row.vehicle_id)


def _find_key(tx: Transactions, store: Store, key_hash: str) -> KeyRow | None:
    # The primary: a key made a moment ago works at once (lookups are cached, so this is rare).
    with tx(write=False, primary=True) as conn:
        return store.keys.find_key(conn, key_hash)


@dataclass(frozen=True)
class PendingConnection:
    """A request's unit of work, not begun yet (no I/O): what ``ReadConn`` / ``WriteConn`` hand out, opened by
    ``UnitOfWorkRoute`` around the endpoint itself."""

    tx: Transactions
    write: bool
    reader: Hashable

    def open(self) -> AbstractContextManager[Connection]:
        return self.tx(write=self.write, reader=self.reader)


def _connection(write: bool) -> Callable[..., Awaitable[PendingConnection]]:
    # Depends on the principal (resolved once per request, shared with `require`): its reads see its writes.
    async def connection(
        tx: Transactions = Depends(transactions), principal: Principal = Depends(authenticate)
    ) -> PendingConnection:
        return PendingConnection(tx, write, principal.reader)

    connection.__name__ = "write_connection" if write else "read_connection"
    return connection


read_connection = _connection(write=False)
write_connection = _connection(write=True)
# An endpoint parameter ``conn: Connection = ReadConn`` (or WriteConn) gets a connection in one transaction that
# commits (or rolls back) when the endpoint returns, BEFORE the response is sent, so a client that got 201 finds
# its upload stored, and a failing commit is answered as an error. Its router needs ``route_class=UnitOfWorkRoute``.
ReadConn = Depends(read_connection)
WriteConn = Depends(write_connection)


def _in_unit_of_work(endpoint: Callable[..., Any]) -> Callable[..., Any]:
    """``endpoint`` with its ReadConn / WriteConn parameter's unit of work begun and ended around it. A sync
    endpoint does it inside its own worker-thread call: one thread hop a request. (As a sync generator
    dependency FastAPI runs the begin and the end in two hops more; at 8 connections that measured 8.5 vs 6.8 ms
    of server CPU a GET /v1/priors and 6.8 vs 5.1 a POST /v1/uploads.) An async endpoint begins and ends it in
    the threadpool."""
    params = inspect.signature(endpoint).parameters
    names = [n for n, p in params.items() if p.default is ReadConn or p.default is WriteConn]
    if not names:
        return endpoint
    (name,) = names
    if inspect.iscoroutinefunction(endpoint):

        @functools.wraps(endpoint)
        async def run_async(**kwargs: Any) -> Any:
            async with contextmanager_in_threadpool(kwargs[name].open()) as conn:
                return await endpoint(**{**kwargs, name: conn})

        return run_async

    @functools.wraps(endpoint)
    def run(**kwargs: Any) -> Any:
        with kwargs[name].open() as conn:
            return endpoint(**{**kwargs, name: conn})

    return run


class UnitOfWorkRoute(APIRoute):
    """The route class of every router whose endpoints take ``ReadConn`` / ``WriteConn``."""

    def __init__(self, path: str, endpoint: Callable[..., Any], **kwargs: Any) -> None:
        super().__init__(path, _in_unit_of_work(endpoint), **kwargs)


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
