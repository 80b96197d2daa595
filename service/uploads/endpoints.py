from __future__ import annotations

import io

import numpy as np
from fastapi import APIRouter, Depends, Path, Query, Request, Response
from sqlalchemy import Connection
from starlette.concurrency import run_in_threadpool

from model.conventions import LAYER_LOCAL
from service.auth.keys import Role
from service.deps import Principal, ReadConn, UnitOfWorkRoute, WriteConn, require, state
from service.inference.schemas import ARROW_STREAM
from service.inference.sweeps import sweep_from_arrow
from service.observability.metrics import observe_upload
from service.problems import Problem
from service.routing import created_answer, created_or_found, json_body, media_type, openapi_body
from service.uploads.schemas import UploadIn, UploadOut
from service.uploads.service import get_sweep, put_sweep, store_upload

NPY = "application/x-npy"

router = APIRouter(prefix="/v1", tags=["uploads"], route_class=UnitOfWorkRoute)


@router.post(
    "/uploads",
    **created_or_found(
        UploadOut,
        "stored before with the same body (idempotent retry)",
        {
            409: {"description": "upload_id exists with a different body"},
            415: {"description": "the body is not JSON"},
        },
    ),  # fmt: skip
    summary="Upload a vehicle's online local map for one frame, in its ego frame",
    openapi_extra=openapi_body(UploadIn),
)
def post_upload(
    request: Request,
    principal: Principal = require(Role.VEHICLE),
    body: UploadIn = Depends(json_body(UploadIn)),  # after the key check: no key is a 401 whatever the body
    conn: Connection = WriteConn,  # after the body: a bad body never takes the (SQLite) write lock
) -> Response:
    if body.vehicle_id != principal.vehicle_id:
        raise Problem(403, "Forbidden", f"this key uploads only as vehicle {principal.vehicle_id!r}",
                      field="/vehicle_id")  # fmt: skip
    st = state(request)
    outcome = store_upload(conn, st.store, body, st.settings.limits)
    row = outcome.row
    observe_upload(outcome.created, row.element_count, LAYER_LOCAL)
    out = {"upload_id": row.upload_id, "elements": row.element_count, "received_at": row.received_at.isoformat()}
    return created_answer(out, outcome.created)


@router.put(
    "/uploads/{upload_id}/sweep",
    status_code=201,
    summary="Attach the LiDAR sweep of one of this vehicle's uploads (kept compressed; re-sending it is a no-op)",
    responses={
        200: {"description": "the same sweep was stored before"},
        404: {"description": "no such upload"},
        409: {"description": "the upload has another sweep"},
        507: {"description": "the sweep store is full"},
    },  # fmt: skip
    openapi_extra={"requestBody": {"required": True, "content": {ARROW_STREAM: {}}}},
)
async def put_upload_sweep(
    request: Request,
    upload_id: str = Path(max_length=128),
    principal: Principal = require(Role.VEHICLE),
    conn: Connection = WriteConn,
) -> Response:
    st = state(request)
    if media_type(request.headers.get("content-type", "")) != ARROW_STREAM:
        raise Problem(415, "Unsupported media type", f"the body must be {ARROW_STREAM}", field="Content-Type")
    _, sweep = sweep_from_arrow(await request.body(), st.settings.limits, options=False)
    assert principal.vehicle_id is not None
    created = await run_in_threadpool(put_sweep, conn, st.store, upload_id, principal.vehicle_id, sweep,
                                      st.settings.limits)  # fmt: skip
    body = {"upload_id": upload_id, "points": int(sweep.shape[0]), "columns": int(sweep.shape[1]), "created": created}
    return created_answer(body, created)


@router.get(
    "/uploads/{upload_id}/sweep",
    summary="An upload's stored sweep (ops), as a .npy (N, C) float32 array",
    responses={200: {"content": {NPY: {}}}, 404: {"description": "no such upload or no sweep"}},
)
def get_upload_sweep(
    upload_id: str = Path(max_length=128),
    vehicle_id: str | None = Query(None, max_length=128, description="the vehicle, when several used this id"),
    _principal: Principal = require(Role.OPS),
    request: Request = None,  # type: ignore[assignment]
    conn: Connection = ReadConn,
) -> Response:
    arr = get_sweep(conn, state(request).store, upload_id, vehicle_id)
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return Response(buf.getvalue(), media_type=NPY)
