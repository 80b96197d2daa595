"""A local ``priordrive serve`` process, for what needs a server of its own: the fleet simulator without
``--server``, the benchmarks, the tests. A free port, the process, the wait until GET /v1/health answers 200
(each worker imports torch and loads the served models first: minutes at worst on a loaded 2-core machine),
and the stop. Talks HTTP only; the server is started as ``python -m cli serve``."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import httpx

START_TIMEOUT_S = 180.0


class ServerStartError(RuntimeError):
    """``priordrive serve`` exited or did not become healthy in time; the message ends with its log's tail."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class LocalServer:
    proc: subprocess.Popen[Any]
    base: str
    log: Path | None

    def log_tail(self, chars: int = 2000) -> str:
        return self.log.read_text(errors="replace")[-chars:] if self.log and self.log.exists() else ""

    def stop(self, timeout_s: float = 30.0) -> None:
        """SIGTERM (uvicorn's graceful shutdown), SIGKILL after ``timeout_s``."""
        if self.proc.poll() is not None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)


def start_serve(
    args: Sequence[str] = (),
    *,
    env: Mapping[str, str] | None = None,
    cwd: Path | None = None,
    log: Path | None = None,
    port: int | None = None,
    timeout_s: float = START_TIMEOUT_S,
) -> LocalServer:
    """``priordrive serve --port PORT ARGS`` with ``env`` (the whole environment when given), its stderr (the
    logs) to ``log``, else discarded, as its stdout; returns once it is healthy, else stops it and raises
    ``ServerStartError``."""
    port = free_port() if port is None else port
    out: IO[bytes] | int = log.open("wb") if log is not None else subprocess.DEVNULL
    try:
        proc = subprocess.Popen([sys.executable, "-m", "cli", "serve", "--port", str(port), *args],
                                stdout=subprocess.DEVNULL, stderr=out, env=dict(env) if env is not None else None,
                                cwd=cwd)  # fmt: skip
    finally:
        if not isinstance(out, int):
            out.close()  # the child holds its own descriptor
    server = LocalServer(proc, f"http://127.0.0.1:{port}", log)
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise ServerStartError(f"priordrive serve exited with {proc.returncode}: {server.log_tail()}")
        try:
            if httpx.get(f"{server.base}/v1/health", timeout=2).status_code == 200:
                return server
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            server.stop()
            raise ServerStartError(f"priordrive serve not healthy on {server.base} within {timeout_s:.0f} s: "
                                   f"{server.log_tail()}")  # fmt: skip
        time.sleep(0.2)


@contextmanager
def serving(args: Sequence[str] = (), **kw: Any) -> Iterator[LocalServer]:
    """``start_serve`` for the length of a ``with`` block."""
    server = start_serve(args, **kw)
    try:
        yield server
    finally:
        server.stop()
