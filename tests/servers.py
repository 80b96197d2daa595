"""Servers and threads with deadlines: a server that does not start, a barrier that does not fill or a thread
that does not finish is a red test with the reason, never a hung run."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import pytest
import uvicorn

START_DEADLINE_S = 30.0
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
