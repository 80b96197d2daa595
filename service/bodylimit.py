"""ASGI middleware: refuse request bodies over the size cap with 413 problem+json, before parsing them, and
bodies that do not arrive in time with 408 (a client that declares a body and sends part of it is not held on
to for ever)."""

from __future__ import annotations

import asyncio
import time
from typing import Any

from service.problems import Problem, problem_response


class BodyLimit:
    """``max_bytes`` for every path; ``sweep_bytes`` for the paths that carry a LiDAR sweep (``sweep_paths``);
    ``read_timeout_s``: the whole body must arrive within it (408)."""

    def __init__(self, app: Any, max_bytes: int, read_timeout_s: float | None = None, sweep_bytes: int | None = None,
                 sweep_paths: tuple[str, ...] = ()) -> None:  # fmt: skip
        self.app = app
        self.max_bytes = max_bytes
        self.read_timeout_s = read_timeout_s
        self.sweep_bytes = max_bytes if sweep_bytes is None else sweep_bytes
        self.sweep_paths = sweep_paths

    def _limit(self, path: str) -> int:
        sweep = any(path == p or (p.endswith("/") and path.startswith(p) and path.endswith("/sweep"))
                    for p in self.sweep_paths)  # fmt: skip
        return self.sweep_bytes if sweep else self.max_bytes

    def _problem(self, limit: int) -> Problem:
        return Problem(413, "Payload too large", f"request body over {limit} bytes", field="/")

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self._limit(scope["path"])
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await self._send_413(scope, receive, send, limit)
            return
        seen = 0
        complete = False
        deadline = None if self.read_timeout_s is None else time.monotonic() + self.read_timeout_s

        async def limited() -> Any:
            nonlocal seen, complete
            if complete or deadline is None:
                message = await receive()  # after the body: waiting for a disconnect is no body read
            else:
                try:
                    message = await asyncio.wait_for(receive(), max(deadline - time.monotonic(), 0.0))
                except TimeoutError:
                    # Raised inside the body read: it reaches the Problem handler as the 413 below does.
                    raise Problem(408, "Request timeout", f"the request body did not arrive within "
                                  f"{self.read_timeout_s} s", field="/") from None  # fmt: skip
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                complete = not message.get("more_body", False)
                if seen > limit:
                    # An HTTPException passes FastAPI's body parsing untouched and reaches the Problem handler.
                    raise self._problem(limit)
            return message

        await self.app(scope, limited, send)

    async def _send_413(self, scope: dict[str, Any], receive: Any, send: Any, limit: int) -> None:
        p = self._problem(limit)
        errors = [{"field": "/", "message": p.detail}]
        await problem_response(413, p.title, p.detail, p.kind, errors, scope["path"])(scope, receive, send)
