"""POST /v1/maps/import (ops): an inline GeoJSON FeatureCollection as one version of a map source."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, Request, Response
from pydantic import Field
from starlette.concurrency import run_in_threadpool

from service.auth.keys import Role
from service.deps import Principal, require, state
from service.maps.importers import ImportError_, geojson_records, run_import
from service.observability.metrics import observe_import
from service.problems import FastJSON, Problem
from service.store import StoreConflict
from service.wire import Strict

router = APIRouter(prefix="/v1", tags=["maps"])


class MapImportIn(Strict):
    format: Literal["geojson"] = "geojson"
    source: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._\-]+$")
    layer: Literal["sd", "hd"]
    version: str = Field(min_length=1, max_length=64)
    licence: str | None = Field(default=None, max_length=200)
    data: dict[str, Any] = Field(description="a GeoJSON FeatureCollection in WGS84; features carry `class`")


@router.post("/maps/import", status_code=201, summary="Import one version of a map source (ops)")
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
    observe_import(result.layer, result.elements, result.status == "imported")
    out = {"source": result.source, "version": result.version, "layer": result.layer,
           "elements": result.elements, "status": result.status}  # fmt: skip
    return FastJSON(out, status_code=201 if result.status == "imported" else 200)
