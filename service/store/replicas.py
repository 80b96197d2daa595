"""Reads that scale out: GET endpoints read from hot standbys (``PRIORDRIVE_DB_READ``), writes go to the primary.

- **Which standby.** Each worker checks every standby every ``db_read_check_interval_s`` in a background thread:
  its replay LSN against the primary's WAL position. A standby serves reads while it is reachable, in recovery
  and at most ``db_read_max_lag_s`` behind; otherwise reads fall back to the primary and GET /v1/health says
  ``degraded`` (which standby, its state and lag). Healthy standbys take reads in turn.
- **How far behind, in seconds.** The monitor keeps the primary's WAL position at each check; a standby whose
  replay LSN is short of it is behind by at least the time since the first check that saw WAL it still lacks
  (a lower bound: it never flags a standby that keeps up, however long the primary was idle before).
- **Read your writes.** After a write unit of work commits, the primary's WAL insert position is remembered for
  its principal (the vehicle, else the key) in this worker. That principal's reads go to a standby only once the
  standby has replayed up to it (the monitor's last replay LSN, else one ``pg_last_wal_replay_lsn()`` on the
  standby's connection), else to the primary: a vehicle reads its own upload at once. Per worker: with several
  uvicorn workers a read that lands on another worker than the write is bounded by the lag limit only (a
  keep-alive client stays on one worker). Entries are dropped once every standby has replayed past them.
- Key lookups read the primary (``primary=True``): a key made a moment ago works at once; they are cached.

A standby that dies between two checks: its pooled connections are pinged at checkout (``pool_pre_ping``), so a
read that finds it gone falls back to the primary; a standby that dies during a statement fails that request
(503, the driver's error). PostgreSQL only: standbys of an embedded SQLite file make no sense.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from collections.abc import Hashable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import count
from typing import Any

from sqlalchemy import Connection, Engine
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError

from service.observability.metrics import observe_db_read
from service.store.engine import is_sqlite, make_engine, transaction, unit_of_work
from service.system.schemas import ReplicaState

State = ReplicaState
# Read-your-writes entries kept per worker (principals with a write not yet replayed everywhere); the oldest go
# first, after which that principal is bounded by the lag limit only.
MAX_PENDING_WRITERS = 100_000
CONNECT_TIMEOUT_S = 2.0
_PRIMARY_LSN = "SELECT pg_current_wal_lsn()::text"
# After COMMIT the insert position is at or past the commit record (the write position may not be, with
# synchronous_commit=off): the safe side.
_COMMIT_LSN = "SELECT pg_current_wal_insert_lsn()::text"
_STANDBY = ("SELECT pg_is_in_recovery(), pg_last_wal_replay_lsn()::text, "
            "CASE WHEN pg_is_in_recovery() THEN pg_is_wal_replay_paused() END")  # fmt: skip
_REPLAY_LSN = "SELECT pg_last_wal_replay_lsn()::text"


def parse_lsn(text: str | None) -> int | None:
    """``'16/B374D848'`` -> a byte position (None for NULL: a standby that has replayed nothing yet)."""
    if text is None:
        return None
    hi, _, lo = text.partition("/")
    return (int(hi, 16) << 32) | int(lo, 16)


def read_urls(raw: str | None) -> list[str]:
    """``PRIORDRIVE_DB_READ``: one or more SQLAlchemy URLs, comma-separated (blank: none)."""
    return [u.strip() for u in (raw or "").split(",") if u.strip()]


@dataclass
class StandbyStatus:
    state: State = "unknown"
    lag_s: float | None = None
    lag_bytes: int | None = None
    replay_lsn: int | None = None
    checked_at: float | None = None  # time.monotonic()
    error: str | None = None


class Standby:
    def __init__(self, index: int, url: str, pool_size: int) -> None:
        u = make_url(url)
        self.index = index
        self.host = f"{u.host or 'localhost'}:{u.port or 5432}"
        self.engine = make_engine(url, pool_size, pre_ping=True, connect_timeout_s=CONNECT_TIMEOUT_S)
        self.status = StandbyStatus()

    def describe(self, now: float) -> dict[str, Any]:
        s = self.status
        return {
            "replica": self.index, "host": self.host, "state": s.state,
            "lag_s": None if s.lag_s is None else round(s.lag_s, 3), "lag_bytes": s.lag_bytes,
            "checked_s_ago": None if s.checked_at is None else round(now - s.checked_at, 3), "error": s.error,
        }  # fmt: skip


class Databases:
    """The primary and the standbys: opens every unit of work (``unit_of_work``) on the right one."""

    def __init__(self, primary: Engine, standby_urls: list[str], max_lag_s: float = 5.0,
                 check_interval_s: float = 1.0, pool_size: int = 8) -> None:  # fmt: skip
        if standby_urls and primary.dialect.name != "postgresql":
            raise ValueError("PRIORDRIVE_DB_READ needs a PostgreSQL primary (PRIORDRIVE_DB)")
        if any(is_sqlite(u) for u in standby_urls):
            raise ValueError("PRIORDRIVE_DB_READ: every standby must be a PostgreSQL URL")
        self.primary = primary
        self.standbys = [Standby(i, u, pool_size) for i, u in enumerate(standby_urls)]
        self.max_lag_s = max_lag_s
        self.check_interval_s = check_interval_s
        # The primary's WAL position at recent checks: (monotonic time, lsn), oldest first.
        self._samples: deque[tuple[float, int]] = deque()
        self._retain_s = max(60.0, 10 * max_lag_s)
        self._pending: OrderedDict[Hashable, int] = OrderedDict()  # principal -> commit LSN of its last write
        self._lock = threading.Lock()
        self._turn = count()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- units of work -------------------------------------------------------------------------------------
    @contextmanager
    def unit_of_work(self, write: bool = False, reader: Hashable | None = None,
                     primary: bool = False) -> Iterator[Connection]:  # fmt: skip
        """A transaction (see ``service.store.engine.unit_of_work``). Writes and ``primary=True`` reads run on
        the primary; other reads on a standby that is healthy and has ``reader``'s own writes."""
        if write:
            with unit_of_work(self.primary, write=True) as conn:
                yield conn
            if self.standbys and reader is not None:
                self._remember_write(reader)
            return
        if not self.standbys:
            with unit_of_work(self.primary, write=False) as c:
                yield c
            return
        standby, target = (None, "primary_pinned") if primary else self._standby_connection(reader)
        observe_db_read(target)
        if standby is None:
            with unit_of_work(self.primary, write=False) as c:
                yield c
            return
        with standby, transaction(standby, write=False) as c:
            yield c

    def _remember_write(self, reader: Hashable) -> None:
        with self.primary.connect() as c:
            lsn = parse_lsn(c.exec_driver_sql(_COMMIT_LSN).scalar_one())
            c.rollback()
        assert lsn is not None
        with self._lock:
            self._pending[reader] = lsn
            self._pending.move_to_end(reader)
            while len(self._pending) > MAX_PENDING_WRITERS:
                self._pending.popitem(last=False)

    def _standby_connection(self, reader: Hashable | None) -> tuple[Connection | None, str]:
        """A connection to a healthy standby that has ``reader``'s writes, or None (read the primary); and why."""
        need = None
        if reader is not None:
            with self._lock:
                need = self._pending.get(reader)
        n = len(self.standbys)
        start = next(self._turn)
        behind_own_write = False
        for k in range(n):
            s = self.standbys[(start + k) % n]
            status = s.status
            if status.state != "ok":
                continue
            try:
                conn = s.engine.connect()
            except DBAPIError:
                self._mark_unreachable(s, "connect failed")
                continue
            if need is None or (status.replay_lsn is not None and status.replay_lsn >= need):
                return conn, "standby"
            try:
                replay = parse_lsn(conn.exec_driver_sql(_REPLAY_LSN).scalar_one())
                conn.rollback()
            except DBAPIError:
                conn.close()
                self._mark_unreachable(s, "query failed")
                continue
            if replay is not None and replay >= need:
                return conn, "standby"
            conn.close()
            behind_own_write = True
        return None, "primary_own_write" if behind_own_write else "primary_no_standby"

    def _mark_unreachable(self, s: Standby, why: str) -> None:
        s.status = StandbyStatus("unreachable", checked_at=time.monotonic(), error=why)
        s.engine.dispose()

    # -- the monitor ---------------------------------------------------------------------------------------
    def check(self) -> None:
        """One round: the primary's WAL position, then each standby's state, replay position and lag."""
        if not self.standbys:
            return
        now = time.monotonic()
        try:
            with self.primary.connect() as c:
                p = parse_lsn(c.exec_driver_sql(_PRIMARY_LSN).scalar_one())
                c.rollback()
        except DBAPIError:
            return  # the primary is down: health says so; the standbys keep their last states
        assert p is not None
        self._samples.append((now, p))
        while self._samples and self._samples[0][0] < now - self._retain_s:
            self._samples.popleft()
        for s in self.standbys:
            s.status = self._check_standby(s, now, p)
        self._prune_pending()

    def _check_standby(self, s: Standby, now: float, primary_lsn: int) -> StandbyStatus:
        try:
            with s.engine.connect() as c:
                in_recovery, replay_text, paused = c.exec_driver_sql(_STANDBY).one()
                c.rollback()
        except DBAPIError as exc:
            s.engine.dispose()
            return StandbyStatus("unreachable", checked_at=now, error=type(exc.orig).__name__)
        if not in_recovery:
            return StandbyStatus("not_standby", checked_at=now, error="not in recovery (promoted?)")
        replay = parse_lsn(replay_text)
        if replay is None:
            return StandbyStatus("lagging", checked_at=now, error="nothing replayed yet")
        behind = max(0, primary_lsn - replay)
        lag_s = 0.0
        if behind:
            # The first retained check that saw WAL past the standby's replay position.
            first = next((t for t, lsn in self._samples if lsn > replay), now)
            lag_s = now - first
        state: State = "ok"
        if lag_s > self.max_lag_s:
            state = "paused" if paused else "lagging"
        return StandbyStatus(state, lag_s, behind, replay, now, "replay paused" if paused else None)

    def _prune_pending(self) -> None:
        replays = [s.status.replay_lsn for s in self.standbys]
        if any(r is None for r in replays):
            return
        floor = min(r for r in replays if r is not None)
        with self._lock:
            for reader in [r for r, lsn in self._pending.items() if lsn <= floor]:
                del self._pending[reader]

    def start(self) -> None:
        """Check once now, then every ``check_interval_s`` in a daemon thread (one per worker)."""
        if not self.standbys or self._thread is not None:
            return
        self.check()
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="priordrive-replica-monitor", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(self.check_interval_s):
            try:
                self.check()
            except Exception:  # noqa: BLE001 -- the monitor must outlive any one failed round
                continue

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(self.check_interval_s + 2 * CONNECT_TIMEOUT_S + 5)
            self._thread = None

    def dispose(self) -> None:
        self.stop()
        for s in self.standbys:
            s.engine.dispose()

    # -- health --------------------------------------------------------------------------------------------
    def replicas(self) -> list[dict[str, Any]]:
        now = time.monotonic()
        return [s.describe(now) for s in self.standbys]

    @property
    def degraded(self) -> bool:
        return any(s.status.state != "ok" for s in self.standbys)
