"""GET /v1/elements: raw stored elements as a GeoJSON FeatureCollection (RFC 7946), paged by an opaque cursor."""

from __future__ import annotations

import base64
import math
from datetime import UTC, datetime
from typing import Any

import orjson
from fastapi import APIRouter, Query, Request, Response
from sqlalchemy import Connection

from model.conventions import RING_CLASSES, SERVED_LAYERS
from service.auth.keys import Role
from service.deps import Principal, ReadConn, UnitOfWorkRoute, require, state
from service.elements.schemas import FeatureCollection
from service.problems import Problem
from service.routing import register_schema
from service.store import BBox, ElementKey
from service.store.geometry import decode_lines
from service.store.records import LISTED_MAPS, MAP_OPTIMIZED, MAP_RAW

router = APIRouter(prefix="/v1", tags=["elements"], route_class=UnitOfWorkRoute)
GEOJSON = "application/geo+json"


def _parse_bbox(raw: str, max_area: float) -> BBox:
    try:
        vals = [float(v) for v in raw.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise Problem(400, "Bad request", "bbox must be minlon,minlat,maxlon,maxlat (4 finite numbers)", field="bbox")
    box = BBox(*vals)
    if not (-180 <= box.minlon <= box.maxlon <= 180 and -90 <= box.minlat <= box.maxlat <= 90):
        raise Problem(400, "Bad request", "bbox needs -180<=minlon<=maxlon<=180 and -90<=minlat<=maxlat<=90",
                      field="bbox")  # fmt: skip
    if box.area_deg2 > max_area:
        raise Problem(400, "Bad request", f"bbox covers {box.area_deg2:.4g} square degrees, over the cap of "
                      f"{max_area}", field="bbox")  # fmt: skip
    return box


def encode_cursor(last: ElementKey) -> str:
    return base64.urlsafe_b64encode(orjson.dumps({"after": list(last)})).decode().rstrip("=")


_MAX_KEY = 2**63 - 1  # row ids are 64-bit signed on both backends


def decode_cursor(raw: str) -> ElementKey:
    try:
        data = orjson.loads(base64.urlsafe_b64decode(raw + "=" * (-len(raw) % 4)))
        parts = data["after"]
        # Integers only (1e300 is a float), and within the 64-bit range the databases bind.
        if not isinstance(parts, list) or len(parts) != 3 or not all(type(v) is int for v in parts):
            raise ValueError(parts)
        phase, pk, index = parts
        if phase not in (0, 1, 2) or not (0 <= pk <= _MAX_KEY and 0 <= index <= _MAX_KEY):
            raise ValueError(phase)
    except (ValueError, KeyError, TypeError, orjson.JSONDecodeError):
        raise Problem(400, "Bad request", "cursor is not one this server issued", field="cursor") from None
    return ElementKey(phase, pk, index)


def _geometry(cls: str, coords: list[list[float]]) -> dict[str, Any]:
    if cls in RING_CLASSES and len(coords) >= 4 and coords[0] == coords[-1]:
        return {"type": "Polygon", "coordinates": [coords]}
    return {"type": "LineString", "coordinates": coords}


@router.get("/elements", summary="Raw elements in a bbox as GeoJSON", response_class=Response,
            responses={200: {"content": {GEOJSON: {"schema": register_schema(FeatureCollection)}}}})  # fmt: skip
def get_elements(
    request: Request,
    bbox: str = Query(description="minlon,minlat,maxlon,maxlat (WGS84)"),
    layer: str | None = Query(None, description=" | ".join(SERVED_LAYERS)),
    maps: str = Query(
        MAP_RAW,
        alias="map",
        description="which maps of the uploads (layer local): raw (the vehicles' maps as uploaded), newest (each "
        "upload's newest map, as GET /v1/priors serves it: its newest optimized version, else the raw one), "
        "optimized (every optimized map a reencode job wrote, each version)",
    ),
    limit: int | None = Query(
        None,
        description="features per page (default and cap: limits.elements_default_limit, elements_max_limit of GET /v1/capabilities)",
    ),
    cursor: str | None = Query(None, description="the `next` cursor of the previous page"),
    _principal: Principal = require(Role.RESEARCHER, Role.OPS),
    conn: Connection = ReadConn,
) -> Response:
    st = state(request)
    lim = st.settings.limits
    box = _parse_bbox(bbox, lim.elements_max_bbox_deg2)
    if layer is not None and layer not in SERVED_LAYERS:
        raise Problem(422, "Invalid request", f"layer must be one of {', '.join(SERVED_LAYERS)}", field="layer")
    if maps not in LISTED_MAPS:
        raise Problem(422, "Invalid request", f"map must be one of {', '.join(LISTED_MAPS)}", field="map")
    n = lim.elements_default_limit if limit is None else limit
    if not 1 <= n <= lim.elements_max_limit:
        raise Problem(422, "Invalid request", f"limit must be in [1, {lim.elements_max_limit}]", field="limit")
    after = decode_cursor(cursor) if cursor else ElementKey(0, 0)
    if (after.phase == 2) != (maps == MAP_OPTIMIZED) and after.phase != 0:
        raise Problem(400, "Bad request", f"cursor is from a listing of other maps than map={maps}", field="cursor")
    rows = st.store.maps.list_elements(conn, box, layer, after, n + 1, maps)
    more = len(rows) > n
    rows = rows[:n]
    features = []
    now = datetime.now(UTC)
    for row, coords in zip(rows, decode_lines([r.wkb for r in rows]), strict=True):
        props: dict[str, Any] = {"layer": row.layer, "class": row.cls}
        if row.score is not None:
            props["score"] = row.score
        if row.source is not None:
            props["source"], props["version"] = row.source, row.version
        if row.upload_id is not None:
            props["upload_id"], props["index"] = row.upload_id, row.index
            # which map of the upload (0 raw, n the n-th optimized), who made it, the upload's newest version
            props["version"], props["producer"] = row.map_version, row.producer
            props["latest_version"] = row.latest_version
            if row.job_id is not None:
                props["job_id"] = row.job_id
        if row.vehicle_id is not None:
            props["vehicle_id"], props["trip_id"] = row.vehicle_id, row.trip_id
        if row.timestamp is not None:
            # Upload elements: the frame's time; imported ones: when their version was imported.
            props["timestamp"] = row.timestamp.isoformat()
            props["age_s"] = round((now - row.timestamp).total_seconds(), 3)
        if row.attributes:
            props["attributes"] = row.attributes
        # Map elements: their row id; upload elements: "<upload_id>/<position in the upload>", of an optimized map
        # "<upload_id>@<version>/<position in that map>" ('@' is no id character).
        fid: int | str = row.id
        if row.upload_id is not None:
            fid = (
                f"{row.upload_id}/{row.index}"
                if not row.map_version
                else f"{row.upload_id}@{row.map_version}/{row.index}"
            )
        features.append({"type": "Feature", "id": fid, "geometry": _geometry(row.cls, coords.tolist()),
                         "properties": props})  # fmt: skip
    body: dict[str, Any] = {"type": "FeatureCollection", "features": features, "numberReturned": len(features)}
    if more:
        body["next"] = encode_cursor(rows[-1].key)
    return Response(orjson.dumps(body), media_type=GEOJSON)
