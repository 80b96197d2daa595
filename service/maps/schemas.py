"""Wire schemas of POST /v1/maps/import."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from service.wire import TEXT_PATTERN, Strict


class MapImportIn(Strict):
    format: Literal["geojson"] = "geojson"
    source: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._\-]+$")
    layer: Literal["sd", "hd"]
    version: str = Field(min_length=1, max_length=64, pattern=TEXT_PATTERN)
    licence: str | None = Field(default=None, max_length=200, pattern=TEXT_PATTERN)
    data: dict[str, Any] = Field(description="a GeoJSON FeatureCollection in WGS84; features carry `class`")


class MapImportOut(BaseModel):
    source: str
    version: str
    layer: Literal["sd", "hd"]
    elements: int
    status: Literal["imported", "unchanged"]
