"""Request bodies validated straight from their JSON bytes.

FastAPI parses a body to Python objects and then validates those; for point-heavy uploads pydantic's own JSON
mode is several times faster (40 elements x 20 points: 0.22 ms against 1.44 ms for ``json`` + validate, on
this machine). ``json_body(Model)`` is a dependency that does that, answers what FastAPI would (422 naming the
field, 400 for malformed JSON, through the same handler) plus 415 for a body that is not JSON, and registers
the model so that the OpenAPI document still shows the request body (``openapi_body``, ``openapi_document``).

``openapi_document`` also states what errors really look like: every 4xx / 5xx answer is problem+json
(``ProblemOut``), documented as each operation's ``default`` response and in place of FastAPI's 422 schema.
"""

from __future__ import annotations

import re
from collections.abc import Awaitable, Callable, Iterator, Mapping
from datetime import datetime
from typing import Any, TypeVar

import orjson
from fastapi import Request
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError
from starlette.concurrency import run_in_threadpool

from service.problems import MEDIA_TYPE, FastJSON, Problem, ProblemOut

M = TypeVar("M", bound=BaseModel)
# Models referenced by hand from the OpenAPI document (bodies read by ``json_body``, non-JSON responses).
_MODELS: dict[str, type[BaseModel]] = {ProblemOut.__name__: ProblemOut}
_REF = "#/components/schemas/{model}"


def media_type(content_type: str) -> str:
    """The media type of a Content-Type value: lower case, parameters (``; charset=...``) dropped."""
    return content_type.split(";", 1)[0].strip().lower()


def _is_json(content_type: str) -> bool:
    media = media_type(content_type)
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


# Object keys (a string followed by a colon) and braces; the general scanner, for bodies with escapes.
_KEYS = re.compile(rb'"(?:[^"\\]|\\.)*"\s*:|[{}]')
_NOT_BRACES = bytes(b for b in range(256) if b not in b"{}")


def _key_tokens(raw: bytes) -> Iterator[bytes]:
    """Braces and object keys (as their quoted text) in order. Without backslashes every quote delimits a
    string, so splitting at quotes and keeping the braces between strings (``bytes.translate``, in C) walks a
    point-heavy upload ~20x faster than a regex over every byte."""
    if b"\\" in raw:
        for m in _KEYS.finditer(raw):
            tok = m.group()
            yield tok if tok in (b"{", b"}") else orjson.dumps(orjson.loads(tok[: tok.rindex(b'"') + 1]))
        return
    parts = raw.split(b'"')
    for i, part in enumerate(parts):
        if i % 2:
            if i + 1 < len(parts) and parts[i + 1].lstrip().startswith(b":"):
                yield b'"' + part + b'"'
        else:
            for brace in part.translate(None, _NOT_BRACES):
                yield b"{" if brace == 0x7B else b"}"


def duplicate_key(raw: bytes) -> str | None:
    """The first key that appears twice in one object of a (valid) JSON text, else None. JSON parsers keep the
    last one silently; two readers of one body could then disagree on what it says."""
    stack: list[set[bytes]] = []
    for tok in _key_tokens(raw):
        if tok == b"{":
            stack.append(set())
        elif tok == b"}":
            if stack:
                stack.pop()
        elif stack:
            if tok in stack[-1]:
                return str(orjson.loads(tok))
            stack[-1].add(tok)
    return None


def _strings_with_nul(value: Any, path: str = "") -> Iterator[str]:
    if isinstance(value, str):
        if "\x00" in value:
            yield path or "/"
    elif isinstance(value, dict):
        for k, v in value.items():
            if "\x00" in k:
                yield f"{path}/{k}"
            yield from _strings_with_nul(v, f"{path}/{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _strings_with_nul(v, f"{path}/{i}")


def _refuse(field: str, message: str) -> RequestValidationError:
    return RequestValidationError([{"loc": ("body", *[p for p in field.split("/") if p]), "msg": message,
                                    "type": "value_error"}])  # fmt: skip


# A key followed by whitespace before its colon: ``raw.count(b'":')`` would not see it.
_SPACED_KEY = re.compile(rb'"\s+:')
_LEAVES = (str, int, float, tuple, datetime)  # values that hold no object (tuples: fixed-length point pairs)


def _keys_kept(value: Any) -> int:
    """Object keys a parse kept (each duplicate once), counted on the validated model: its set fields and dict
    keys. Lists are entered only when they hold objects or lists; what is skipped only lowers the count."""
    if value is None or isinstance(value, _LEAVES):
        return 0
    fields = getattr(value, "__pydantic_fields_set__", None)  # a model (faster than BaseModel's ABC isinstance)
    if fields is not None:
        n = len(fields)
        for f in fields:
            n += _keys_kept(getattr(value, f))
        return n
    if isinstance(value, dict):
        return len(value) + sum(_keys_kept(v) for v in value.values())
    if isinstance(value, list) and value and not isinstance(value[0], _LEAVES):
        return sum(_keys_kept(v) for v in value)
    return 0


def _no_duplicates_fast(raw: bytes, parsed: BaseModel) -> bool:
    """True only when ``raw`` surely has no duplicate key: without backslashes every quote delimits a string,
    so each key ends in ``":`` (or a spaced colon, left to the scanner), and keys written = keys kept. Counting
    can only overcount what was written and undercount what was kept, so equality proves there is none."""
    if b"\\" in raw or _SPACED_KEY.search(raw) is not None:
        return False
    return raw.count(b'":') == _keys_kept(parsed)


def check_raw_json(raw: bytes, parsed: BaseModel | None = None) -> None:
    """What a schema cannot say about a body that parsed: no duplicate keys, no NUL characters in strings
    (PostgreSQL text and jsonb refuse them). ``parsed``: the body's validated model, which lets a count
    (``_no_duplicates_fast``, ~10x faster for point-heavy uploads) stand in for the scan when it proves enough."""
    if b"\\u0000" in raw:  # only then the (rarer, slower) walk that names the field
        for field in _strings_with_nul(orjson.loads(raw)):
            raise _refuse(field, "strings must not contain NUL characters")
    if parsed is not None and _no_duplicates_fast(raw, parsed):
        return
    key = duplicate_key(raw)
    if key is not None:
        raise RequestValidationError([{"loc": ("body",), "msg": f"duplicate object key {key!r}",
                                       "type": "value_error"}])  # fmt: skip


def body_errors(exc: ValidationError) -> RequestValidationError:
    """A body model's validation errors as FastAPI's own (every 422 alike: each field named under ``body``)."""
    return RequestValidationError([{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_url=False)])


def _validate(model: type[M], raw: bytes) -> M:
    try:
        out = model.model_validate_json(raw)
    except ValidationError as exc:
        raise body_errors(exc) from None
    check_raw_json(raw, out)
    return out


def json_body(model: type[M], in_thread: bool = False) -> Callable[[Request], Awaitable[M]]:
    """``in_thread``: validate in the threadpool (large bodies), not on the event loop (small, hot ones)."""
    register_schema(model)

    async def parse(request: Request) -> M:
        content_type = request.headers.get("content-type")
        if content_type is None or not _is_json(content_type):
            got = "no Content-Type" if content_type is None else repr(content_type)
            raise Problem(415, "Unsupported media type", f"the body must be application/json, not {got}",
                          field="Content-Type")  # fmt: skip
        raw = await request.body()
        if in_thread:
            return await run_in_threadpool(_validate, model, raw)
        return _validate(model, raw)

    return parse


def register_schema(model: type[BaseModel]) -> dict[str, str]:
    """Put ``model`` into the OpenAPI components; returns the reference to it."""
    _MODELS[model.__name__] = model
    return {"$ref": _REF.format(model=model.__name__)}


def openapi_body(model: type[BaseModel]) -> dict[str, Any]:
    """``openapi_extra`` of a route whose body ``json_body(model)`` reads."""
    ref = {"$ref": _REF.format(model=model.__name__)}
    return {"requestBody": {"required": True, "content": {"application/json": {"schema": ref}}}}


def created_or_found(
    model: type[BaseModel], found: str, more: Mapping[int, dict[str, Any]] | None = None
) -> dict[str, Any]:
    """Route arguments of an idempotent create: 201 with what it made, 200 with what an equal request made
    before (``found`` says when); ``more``: further ``responses`` by status. Answered by ``created_answer``."""
    responses = {200: {"model": model, "description": found}, **(more or {})}
    return {"status_code": 201, "response_model": model, "responses": responses}


def created_answer(content: Any, created: bool) -> FastJSON:
    """An idempotent create's answer: 201 when this request made it, 200 when it existed."""
    return FastJSON(content, status_code=201 if created else 200)


_ERRORS = {
    "400": "bad request (malformed JSON, a bad query value)",
    "401": "no, an unknown or a revoked API key",
    "403": "the key's role may not do this (or a vehicle key acts for another vehicle)",
    "408": "the request body did not arrive within timeouts.body_read_s",
    "409": "the idempotency key exists with a different body",
    "413": "the body is over limits.max_body_bytes",
    "415": "the body is not application/json (or has no Content-Type)",
    "422": "a value breaks the schema or a limit (the problem names the field)",
    "503": "the database is unreachable, hung or busy: retry after Retry-After seconds",
}
SECURITY_SCHEME = "bearer"


def openapi_document(document: dict[str, Any], limits: Any = None) -> dict[str, Any]:
    """The generated document plus the hand-referenced models, with errors documented as problem+json: every
    status an operation can answer (its key: 401 / 403; its body: 408 / 413 / 415; any: 400 / 422 / 503 with
    Retry-After), and the limits (settings) as schema bounds."""
    schemas = document.setdefault("components", {}).setdefault("schemas", {})
    for name, model in _MODELS.items():
        schema = model.model_json_schema(ref_template=_REF, by_alias=True)
        schemas.update(schema.pop("$defs", {}))
        schemas[name] = schema
    problem = {MEDIA_TYPE: {"schema": {"$ref": _REF.format(model=ProblemOut.__name__)}}}
    retry_after = {"Retry-After": {"required": True, "description": "seconds", "schema": {"type": "string"}}}
    for operations in document.get("paths", {}).values():
        for op in operations.values():
            responses = op.setdefault("responses", {})
            wanted = ["400", "422", "503"]
            if op.get("security"):
                wanted += ["401", "403"]
            if "requestBody" in op:
                wanted += ["408", "409", "413", "415"]
            for status in wanted:
                responses.setdefault(status, {"description": _ERRORS[status]})
            for status, response in responses.items():
                if status != "default" and int(status) >= 400:
                    response["content"] = problem
                    if status == "503":
                        response["headers"] = retry_after
            responses["default"] = {"description": "an error, as problem+json (RFC 9457)", "content": problem}
    # FastAPI's own 422 shapes are never sent (service.problems answers every validation error).
    for name in ("HTTPValidationError", "ValidationError"):
        schemas.pop(name, None)
    document["components"].setdefault("securitySchemes", {})[SECURITY_SCHEME] = {
        "type": "http", "scheme": "bearer",
        "description": "Authorization: Bearer <key>; roles vehicle, researcher, ops (`priordrive keys create`)",
    }  # fmt: skip
    if limits is not None:
        _bounds(document, limits)
    return document


def _number_schema(schema: dict[str, Any]) -> dict[str, Any]:
    """The non-null branch of an optional parameter's schema."""
    for branch in schema.get("anyOf", []):
        if branch.get("type") != "null":
            return branch  # type: ignore[no-any-return]
    return schema


def _bound_param(op: dict[str, Any], name: str, lo: float, hi: float) -> None:
    for p in op.get("parameters", []):
        if p["name"] == name:
            _number_schema(p["schema"]).update(minimum=lo, maximum=hi)


def _bounds(document: dict[str, Any], limits: Any) -> None:
    """Every limit the endpoints enforce (from settings), in the schema, so the document tells the truth."""
    paths = document.get("paths", {})
    priors = paths.get("/v1/priors", {}).get("get")
    if priors:
        _bound_param(priors, "range_x", 1.0, limits.max_range_x_m)
        _bound_param(priors, "range_y", 1.0, limits.max_range_y_m)
        _bound_param(priors, "search_radius", 0.0, limits.max_search_radius_m)
        _bound_param(priors, "max_local", 0, limits.max_max_local)
        _bound_param(priors, "points", limits.min_points, limits.max_points)
        _bound_param(priors, "max_age_s", 0.0, 1e10)
    elements = paths.get("/v1/elements", {}).get("get")
    if elements:
        _bound_param(elements, "limit", 1, limits.elements_max_limit)
    schemas = document["components"]["schemas"]
    if "UploadIn" in schemas:
        schemas["UploadIn"]["properties"]["elements"]["maxItems"] = limits.max_elements_per_upload
    if "UploadElement" in schemas:
        pts = schemas["UploadElement"]["properties"]["points"]
        pts.update(minItems=limits.min_points_per_element, maxItems=limits.max_points_per_element)
        x, y = pts["items"]["prefixItems"]
        x.update(minimum=-(limits.upload_window_x_m + limits.upload_window_slack_m),
                 maximum=limits.upload_window_x_m + limits.upload_window_slack_m)  # fmt: skip
        y.update(minimum=-(limits.upload_window_y_m + limits.upload_window_slack_m),
                 maximum=limits.upload_window_y_m + limits.upload_window_slack_m)  # fmt: skip
