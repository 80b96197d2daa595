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

from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError
from starlette.concurrency import run_in_threadpool

from service.problems import MEDIA_TYPE, Problem, ProblemOut

M = TypeVar("M", bound=BaseModel)
# Models referenced by hand from the OpenAPI document (bodies read by ``json_body``, non-JSON responses).
_MODELS: dict[str, type[BaseModel]] = {ProblemOut.__name__: ProblemOut}
_REF = "#/components/schemas/{model}"


def _is_json(content_type: str) -> bool:
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


def json_body(model: type[M], in_thread: bool = False) -> Callable[[Request], Awaitable[M]]:
    """``in_thread``: validate in the threadpool (large bodies), not on the event loop (small, hot ones)."""
    register_schema(model)

    async def parse(request: Request) -> M:
        content_type = request.headers.get("content-type", "application/json")
        if not _is_json(content_type):
            raise Problem(415, "Unsupported media type", f"the body must be application/json, not {content_type!r}",
                          field="Content-Type")  # fmt: skip
        raw = await request.body()
        try:
            if in_thread:
                return await run_in_threadpool(model.model_validate_json, raw)
            return model.model_validate_json(raw)
        except ValidationError as exc:
            errors = [{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_url=False)]
            raise RequestValidationError(errors) from None

    return parse


def register_schema(model: type[BaseModel]) -> dict[str, str]:
    """Put ``model`` into the OpenAPI components; returns the reference to it."""
    _MODELS[model.__name__] = model
    return {"$ref": _REF.format(model=model.__name__)}


def openapi_body(model: type[BaseModel]) -> dict[str, Any]:
    """``openapi_extra`` of a route whose body ``json_body(model)`` reads."""
    ref = {"$ref": _REF.format(model=model.__name__)}
    return {"requestBody": {"required": True, "content": {"application/json": {"schema": ref}}}}


def openapi_document(document: dict[str, Any]) -> dict[str, Any]:
    """The generated document plus the hand-referenced models, with errors documented as problem+json."""
    schemas = document.setdefault("components", {}).setdefault("schemas", {})
    for name, model in _MODELS.items():
        schema = model.model_json_schema(ref_template=_REF, by_alias=True)
        schemas.update(schema.pop("$defs", {}))
        schemas[name] = schema
    problem = {MEDIA_TYPE: {"schema": {"$ref": _REF.format(model=ProblemOut.__name__)}}}
    for operations in document.get("paths", {}).values():
        for op in operations.values():
            responses = op.setdefault("responses", {})
            for status, response in responses.items():
                if status != "default" and int(status) >= 400:
                    response["content"] = problem
            responses["default"] = {"description": "an error, as problem+json (RFC 9457)", "content": problem}
    # FastAPI's own 422 shapes are never sent (service.problems answers every validation error).
    for name in ("HTTPValidationError", "ValidationError"):
        schemas.pop(name, None)
    return document
