"""POST /v1/maps/import (ops): an inline GeoJSON FeatureCollection as one version of a map source."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request, Response
from sqlalchemy import Connection

from service.auth.keys import Role
from service.deps import Principal, UnitOfWorkRoute, WriteConn, require, state
from service.errors import Conflict, InvalidInput
from service.maps.importers import MapImportError, geojson_records, run_import
from service.maps.schemas import MapImportIn, MapImportOut
from service.observability.metrics import observe_import
from service.routing import created_answer, created_or_found, json_body, openapi_body
from service.store import StoreConflict

router = APIRouter(prefix="/v1", tags=["maps"], route_class=UnitOfWorkRoute)


@router.post(
    "/maps/import",
    **created_or_found(MapImportOut, "this version was imported before with the same content"),
    summary="Import one version of a map source (ops)",
    openapi_extra=openapi_body(MapImportIn),
)
def import_map(
    request: Request,
    _principal: Principal = require(Role.OPS),
    # Parsed in the threadpool: a large FeatureCollection never blocks the event loop.
    body: MapImportIn = Depends(json_body(MapImportIn, in_thread=True)),
    conn: Connection = WriteConn,
) -> Response:
    st = state(request)
    try:
        records = geojson_records(body.data, body.layer)
        result = run_import(conn, st.store, body.source, body.layer, body.version, records, body.licence)
    except MapImportError as exc:
        raise InvalidInput(exc.message, field="/data" + exc.pointer) from exc
    except StoreConflict as exc:
        raise Conflict(str(exc), field="/version") from exc
    observe_import(result.layer, result.elements, result.status == "imported")
    out = {"source": result.source, "version": result.version, "layer": result.layer,
           "elements": result.elements, "status": result.status}  # fmt: skip
    return created_answer(out, result.status == "imported")
