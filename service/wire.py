"""Wire types shared by every domain's schemas (pydantic v2). Clients may import the ``schemas`` modules."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

from model.conventions import ALL_CLASSES, HD_CLASSES

Finite = Annotated[float, Field(allow_inf_nan=False)]
Point2 = tuple[Finite, Finite]
Identifier = Annotated[str, StringConstraints(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9._:\-]+$")]
ShortId = Annotated[str, StringConstraints(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._:\-]+$")]
HdClass = Literal[HD_CLASSES]  # type: ignore[valid-type]
AnyClass = Literal[ALL_CLASSES]  # type: ignore[valid-type]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True)


class Pose(Strict):
    lat: Finite = Field(ge=-90.0, le=90.0, description="WGS84 latitude, degrees")
    lon: Finite = Field(ge=-180.0, le=180.0, description="WGS84 longitude, degrees")
    yaw: Finite = Field(description="heading, radians, ENU: 0 = true east, counter-clockwise")
