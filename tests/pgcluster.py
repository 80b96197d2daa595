"""Throwaway PostgreSQL 15 clusters for tests and benchmarks: a primary and hot standbys streaming from it.

Each cluster lives in its own temporary folder on free loopback ports, apart from any shared dev cluster.
``initdb`` / ``pg_ctl`` refuse to run as root, so as root they run as the ``postgres`` user (``runuser``) on a
folder it owns, as scripts/test.sh does. Every step has a deadline: a hung server fails the caller, never hangs it.

    with Primary.create() as primary, primary.create_standby() as standby:
        standby.pause_replay(); ...; standby.stop()

As a command (for bench/priors_query.py --read-replica, docs/scaling.md):
    python -m tests.pgcluster up DIR      # prints the primary's and the standby's URLs, leaves both running
    python -m tests.pgcluster down DIR
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

import psycopg

from clients.local_server import free_port

PGBIN = Path(os.environ.get("PRIORDRIVE_PGBIN", "/usr/lib/postgresql/15/bin"))
TOOLS = ("initdb", "pg_ctl", "pg_basebackup")
DB = "priordrive"
REPLICATION_USER = "replicator"
START_TIMEOUT_S = 60.0
STEP_TIMEOUT_S = 120.0  # initdb and pg_basebackup on a loaded 2-core machine
STREAMING_TIMEOUT_S = 30.0
# Speed over durability: these clusters are thrown away. (full_page_writes stays on: base backups rely on it;
# synchronous_commit too: a commit is then written out before it returns, so `wait_caught_up` waits for it.)
_FAST = ("-c fsync=off -c listen_addresses=127.0.0.1 -c wal_level=replica "
         "-c max_wal_senders=8 -c hot_standby=on -c max_connections=60")  # fmt: skip


def missing_tools() -> list[str]:
    """What this helper needs and lacks: PostgreSQL programs (Debian's postgresql-15), as root the postgres user."""
    missing = [t for t in TOOLS if not (PGBIN / t).is_file()]
    if os.geteuid() == 0:
        import pwd

        try:
            pwd.getpwnam("postgres")
        except KeyError:
            missing.append("user postgres")
    return missing


def _as_postgres() -> list[str]:
    return ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []


def _run(*args: str, timeout: float = STEP_TIMEOUT_S) -> None:
    proc = subprocess.run([*_as_postgres(), *args], capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"{Path(args[0]).name} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")


def _own_folder(prefix: str) -> Path:
    """A temporary folder the server user owns (pytest's tmp_path is root-only)."""
    d = Path(tempfile.mkdtemp(prefix=prefix))
    d.chmod(0o755)
    if os.geteuid() == 0:
        shutil.chown(d, "postgres")
    return d


def _wait(what: str, ready: object, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            if ready():  # type: ignore[operator]
                return
        except (psycopg.Error, OSError) as exc:
            last = exc
        time.sleep(0.1)
    raise TimeoutError(f"{what} within {timeout:.0f} s" + (f" (last error: {last})" if last else ""))


@dataclass
class Cluster:
    """One running server: its folder (data/, log, socket) and loopback port."""

    folder: Path
    port: int
    running: bool = field(default=True)

    @property
    def data(self) -> Path:
        return self.folder / "data"

    def url(self, db: str = DB, user: str = "postgres") -> str:
        return f"postgresql+psycopg://{user}@127.0.0.1:{self.port}/{db}"

    def dsn(self, db: str = DB) -> str:
        return f"host=127.0.0.1 port={self.port} user=postgres dbname={db} connect_timeout=5"

    def sql(self, statement: str, db: str = DB) -> list[tuple[object, ...]]:
        """Run one statement in autocommit; its rows (empty for a statement without any)."""
        with psycopg.connect(self.dsn(db), autocommit=True) as c:
            cur = c.execute(statement.encode())
            return list(cur.fetchall()) if cur.description else []

    def _start(self) -> None:
        # -w waits until the server accepts connections (a hot standby: read-only ones).
        _run(str(PGBIN / "pg_ctl"), "-D", str(self.data), "-l", str(self.folder / "log"), "-w",
             "-t", str(int(START_TIMEOUT_S)), "-o", f"-p {self.port} -k {self.folder} {_FAST}", "start",
             timeout=START_TIMEOUT_S + 10)  # fmt: skip
        self.running = True

    def stop(self, mode: str = "fast") -> None:
        if self.running:
            _run(str(PGBIN / "pg_ctl"), "-D", str(self.data), "-m", mode, "-w", "stop", timeout=START_TIMEOUT_S)
            self.running = False

    def log_tail(self, chars: int = 3000) -> str:
        try:
            return (self.folder / "log").read_text(errors="replace")[-chars:]
        except OSError:
            return ""

    def destroy(self) -> None:
        with suppress(RuntimeError, subprocess.TimeoutExpired):
            self.stop("immediate")
        shutil.rmtree(self.folder, ignore_errors=True)

    # A with-block owns the cluster: it is destroyed when the block ends, however it ends.
    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.destroy()


@dataclass
class Standby(Cluster):
    primary: Cluster | None = None

    def pause_replay(self) -> None:
        self.sql("SELECT pg_wal_replay_pause()")

    def resume_replay(self) -> None:
        self.sql("SELECT pg_wal_replay_resume()")

    def wait_caught_up(self, timeout: float = STREAMING_TIMEOUT_S) -> None:
        """Until the standby has replayed everything the primary had written when this was called."""
        assert self.primary is not None
        target = self.primary.sql("SELECT pg_current_wal_lsn()::text")[0][0]
        _wait("standby replay to catch up", lambda: self.sql(
            f"SELECT pg_last_wal_replay_lsn() >= '{target}'::pg_lsn")[0][0], timeout)  # fmt: skip


@dataclass
class Primary(Cluster):
    @classmethod
    def create(cls, folder: Path | None = None) -> Primary:
        """initdb + start + database ``priordrive`` with PostGIS + a replication user (trust on loopback)."""
        folder = folder or _own_folder("pd-primary-")
        primary = cls(folder, free_port(), running=False)
        # initdb's pg_hba.conf with --auth=trust already lets loopback replication connections in.
        _run(str(PGBIN / "initdb"), "-D", str(primary.data), "-U", "postgres", "--auth=trust", "-E", "UTF8")
        try:
            primary._start()
            primary.sql(f"CREATE DATABASE {DB}", db="postgres")
            primary.sql("CREATE EXTENSION IF NOT EXISTS postgis")
            primary.sql(f"CREATE ROLE {REPLICATION_USER} WITH REPLICATION LOGIN")
        except BaseException:
            primary.destroy()
            raise
        return primary

    def create_standby(self, folder: Path | None = None) -> Standby:
        """pg_basebackup -R (streaming, standby.signal + primary_conninfo written) + start + wait for streaming."""
        folder = folder or _own_folder("pd-standby-")
        standby = Standby(folder, free_port(), running=False, primary=self)
        try:
            _run(str(PGBIN / "pg_basebackup"), "-h", "127.0.0.1", "-p", str(self.port), "-U", REPLICATION_USER,
                 "-D", str(standby.data), "-R", "-X", "stream", "--checkpoint=fast", "--no-sync")  # fmt: skip
            standby._start()
            _wait("standby to stream from the primary", lambda: bool(self.sql(
                "SELECT count(*) > 0 FROM pg_stat_replication WHERE state = 'streaming'", db="postgres")[0][0]),
                STREAMING_TIMEOUT_S)  # fmt: skip
        except BaseException:
            log = standby.log_tail()
            standby.destroy()
            if isinstance(sys.exc_info()[1], Exception):
                raise RuntimeError(f"standby did not start; its log:\n{log}") from sys.exc_info()[1]
            raise
        return standby


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in ("up", "down"):
        print("usage: python -m tests.pgcluster up|down DIR", file=sys.stderr)
        return 2
    if missing := missing_tools():
        print(f"missing PostgreSQL programs in {PGBIN}: {', '.join(missing)}", file=sys.stderr)
        return 2
    root = Path(argv[1])
    state = root / "clusters.json"
    if argv[0] == "up":
        root.mkdir(parents=True, exist_ok=True)
        primary = Primary.create(_own_folder("pd-primary-"))
        standby = primary.create_standby(_own_folder("pd-standby-"))
        info = {"primary": [str(primary.folder), primary.port], "standby": [str(standby.folder), standby.port],
                "primary_url": primary.url(), "standby_url": standby.url()}  # fmt: skip
        state.write_text(json.dumps(info))
        print(json.dumps({"primary_url": info["primary_url"], "standby_url": info["standby_url"]}))
        return 0
    info = json.loads(state.read_text())
    for name in ("standby", "primary"):
        folder, port = info[name]
        Cluster(Path(folder), int(port)).destroy()
    state.unlink()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
