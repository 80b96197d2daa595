"""Engines, the schema migration, and the connection (unit of work) dependency.

SQLite runs in WAL mode with synchronous=FULL (a commit is on disk before the 201; NORMAL could lose the last
acknowledged uploads on power loss) and a busy timeout. PostgreSQL connections carry the timeouts of
``DbTimeouts`` so a hung or slow server costs a bounded wait. Its transactions are begun by us: writers ask for
``BEGIN IMMEDIATE`` (execution option ``sqlite_begin``) so two writers never deadlock on a lock upgrade.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from sqlalchemy import Connection, Engine, create_engine, event, text
from sqlalchemy.engine import make_url

from migrations import MIGRATIONS_DIR

if TYPE_CHECKING:  # alembic is imported where a schema is upgraded: 0.35 s less at every server process's start
    from alembic.config import Config


def is_sqlite(url: str) -> bool:
    return make_url(url).get_backend_name() == "sqlite"


@dataclass(frozen=True)
class DbTimeouts:
    connect_s: int = 2  # libpq connect_timeout (whole seconds, at least 2)
    statement_s: float = 5.0  # server-side statement_timeout; also idle_in_transaction_session_timeout
    pool_s: float = 2.0  # waiting for a pooled connection, then sqlalchemy.exc.TimeoutError (503)


def make_engine(
    url: str,
    pool_size: int = 8,
    timeouts: DbTimeouts | None = None,
    pre_ping: bool = False,
    connect_timeout_s: float | None = None,
) -> Engine:
    """``timeouts``: the service's (None: the CLI's long imports, no statement timeout); ``pre_ping`` and
    ``connect_timeout_s``: for hot standbys (service/store/replicas.py), which may go away."""
    if is_sqlite(url):
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})
        _setup_sqlite(engine)
        return engine
    if timeouts is None:  # the CLI's long imports (or a standby's reads): no statement timeout
        plain = {} if connect_timeout_s is None else {"connect_timeout": max(1, round(connect_timeout_s))}
        return create_engine(url, pool_size=pool_size, max_overflow=pool_size, pool_pre_ping=pre_ping,
                             connect_args=plain)  # fmt: skip
    t = timeouts
    ms = int(t.statement_s * 1000)
    connect_args = {
        "connect_timeout": max(int(t.connect_s), 2),
        "options": f"-c statement_timeout={ms} -c idle_in_transaction_session_timeout={2 * ms}",
    }
    return create_engine(url, pool_size=pool_size, max_overflow=pool_size, pool_pre_ping=pre_ping,
                         pool_timeout=t.pool_s, connect_args=connect_args)  # fmt: skip


def _setup_sqlite(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=FULL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA busy_timeout=30000")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        mode = conn.get_execution_options().get("sqlite_begin", "DEFERRED")
        conn.exec_driver_sql(f"BEGIN {mode}")


def alembic_config(url: str) -> Config:
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade_schema(url: str, revision: str = "head") -> None:
    from alembic import command

    command.upgrade(alembic_config(url), revision)


@contextmanager
def unit_of_work(engine: Engine, write: bool = False) -> Iterator[Connection]:
    """A transaction that commits when the block succeeds and rolls back when it raises.

    PostGIS reads (``write=False``) run in autocommit: no BEGIN/COMMIT round trips on the hot query path;
    each statement then sees its own snapshot, which is fine for reading priors.
    """
    with engine.connect() as conn, transaction(conn, write) as c:
        yield c


@contextmanager
def transaction(conn: Connection, write: bool = False) -> Iterator[Connection]:
    """The unit of work's transaction on a connection already open (a standby's, in service/store/replicas.py)."""
    if conn.dialect.name == "sqlite":
        if write:
            conn = conn.execution_options(sqlite_begin="IMMEDIATE")
    elif not write:
        conn = conn.execution_options(isolation_level="AUTOCOMMIT")
    with conn.begin():
        yield conn


def ping(engine: Engine) -> None:
    with engine.connect() as conn:
        conn.execute(text("SELECT 1"))
