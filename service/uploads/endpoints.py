from __future__ import annotations

from fastapi import APIRouter, Depends, Request, Response
from sqlalchemy import Connection

from model.conventions import LAYER_LOCAL
from service.auth.keys import Role
from service.deps import Principal, WriteConn, require, state
from service.observability.metrics import observe_upload
from service.problems import FastJSON, Problem
from service.routing import json_body, openapi_body
from service.uploads.schemas import UploadIn, UploadOut
from service.uploads.service import store_upload

router = APIRouter(prefix="/v1", tags=["uploads"])


@router.post(
    "/uploads",
    status_code=201,
    response_model=UploadOut,
    responses={
        200: {"model": UploadOut, "description": "stored before with the same body (idempotent retry)"},
        409: {"description": "upload_id exists with a different body"},
        415: {"description": "the body is not JSON"},
    },  # fmt: skip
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
    return FastJSON(out, status_code=201 if outcome.created else 200)
