from __future__ import annotations

from fastapi import APIRouter, Request, Response

from model.conventions import ALL_CLASSES, HD_CLASSES, LAYERS, NUM_POINTS
from service.deps import state
from service.problems import FastJSON, problem_response
from service.store.engine import ping
from service.system.schemas import CapabilitiesOut, HealthOut

router = APIRouter(prefix="/v1", tags=["system"])


@router.get(
    "/health",
    response_model=HealthOut,
    summary="Primary reachable: 200 (status degraded when a read standby is behind or gone), else 503",
)
def health(request: Request) -> Response:
    st = state(request)
    try:
        ping(st.engine)
    except Exception as exc:  # any driver error means unreachable
        return problem_response(503, "Service unavailable", f"database unreachable: {type(exc).__name__}",
                                "unavailable", instance="/v1/health")  # fmt: skip
    # Standbys as this worker's monitor last saw them: reads skip those not "ok" and fall back to the primary.
    status = "degraded" if st.databases.degraded else "ok"
    return FastJSON({"status": status, "database": st.engine.dialect.name, "replicas": st.databases.replicas()})


@router.get("/capabilities", response_model=CapabilitiesOut, summary="Every limit the API enforces, in numbers")
def capabilities(request: Request) -> Response:
    limits = state(request).settings.limits.model_dump()
    return FastJSON(
        {
            "api": "v1",
            "limits": limits,
            "classes": {"hd": list(HD_CLASSES), "all": list(ALL_CLASSES)},
            "layers": list(LAYERS),
            "points_per_element": NUM_POINTS,
            "frame": {"x": "forward", "y": "left", "units": "m", "pose_yaw": "radians ENU, 0 = east, CCW"},
        }
    )
