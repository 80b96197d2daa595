"""Servers and threads with deadlines: a server that does not start, a barrier that does not fill or a thread
that does not finish is a red test with the reason, never a hung run."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import uvicorn

from clients.local_server import START_TIMEOUT_S, LocalServer, ServerStartError, start_serve

START_DEADLINE_S = 30.0  # an app served in a thread of this process: imported already, nothing to load
# ``priordrive serve`` (a subprocess): every process -- the parent's weights check, then each worker -- imports
# torch, FastAPI and the store and loads the served models before the first health answer: measured 8.4-10.8 CPU-s
# in all for --workers 2 (about 3 a process), 15-20 s wall at load 5 on the 2 shared cores of the dev machine, and
# over 30 s wall when the suite shares them. Wall time follows the machine's load, so the wall deadline is the
# client's generous one and the start's cost is checked where load barely moves it: in CPU seconds, per process.
SERVE_START_CPU_S_PER_PROCESS = 10.0
THREAD_DEADLINE_S = 60.0


@contextmanager
def serve_in_thread(app: Any, port: int, log_level: str = "warning") -> Iterator[str]:
    """``app`` on a real uvicorn server on 127.0.0.1:``port`` in a thread; yields its base URL."""
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level=log_level))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + START_DEADLINE_S
    while not server.started:
        if not thread.is_alive():
            pytest.fail("test server exited before it started", pytrace=False)
        if time.monotonic() > deadline:
            pytest.fail(f"test server did not start within {START_DEADLINE_S:.0f} s", pytrace=False)
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(10)


def process_tree_cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system) used so far by process ``pid`` and its live descendants, each with its reaped
    children; None where there is no /proc (the check is then skipped)."""
    tick = os.sysconf("SC_CLK_TCK")
    stats: dict[int, list[str]] = {}
    try:
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                try:
                    with open(f"/proc/{entry}/stat") as f:
                        stats[int(entry)] = f.read().rsplit(")", 1)[1].split()
                except OSError:  # exited meanwhile
                    continue
    except FileNotFoundError:
        return None
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        if p in stats:  # fields after "(comm)": state ppid ... utime(11) stime(12) cutime(13) cstime(14)
            total += sum(int(v) for v in stats[p][11:15]) / tick
            todo += [c for c, st in stats.items() if int(st[1]) == p]
    return total


def start_serve_checked(args: Sequence[str], workers: int, env: Mapping[str, str], log: Path) -> LocalServer:
    """``priordrive serve ARGS --workers N``, healthy within the client's START_TIMEOUT_S (wall) and started in at
    most SERVE_START_CPU_S_PER_PROCESS CPU-s per process (the parent and N workers); a red test otherwise, with
    the wall and CPU time, the load average and the server's log tail."""
    argv = [*args, "--workers", str(workers)]
    t0 = time.monotonic()
    try:
        server = start_serve(argv, env=env, log=log, timeout_s=START_TIMEOUT_S)
    except ServerStartError as e:
        pytest.fail(f"priordrive serve {' '.join(argv)} ({time.monotonic() - t0:.0f} s, load average "
                    f"{os.getloadavg()[0]:.1f}): {e}", pytrace=False)  # fmt: skip
    wall = time.monotonic() - t0
    cpu = process_tree_cpu_s(server.proc.pid)
    budget = SERVE_START_CPU_S_PER_PROCESS * (workers + 1)
    if cpu is not None and cpu > budget:
        tail = server.log_tail()
        server.stop(15)
        pytest.fail(f"priordrive serve {' '.join(argv)} took {cpu:.1f} CPU-s to start, over its budget of {budget:.0f} "
                    f"({SERVE_START_CPU_S_PER_PROCESS:.0f} a process; {wall:.1f} s wall, load average "
                    f"{os.getloadavg()[0]:.1f}); its log's tail: {tail}", pytrace=False)  # fmt: skip
    return server


def run_together(jobs: Sequence[Callable[[], Any]], deadline_s: float = THREAD_DEADLINE_S) -> list[Any]:
    """Run ``jobs`` in threads released together by a barrier; their results in order. A job's exception, a
    barrier that does not fill or a thread still running at the deadline fails the test."""
    barrier = threading.Barrier(len(jobs), timeout=deadline_s)
    results: list[Any] = [None] * len(jobs)
    errors: list[BaseException] = []

    def run(i: int) -> None:
        try:
            barrier.wait()
            results[i] = jobs[i]()
        except BaseException as exc:  # noqa: BLE001 - reported in the test's thread below
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(i,), daemon=True) for i in range(len(jobs))]
    for t in threads:
        t.start()
    end = time.monotonic() + deadline_s
    for t in threads:
        t.join(max(0.0, end - time.monotonic()))
    if any(t.is_alive() for t in threads):
        pytest.fail(f"{sum(t.is_alive() for t in threads)} of {len(jobs)} threads still running after {deadline_s} s")
    if errors:
        raise errors[0]
    return results
