"""One ASGI middleware per request: request id, Prometheus request metrics, the request log line.

Pure ASGI (no BaseHTTPMiddleware) so that streaming and the body limit behave as without it. It is the
outermost layer: its timing and sizes include the body limit's 413s and the problem+json error responses.
"""

from __future__ import annotations

import re
import time
import uuid
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.observability.logs import access_logger
from service.observability.metrics import UNMATCHED, observe_request

REQUEST_ID_HEADER = "x-request-id"
# A caller's request id is echoed only when it is short and plain (it lands in logs); otherwise a new one.
_REQUEST_ID = re.compile(r"^[A-Za-z0-9._:\-]{1,128}$", re.ASCII)
# Keys the endpoints leave in ``request.state`` for the log line (set by service.deps.authenticate).
PRINCIPAL_ID = "principal_id"
PRINCIPAL_ROLE = "principal_role"


def request_id_of(scope: Scope) -> str:
    for name, value in scope.get("headers", ()):
        if name == b"x-request-id":
            raw = value.decode("latin-1")
            if _REQUEST_ID.match(raw):
                return raw
            break
    return uuid.uuid4().hex


def route_template(scope: Scope) -> str:
    route = scope.get("route")
    path = getattr(route, "path", None)
    return path if isinstance(path, str) and path else UNMATCHED


class RequestObserver:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        self.log = access_logger()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        rid = request_id_of(scope)
        state: dict[str, Any] = scope.setdefault("state", {})
        state["request_id"] = rid
        sizes = [0, 0]  # request, response body bytes
        status = [500]

        async def counting_receive() -> Message:
            msg = await receive()
            if msg["type"] == "http.request":
                sizes[0] += len(msg.get("body", b""))
            return msg

        async def echoing_send(msg: Message) -> None:
            if msg["type"] == "http.response.start":
                status[0] = int(msg["status"])
                msg["headers"] = [*msg.get("headers", []), (b"x-request-id", rid.encode("latin-1"))]
            elif msg["type"] == "http.response.body":
                sizes[1] += len(msg.get("body", b""))
            await send(msg)

        try:
            await self.app(scope, counting_receive, echoing_send)
        finally:
            seconds = time.perf_counter() - t0
            method, route = scope["method"], route_template(scope)
            observe_request(method, route, status[0], seconds, sizes[0], sizes[1])
            client = scope.get("client")
            self.log.info(
                "request",
                extra={
                    "request_id": rid,
                    "method": method,
                    "route": route,
                    "path": scope.get("path", ""),
                    "status": status[0],
                    "duration_ms": round(seconds * 1000.0, 3),
                    "request_bytes": sizes[0],
                    "response_bytes": sizes[1],
                    "principal_id": state.get(PRINCIPAL_ID),
                    "role": state.get(PRINCIPAL_ROLE),
                    "client": client[0] if client else None,
                },
            )
