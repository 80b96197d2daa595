from __future__ import annotations

from dataclasses import replace

from fastapi import APIRouter, Query, Request, Response
from sqlalchemy import Connection

from model.conventions import LAYERS, SERVED_LAYERS, Window
from model.geometry import GeoPose
from service.auth.keys import Role
from service.deps import Principal, ReadConn, UnitOfWorkRoute, require, state
from service.priors.schemas import PriorsOut
from service.priors.service import PriorQuery, Viewer, answer_bytes, fused_priors
from service.problems import Problem
from service.settings import Limits
from service.wire import ID_PATTERN

router = APIRouter(prefix="/v1", tags=["priors"], route_class=UnitOfWorkRoute)
# Defaults are settings (PRIORDRIVE_LIMIT_*): the document names them; GET /v1/capabilities has the numbers.
_DEFAULT = " (default: limits.{} of GET /v1/capabilities)"


def _bounded(name: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        raise Problem(422, "Invalid request", f"{name} must be in [{lo}, {hi}], got {value}", field=name)


def _parse_layers(raw: str) -> frozenset[str]:
    names = [p.strip() for p in raw.split(",") if p.strip()]
    unknown = [n for n in names if n not in SERVED_LAYERS]
    if unknown or not names:
        raise Problem(422, "Invalid request", f"layers must be a comma list of {', '.join(SERVED_LAYERS)}; got {raw!r}",
                      field="layers")  # fmt: skip
    return frozenset(names)


def build_query(
    limits: Limits, lat: float, lon: float, yaw: float, layers: str, range_x: float | None, range_y: float | None,
    search_radius: float | None, max_local: int | None, points: int | None, max_age_s: float | None,
    trip_id: str | None,
) -> PriorQuery:  # fmt: skip
    range_x = limits.default_range_x_m if range_x is None else range_x
    range_y = limits.default_range_y_m if range_y is None else range_y
    search_radius = limits.default_search_radius_m if search_radius is None else search_radius
    max_local = limits.default_max_local if max_local is None else max_local
    points = limits.default_points if points is None else points
    _bounded("range_x", range_x, 1.0, limits.max_range_x_m)
    _bounded("range_y", range_y, 1.0, limits.max_range_y_m)
    _bounded("search_radius", search_radius, 0.0, limits.max_search_radius_m)
    _bounded("max_local", max_local, 0, limits.max_max_local)
    _bounded("points", points, limits.min_points, limits.max_points)
    if max_age_s is not None:
        _bounded("max_age_s", max_age_s, 0.0, 1e10)
    return PriorQuery(
        GeoPose(lat, lon, yaw), Window(range_x, range_y), _parse_layers(layers), points, search_radius, max_local,
        trip_id, max_age_s,
    )  # fmt: skip


def viewer_of(request: Request, principal: Principal) -> Viewer:
    """Vehicles see other vehicles' ids only as opaque per-key ids; researchers and ops see the real ones."""
    vehicle = principal.vehicle_id if principal.role == Role.VEHICLE else None
    return Viewer(vehicle, principal.key_id, state(request).settings.opaque_id_key.encode())


@router.get("/priors", response_model=PriorsOut, summary="Fused SD / HD / local priors in the ego frame of a pose")
def get_priors(
    request: Request,
    lat: float = Query(ge=-90, le=90, allow_inf_nan=False, description="WGS84 latitude, degrees"),
    lon: float = Query(ge=-180, le=180, allow_inf_nan=False, description="WGS84 longitude, degrees"),
    yaw: float = Query(allow_inf_nan=False, description="radians, ENU (0 = east, counter-clockwise)"),
    layers: str = Query(
        ",".join(LAYERS),
        description=f"comma list of {', '.join(SERVED_LAYERS)} (GET /v1/capabilities layers; default the model "
        "prior layers, crowd on request)",
    ),
    range_x: float | None = Query(
        None, allow_inf_nan=False, description="half-range forward, metres" + _DEFAULT.format("default_range_x_m")
    ),
    range_y: float | None = Query(
        None, allow_inf_nan=False, description="half-range left, metres" + _DEFAULT.format("default_range_y_m")
    ),
    search_radius: float | None = Query(
        None, allow_inf_nan=False, description="local prior radius, m" + _DEFAULT.format("default_search_radius_m")
    ),
    max_local: int | None = Query(
        None, description="at most this many local prior maps" + _DEFAULT.format("default_max_local")
    ),
    points: int | None = Query(None, description="points per element" + _DEFAULT.format("default_points")),
    max_age_s: float | None = Query(None, allow_inf_nan=False, description="ignore uploads older than this"),
    trip_id: str | None = Query(
        None, min_length=1, max_length=64, pattern=ID_PATTERN, description="the caller's trip, for local prior ordering"
    ),  # fmt: skip
    principal: Principal = require(Role.VEHICLE, Role.RESEARCHER, Role.OPS),
    conn: Connection = ReadConn,
) -> Response:
    st = state(request)
    limits = st.settings.limits
    q = build_query(limits, lat, lon, yaw, layers, range_x, range_y, search_radius, max_local, points,
                    max_age_s, trip_id)  # fmt: skip
    q = replace(q, viewer=viewer_of(request, principal))
    body = answer_bytes(fused_priors(conn, st.store, q, limits), limits.max_answer_bytes)
    return Response(body, media_type="application/json")
