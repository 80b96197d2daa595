"""POST /v1/maps/import (ops): an inline GeoJSON FeatureCollection as one version of a map source."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from starlette.concurrency import run_in_threadpool

from service.auth.keys import Role
from service.deps import Principal, require, state
from service.maps.importers import ImportError_, geojson_records, run_import
from service.maps.schemas import MapImportIn, MapImportOut
from service.problems import FastJSON, Problem
from service.store import StoreConflict

router = APIRouter(prefix="/v1", tags=["maps"])


@router.post(
    "/maps/import",
    status_code=201,
    response_model=MapImportOut,
    responses={200: {"model": MapImportOut, "description": "this version was imported before with the same content"}},
    summary="Import one version of a map source (ops)",
)
async def import_map(body: MapImportIn, request: Request, _principal: Principal = require(Role.OPS)) -> Response:
    st = state(request)
    try:
        records = geojson_records(body.data, body.layer)
        result = await run_in_threadpool(
            run_import, st.engine, st.store, body.source, body.layer, body.version, records, body.licence
        )
    except ImportError_ as exc:
        raise Problem(422, "Invalid request", str(exc), field="/data") from exc
    except StoreConflict as exc:
        raise Problem(409, "Conflict", str(exc), field="/version") from exc
    out = {"source": result.source, "version": result.version, "layer": result.layer,
           "elements": result.elements, "status": result.status}  # fmt: skip
    return FastJSON(out, status_code=201 if result.status == "imported" else 200)
