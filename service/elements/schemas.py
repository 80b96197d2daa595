"""Wire schema of GET /v1/elements: a GeoJSON FeatureCollection (RFC 7946) page (documentation only)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from model.conventions import SERVED_LAYERS


class Geometry(BaseModel):
    type: Literal["LineString", "Polygon"]
    coordinates: list[Any] = Field(description="WGS84 [lon, lat] positions (a Polygon: one closed ring)")


class ElementProperties(BaseModel):
    model_config = {"populate_by_name": True}
    layer: str = Field(json_schema_extra={"enum": list(SERVED_LAYERS)})
    cls: str = Field(alias="class")
    score: float | None = None
    source: str | None = None
    version: str | int | None = Field(
        default=None,
        description="imported elements: their source's version (text); upload elements: which map of the upload "
        "(0 the vehicle's raw map, n >= 1 its n-th optimized map)",
    )
    upload_id: str | None = None
    index: int | None = Field(default=None, description="position of the element in its upload's map")
    producer: str | None = Field(
        default=None, description="upload elements: who made the map (the upload's model, or the optimizing model's id)"
    )
    latest_version: int | None = Field(
        default=None, description="upload elements: the upload's newest map version (0: no optimized map yet)"
    )
    job_id: int | None = Field(default=None, description="optimized maps: the reencode job that wrote it")
    attributes: dict[str, Any] | None = None


class Feature(BaseModel):
    type: Literal["Feature"]
    id: int | str = Field(
        description='map elements: the row id; upload elements: "<upload_id>/<index>" (an optimized map\'s: '
        '"<upload_id>@<version>/<index>")'
    )
    geometry: Geometry
    properties: ElementProperties


class FeatureCollection(BaseModel):
    type: Literal["FeatureCollection"]
    features: list[Feature]
    numberReturned: int  # noqa: N815 (OGC API - Features name)
    next: str | None = Field(default=None, description="cursor of the next page; absent on the last page")
