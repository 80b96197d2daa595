"""RFC 9457 problem+json errors. Every 4xx/5xx the API sends has this shape and names the field at fault."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import orjson
from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.exc import DataError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.responses import Response

from service.errors import Busy, Conflict, DomainError, Forbidden, InvalidInput, NotFound, StoreFull

PROBLEM_TYPE_BASE = "https://priordrive.dev/problems/"
MEDIA_TYPE = "application/problem+json"


class Problem(HTTPException):
    """An error answered as problem+json. ``field`` is a JSON pointer (body) or a parameter name (query)."""

    def __init__(
        self,
        status: int,
        title: str,
        detail: str,
        field: str | None = None,
        kind: str | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(status, detail, headers)
        self.status = status
        self.title = title
        self.detail = detail
        self.field = field
        self.kind = kind or title.lower().replace(" ", "-")
        self.headers = headers


class ProblemError(BaseModel):
    model_config = ConfigDict(populate_by_name=True)
    field: str = Field(description="JSON pointer into the body, or a parameter / header name")
    in_: str | None = Field(default=None, alias="in", description="body | query | header | path")
    message: str


class ProblemOut(BaseModel):
    """The problem+json document (RFC 9457) of every 4xx / 5xx answer."""

    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None
    field: str | None = Field(default=None, description="the first field at fault")
    errors: list[ProblemError] | None = None


class FastJSON(Response):
    media_type = "application/json"

    def render(self, content: Any) -> bytes:
        return orjson.dumps(content, option=orjson.OPT_SERIALIZE_NUMPY)


def problem_response(
    status: int,
    title: str,
    detail: str,
    kind: str,
    errors: list[dict[str, str]] | None = None,
    instance: str | None = None,
    headers: Mapping[str, str] | None = None,
) -> Response:
    body: dict[str, Any] = {"type": PROBLEM_TYPE_BASE + kind, "title": title, "status": status, "detail": detail}
    if instance:
        body["instance"] = instance
    if errors:
        body["errors"] = errors
        body["field"] = errors[0]["field"]
    return Response(orjson.dumps(body), status_code=status, media_type=MEDIA_TYPE, headers=headers)


def _pointer(loc: tuple[Any, ...]) -> tuple[str, str]:
    """FastAPI error location -> (JSON pointer or parameter name, where)."""
    where = str(loc[0]) if loc else "body"
    rest = [str(p) for p in loc[1:]]
    if where == "body":
        return "/" + "/".join(rest) if rest else "/", where
    return ".".join(rest) if rest else where, where


_STATUS_TITLES = {
    400: "Bad request", 401: "Unauthorized", 403: "Forbidden", 404: "Not found", 405: "Method not allowed",
    409: "Conflict", 413: "Payload too large", 415: "Unsupported media type", 422: "Unprocessable content",
    429: "Too many requests", 503: "Service unavailable",
}  # fmt: skip


_DOMAIN_STATUS: dict[type[DomainError], tuple[int, str]] = {
    InvalidInput: (422, "Invalid request"),
    Conflict: (409, "Conflict"),
    Busy: (503, "Service unavailable"),
    NotFound: (404, "Not found"),
    Forbidden: (403, "Forbidden"),
    StoreFull: (507, "Insufficient storage"),
}


RETRY_AFTER_S = 5


def unavailable(instance: str, detail: str = "the database is unreachable; retry later",
                retry_after_s: int = RETRY_AFTER_S) -> Response:  # fmt: skip
    """503 with Retry-After: the database is down, hung, or every connection is busy."""
    return problem_response(503, "Service unavailable", detail, "unavailable", instance=instance,
                            headers={"Retry-After": str(retry_after_s)})  # fmt: skip


def install(app: FastAPI, retry_after_s: int = RETRY_AFTER_S) -> None:
    @app.exception_handler(DomainError)
    async def _domain(request: Request, exc: DomainError) -> Response:
        """The one mapping of domain errors to problem+json."""
        status, title = next((v for k, v in _DOMAIN_STATUS.items() if isinstance(exc, k)), (422, "Invalid request"))
        errors = [{"field": exc.field, "message": exc.message}] if exc.field else None
        headers = {"Retry-After": str(exc.retry_after_s)} if isinstance(exc, Busy) else None
        kind = "unavailable" if isinstance(exc, Busy) else title.lower().replace(" ", "-")
        return problem_response(status, title, exc.message, kind, errors, request.url.path, headers=headers)

    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem) -> Response:
        errors = [{"field": exc.field, "message": exc.detail}] if exc.field else None
        return problem_response(
            exc.status, exc.title, exc.detail, exc.kind, errors, request.url.path, headers=exc.headers
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> Response:
        errors = []
        malformed = False
        for err in exc.errors():
            field, where = _pointer(tuple(err.get("loc", ())))
            if err.get("type") == "json_invalid":
                malformed = True
                ctx = err.get("ctx") or {}
                msg = f"malformed JSON: {ctx.get('error', err.get('msg'))}"
                errors.append({"field": "/", "message": msg})
                continue
            errors.append({"field": field, "in": where, "message": str(err.get("msg"))})
        status = 400 if malformed else 422
        first = errors[0] if errors else {"field": "/", "message": "invalid request"}
        detail = f"{first['field']}: {first['message']}"
        if len(errors) > 1:
            detail += f" (and {len(errors) - 1} more)"
        title = "Malformed request body" if malformed else "Invalid request"
        return problem_response(status, title, detail, "malformed-json" if malformed else "validation", errors,
                                request.url.path)  # fmt: skip

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        title = _STATUS_TITLES.get(exc.status_code, "Error")
        detail = exc.detail if isinstance(exc.detail, str) else title
        return problem_response(exc.status_code, title, detail, title.lower().replace(" ", "-"),
                                instance=request.url.path, headers=getattr(exc, "headers", None))  # fmt: skip

    @app.exception_handler(OperationalError)
    async def _db_down(request: Request, exc: OperationalError) -> Response:
        # One line, no traceback: an outage logs once per request, not a stack each.
        logging.getLogger("priordrive").warning("database unavailable on %s: %s", request.url.path,
                                                str(exc.orig).strip().splitlines()[:1])  # fmt: skip
        return unavailable(request.url.path, retry_after_s=retry_after_s)

    @app.exception_handler(PoolTimeout)
    async def _pool_busy(request: Request, exc: PoolTimeout) -> Response:
        logging.getLogger("priordrive").warning("no database connection free in time on %s", request.url.path)
        return unavailable(request.url.path, "every database connection is busy; retry later", retry_after_s)

    @app.exception_handler(DataError)
    async def _data(request: Request, exc: DataError) -> Response:
        # A value the database refuses that validation let through: the client's, so 400, never a 500.
        logging.getLogger("priordrive").warning("database refused a value on %s: %s", request.url.path,
                                                str(exc.orig).strip().splitlines()[:1])  # fmt: skip
        return problem_response(400, "Bad request", "a value of the request is not storable", "bad-request",
                                instance=request.url.path)  # fmt: skip

    @app.exception_handler(ClientDisconnect)
    async def _gone(request: Request, exc: ClientDisconnect) -> Response:
        # The client closed the connection before its body arrived: nobody reads this answer.
        logging.getLogger("priordrive").info("client disconnected before its body arrived on %s", request.url.path)
        return problem_response(400, "Bad request", "client disconnected", "client-disconnected",
                                instance=request.url.path)  # fmt: skip

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> Response:
        # Never leak a traceback; the server log has it.
        logging.getLogger("priordrive").error("unhandled error on %s: %r", request.url.path, exc)
        return problem_response(500, "Internal server error", "unexpected error; see the server log", "internal",
                                instance=request.url.path)  # fmt: skip
