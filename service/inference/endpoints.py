from __future__ import annotations

import io
import time
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import orjson
from fastapi import APIRouter, Depends, Request, Response
from pydantic import BaseModel, ValidationError

from service.auth.keys import Role
from service.deps import AppState, Principal, Transactions, require, state, transactions
from service.inference import service
from service.inference.schemas import EncodeIn, EncodeOut, ModelsOut, PredictIn, PredictOptions, PredictOut
from service.inference.sweeps import ARROW_STREAM, sweep_from_arrow, sweep_from_rows
from service.priors.endpoints import viewer_of
from service.priors.service import Viewer
from service.problems import FastJSON, Problem
from service.routing import body_errors, media_type, openapi_body, register_schema

router = APIRouter(prefix="/v1", tags=["inference"])
NPY = "application/x-npy"


@router.get("/models", response_model=ModelsOut, summary="The models this server runs (loaded once per worker)")
def get_models(request: Request, _p: Principal = require(Role.RESEARCHER, Role.VEHICLE, Role.OPS)) -> Response:
    reg = state(request).models
    return FastJSON(
        {"models": [{**p.describe(), "default": name == reg.default} for name, p in reg.predictors.items()]}
    )


M = TypeVar("M", bound=BaseModel)


def _validated(model: type[M], raw: bytes | dict[str, Any]) -> M:
    """A body (JSON bytes, or the options of a binary body) validated; errors as every other 422 (fields named)."""
    try:
        # Options of a binary body came as JSON too: validated as JSON (the strict models' JSON rules).
        return model.model_validate_json(raw if isinstance(raw, bytes) else orjson.dumps(raw))
    except ValidationError as exc:
        raise body_errors(exc) from None


@dataclass(frozen=True)
class _ModelCall:
    """What every model endpoint starts from: the app, how to open units of work (in the pool thread), what the
    caller may see of other vehicles' ids, and the body's media type (JSON when the request does not say)."""

    st: AppState
    tx: Transactions
    viewer: Viewer
    media: str


async def _model_call(
    request: Request,
    principal: Principal = require(Role.RESEARCHER, Role.VEHICLE),
    tx: Transactions = Depends(transactions),
) -> _ModelCall:
    media = media_type(request.headers.get("content-type", "application/json"))
    return _ModelCall(state(request), tx, viewer_of(request, principal), media)


register_schema(PredictIn)
register_schema(EncodeIn)


@router.post(
    "/predict",
    response_model=PredictOut,
    summary="Run a served mapper on one LiDAR sweep with the store's priors for its pose",
    openapi_extra={
        **openapi_body(PredictIn),
        "description": f"Body: application/json (PredictIn) or {ARROW_STREAM} (columns x, y, z, intensity[, "
        "time_lag] float32; the options, PredictOptions, as JSON in the schema metadata key 'request').",
    },
    responses={503: {"description": "the inference queue is full (Retry-After)"}},
)
async def post_predict(request: Request, call: _ModelCall = Depends(_model_call)) -> Response:
    st, limits = call.st, call.st.settings.limits
    raw = await request.body()
    if call.media == ARROW_STREAM:
        options, sweep = sweep_from_arrow(raw, limits)
        opts = _validated(PredictOptions, options)
    elif call.media == "application/json":
        body = _validated(PredictIn, raw)
        sweep = sweep_from_rows(body.sweep, limits)
        opts = body
    else:
        raise Problem(415, "Unsupported media type", f"the body must be application/json or {ARROW_STREAM}",
                      field="Content-Type")  # fmt: skip
    predictor = st.models.get(opts.model)
    enqueued = time.perf_counter()

    def job() -> dict[str, Any]:
        waited = time.perf_counter() - enqueued
        return service.predict(call.tx, st.store, limits, predictor, opts, sweep, call.viewer, waited)

    return FastJSON(await st.pool.run(job))


@router.post(
    "/encode",
    response_model=EncodeOut,
    summary="UVE embeddings ([VEC] token, optionally per point) of vectors in the ego frame or a pose's priors",
    openapi_extra=openapi_body(EncodeIn),
    responses={200: {"content": {NPY: {}}, "description": "format npy: the (V, D) / (V, P, D) float32 array"}},
)
async def post_encode(request: Request, call: _ModelCall = Depends(_model_call)) -> Response:
    st = call.st
    if call.media != "application/json":
        raise Problem(415, "Unsupported media type", "the body must be application/json", field="Content-Type")
    body = _validated(EncodeIn, await request.body())
    predictor = st.models.get(body.model)

    def job() -> Any:
        return service.encode(call.tx, st.store, st.settings.limits, predictor, body, call.viewer)

    vec, pts, index, timing = await st.pool.run(job)
    if body.format == "npy":
        buf = io.BytesIO()
        np.save(buf, pts if pts is not None else vec, allow_pickle=False)
        return Response(buf.getvalue(), media_type=NPY, headers={"X-PriorDrive-Model": predictor.model_id,
                                                                "X-PriorDrive-Index": ",".join(map(str, index))})  # fmt: skip
    out: dict[str, Any] = {"model": predictor.model_id, "dim": int(vec.shape[1]) if vec.ndim == 2 else 0,
                           "vectors": len(index), "index": index, "embeddings": vec, "timing_ms": timing}  # fmt: skip
    if pts is not None:
        out["point_embeddings"] = pts
    return FastJSON(out)
