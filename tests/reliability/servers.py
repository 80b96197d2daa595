"""Servers the reliability tests start and break: an in-thread uvicorn over any settings, a `priordrive serve`
subprocess to SIGKILL, a throwaway PostgreSQL cluster to SIGSTOP / stop, and a client that sends part of a body."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from clients.local_server import LocalServer, start_serve
from service.app import create_app
from service.settings import Settings
from tests.conftest import free_port
from tests.servers import serve_in_thread

PGBIN = Path("/usr/lib/postgresql/15/bin")


@contextmanager
def thread_server(settings: Settings) -> Iterator[str]:
    """The app of ``settings`` on a free port (tests/servers.py ``serve_in_thread``: start deadline)."""
    with serve_in_thread(create_app(settings), free_port(), log_level="critical") as base:
        yield base


class Serve:
    """`priordrive serve` (one worker, so SIGKILL of the pid kills the whole server)."""

    def __init__(self, db: str, tmp: Path) -> None:
        self.db, self.tmp = db, tmp
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.server: LocalServer | None = None
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        log = self.tmp / f"serve-{self.port}-{time.monotonic_ns()}.log"
        self.server = start_serve(["--db", self.db, "--workers", "1"], port=self.port, log=log, timeout_s=60)
        self.proc = self.server.proc

    def kill(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(20)

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop(20)


class PgCluster:
    """A PostgreSQL 15 cluster of this test alone (as scripts/test.sh starts one): initdb / pg_ctl as the
    postgres user, a temporary folder, a free port. SIGSTOP / SIGCONT reach the postmaster and all its backends."""

    def __init__(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="priordrive-stall-"))
        self.port = free_port()
        self.runas = ["runuser", "-u", "postgres", "--"] if os.getuid() == 0 else []
        self.url = f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/stall"

    def _run(self, *args: str) -> None:
        subprocess.run([*self.runas, *args], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def init(self) -> None:
        os.chmod(self.dir, 0o755)
        if os.getuid() == 0:
            shutil.chown(self.dir, "postgres")
        self._run(str(PGBIN / "initdb"), "-D", str(self.dir / "data"), "-U", "postgres", "--auth=trust", "-E", "UTF8")
        self.start()
        self._run(str(PGBIN / "createdb"), "-h", "127.0.0.1", "-p", str(self.port), "-U", "postgres", "stall")

    def start(self) -> None:
        opts = f"-p {self.port} -k {self.dir} -c listen_addresses=127.0.0.1 -c fsync=off"
        self._run(str(PGBIN / "pg_ctl"), "-D", str(self.dir / "data"), "-l", str(self.dir / "log"), "-w", "-o", opts,
                  "start")  # fmt: skip

    def stop(self) -> None:
        subprocess.run([*self.runas, str(PGBIN / "pg_ctl"), "-D", str(self.dir / "data"), "-m", "immediate", "stop"],
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip

    def pids(self) -> list[int]:
        """The postmaster and every process it forked (backends, checkpointer, ...)."""
        pid_file = self.dir / "data" / "postmaster.pid"
        if not pid_file.exists():
            return []
        root = int(pid_file.read_text().split()[0])
        out = [root]
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
                except (OSError, IndexError, ValueError):
                    continue
                if ppid == root:
                    out.append(int(entry.name))
        return out

    def signal(self, sig: signal.Signals) -> None:
        for pid in self.pids():
            with suppress(ProcessLookupError):
                os.kill(pid, sig)

    def remove(self) -> None:
        self.signal(signal.SIGCONT)
        self.stop()
        shutil.rmtree(self.dir, ignore_errors=True)


def available_pg() -> bool:
    return (PGBIN / "initdb").exists() and (os.getuid() != 0 or shutil.which("runuser") is not None)


def send_partial(base: str, path: str, headers: dict[str, str], body: bytes, declared: int,
                 close: bool = False, wait_s: float = 5.0) -> bytes:  # fmt: skip
    """Declare ``declared`` body bytes, send ``body`` (fewer), then close at once or wait for an answer."""
    host, port = base.removeprefix("http://").split(":")
    s = socket.create_connection((host, int(port)), timeout=wait_s)
    try:
        head = [f"POST {path} HTTP/1.1", f"Host: {host}", f"Content-Length: {declared}"]
        head += [f"{k}: {v}" for k, v in headers.items()]
        s.sendall(("\r\n".join(head) + "\r\n\r\n").encode() + body)
        if close:
            return b""
        try:
            return s.recv(65536)
        except TimeoutError:
            return b""
    finally:
        s.close()
