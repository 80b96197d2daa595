"""ASGI middleware: every request is answered within a deadline, if need be with 503 + Retry-After.

A hung database (a SIGSTOPped server keeps its sockets open, so no client-side socket timeout fires) would
otherwise hold every request for the whole stall. The endpoint's work cannot be cancelled where it blocks (a
worker thread in a driver call); it goes on in the background and its late answer is dropped, while the client
gets the 503 at the deadline. What it writes still commits or rolls back whole, so a client's retry of an
upload finds it stored (200) or stores it (201).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Mapping
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.problems import unavailable

_log = logging.getLogger("priordrive")


class Deadline:
    def __init__(self, app: ASGIApp, seconds: float, retry_after_s: int, per_path: Mapping[str, float]) -> None:
        self.app = app
        self.seconds = seconds
        self.retry_after_s = retry_after_s
        self.per_path = dict(per_path)
        self._orphans: set[asyncio.Task[None]] = set()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False
        late = False

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if late:
                return  # answered already at the deadline
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        task = asyncio.ensure_future(self.app(scope, receive, guarded_send))
        seconds = self.per_path.get(scope.get("path", ""), self.seconds)
        done, _ = await asyncio.wait({task}, timeout=seconds)
        if task in done or started:  # a response under way is not cut off
            await task
            return
        late = True
        self._orphans.add(task)
        task.add_done_callback(self._reap)
        _log.warning("no answer within %.3g s on %s: 503", seconds, scope.get("path", ""))
        response = unavailable(scope.get("path", ""), f"no answer within {seconds:g} s (database busy or "
                               "unreachable); retry later", self.retry_after_s)  # fmt: skip
        await response(scope, receive, send)

    def _reap(self, task: asyncio.Task[Any]) -> None:
        self._orphans.discard(task)
        if not task.cancelled() and task.exception() is not None:
            _log.info("request answered at its deadline ended later with %r", task.exception())
