from __future__ import annotations

from fastapi import APIRouter, Request, Response

from model.conventions import ALL_CLASSES, HD_CLASSES, LAYERS, NUM_POINTS
from service.deps import state
from service.problems import FastJSON, problem_response
from service.store.engine import ping
from service.system.schemas import CapabilitiesOut, HealthOut

router = APIRouter(prefix="/v1", tags=["system"])


@router.get("/health", response_model=HealthOut, summary="Database reachable: 200, else 503")
def health(request: Request) -> Response:
    try:
        ping(state(request).engine)
    except Exception as exc:  # any driver error means unreachable
        return problem_response(503, "Service unavailable", f"database unreachable: {type(exc).__name__}",
                                "unavailable", instance="/v1/health")  # fmt: skip
    return FastJSON({"status": "ok", "database": state(request).engine.dialect.name})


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
