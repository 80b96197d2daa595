"""Wire schemas of GET /v1/priors (documentation of the response; the hot path builds dicts directly)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from service.wire import AnyClass, HdClass, Point2, Pose


class Frame(BaseModel):
    x: str = "forward"
    y: str = "left"
    range_x: float
    range_y: float
    points: int


class SdElement(BaseModel):
    model_config = ConfigDict(populate_by_name=True)
    # On the wire the class is "class", as in uploads and GeoJSON properties.
    cls: AnyClass = Field(alias="class")
    points: list[Point2]
    source: str
    version: str
    attributes: dict[str, Any] | None = None


class HdElement(SdElement):
    pass


class LocalElement(BaseModel):
    model_config = ConfigDict(populate_by_name=True)
    cls: HdClass = Field(alias="class")
    points: list[Point2]
    score: float | None = None


class LocalMap(BaseModel):
    # A vehicle's key sees its own uploads' ids and opaque per-key ids for other vehicles'.
    upload_id: str
    vehicle_id: str
    trip_id: str
    model: str = Field(description="the model the vehicle mapped with (its raw upload)")
    version: int = Field(
        0,
        description="which map of the upload is served: 0 the vehicle's raw map, n >= 1 its "
        "n-th cloud-optimized map (reencode jobs, POST /v1/jobs); the newest is served",
    )
    producer: str = Field(
        description="who made the served map: the vehicle's model (version 0) or the re-encoding model's id"
    )
    distance_m: float
    age_s: float
    elements: list[LocalElement]


class CrowdProvenance(BaseModel):
    observations: int = Field(description="matched elements of vehicles' maps fused into this one")
    vehicles: int = Field(description="distinct vehicles among them")
    first_seen: str = Field(description="frame time of the oldest observation (ISO 8601)")
    last_seen: str = Field(description="frame time of the newest observation (ISO 8601)")
    mean_score: float


class CrowdElement(SdElement):
    """A consensus element (``consolidate`` jobs): source ``crowd``, version the job that built it."""

    cls: HdClass = Field(alias="class")
    attributes: CrowdProvenance | None = None  # type: ignore[assignment]


class Layers(BaseModel):
    sd: list[SdElement] = []
    hd: list[HdElement] = []
    local: list[LocalMap] = []
    crowd: list[CrowdElement] = []


class PriorsOut(BaseModel):
    pose: Pose
    frame: Frame
    layers: Layers
    truncated: bool = Field(
        default=False,
        description="elements were left out to keep the answer within limits.max_answer_* of GET /v1/capabilities",
    )
