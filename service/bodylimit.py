"""ASGI middleware: refuse request bodies over the size cap with 413 problem+json, before parsing them."""

from __future__ import annotations

from typing import Any

from service.problems import Problem, problem_response


class BodyLimit:
    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    def _problem(self) -> Problem:
        return Problem(413, "Payload too large", f"request body over {self.max_bytes} bytes", field="/")

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._send_413(scope, receive, send)
            return
        seen = 0

        async def limited() -> Any:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    # An HTTPException passes FastAPI's body parsing untouched and reaches the Problem handler.
                    raise self._problem()
            return message

        await self.app(scope, limited, send)

    async def _send_413(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        p = self._problem()
        errors = [{"field": "/", "message": p.detail}]
        await problem_response(413, p.title, p.detail, p.kind, errors, scope["path"])(scope, receive, send)
