"""Wire schema of GET /v1/elements: a GeoJSON FeatureCollection (RFC 7946) page (documentation only)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field


class Geometry(BaseModel):
    type: Literal["LineString", "Polygon"]
    coordinates: list[Any] = Field(description="WGS84 [lon, lat] positions (a Polygon: one closed ring)")


class ElementProperties(BaseModel):
    model_config = {"populate_by_name": True}
    layer: Literal["sd", "hd", "local"]
    cls: str = Field(alias="class")
    score: float | None = None
    source: str | None = None
    version: str | None = None
    upload_id: str | None = None
    index: int | None = Field(default=None, description="position of the element in its upload")
    attributes: dict[str, Any] | None = None


class Feature(BaseModel):
    type: Literal["Feature"]
    id: int | str = Field(description='map elements: the row id; upload elements: "<upload_id>/<index>"')
    geometry: Geometry
    properties: ElementProperties


class FeatureCollection(BaseModel):
    type: Literal["FeatureCollection"]
    features: list[Feature]
    numberReturned: int  # noqa: N815 (OGC API - Features name)
    next: str | None = Field(default=None, description="cursor of the next page; absent on the last page")
