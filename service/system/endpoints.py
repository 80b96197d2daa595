from __future__ import annotations

import asyncio

from anyio import to_thread
from fastapi import APIRouter, Depends, Request, Response
from sqlalchemy.exc import SQLAlchemyError

from model.conventions import ALL_CLASSES, HD_CLASSES, NUM_POINTS, SERVED_LAYERS
from service.deps import Transactions, state, transactions
from service.problems import FastJSON, unavailable
from service.store.engine import ping
from service.system.schemas import CapabilitiesOut, HealthOut

router = APIRouter(prefix="/v1", tags=["system"])


@router.get(
    "/health",
    response_model=HealthOut,
    summary="Primary reachable: 200 (status degraded when a read standby is behind or gone), else 503 "
    "(within timeouts.health_s)",
)
async def health(request: Request) -> Response:
    st = state(request)
    # One probe at a time, shared by concurrent health checks: a hung database holds one thread, not one per
    # check; each check waits at most timeouts.health_s for it.
    probe: asyncio.Future[None] | None = getattr(request.app.state, "health_probe", None)
    if probe is None or probe.done():
        probe = asyncio.ensure_future(to_thread.run_sync(ping, st.engine, abandon_on_cancel=True))
        probe.add_done_callback(lambda f: f.cancelled() or f.exception())  # retrieved: no "never retrieved" log
        request.app.state.health_probe = probe
    try:
        await asyncio.wait_for(asyncio.shield(probe), st.settings.timeouts.health_s)
    except Exception as exc:  # any driver error, or no answer in time, means unavailable
        why = "no answer in time" if isinstance(exc, TimeoutError) else type(exc).__name__
        return unavailable("/v1/health", f"database unreachable: {why}", st.settings.timeouts.retry_after_s)
    # Standbys as this worker's monitor last saw them: reads skip those not "ok" and fall back to the primary.
    status = "degraded" if st.databases.degraded else "ok"
    return FastJSON({"status": status, "database": st.engine.dialect.name, "replicas": st.databases.replicas()})


@router.get("/capabilities", response_model=CapabilitiesOut, summary="Every limit the API enforces, in numbers")
def capabilities(request: Request, tx: Transactions = Depends(transactions)) -> Response:
    st = state(request)
    limits = st.settings.limits.model_dump()
    try:  # the limits answer without a database; the stored-sweep counts need one (null while it is down)
        with tx(write=False) as conn:
            count, size = st.store.uploads.sweep_stats(conn)
        sweeps: dict[str, int] | None = {"stored": count, "bytes": size}
    except SQLAlchemyError:
        sweeps = None
    return FastJSON(
        {
            "api": "v1",
            "limits": limits,
            "classes": {"hd": list(HD_CLASSES), "all": list(ALL_CLASSES)},
            # every layer GET /v1/priors and GET /v1/elements take (the viewer draws these): the one constant
            "layers": list(SERVED_LAYERS),
            "points_per_element": NUM_POINTS,
            "frame": {"x": "forward", "y": "left", "units": "m", "pose_yaw": "radians ENU, 0 = east, CCW"},
            "sweeps": sweeps,
        }
    )
