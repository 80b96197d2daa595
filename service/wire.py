"""Wire types shared by every domain's schemas (pydantic v2). Clients may import the ``schemas`` modules."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

from model.conventions import ALL_CLASSES, HD_CLASSES

Finite = Annotated[float, Field(allow_inf_nan=False)]
Point2 = tuple[Finite, Finite]
ID_PATTERN = r"^[A-Za-z0-9._:\-]+$"
Identifier = Annotated[str, StringConstraints(min_length=1, max_length=128, pattern=ID_PATTERN)]
ShortId = Annotated[str, StringConstraints(min_length=1, max_length=64, pattern=ID_PATTERN)]
# Free text (model names, versions): printable, no control characters (PostgreSQL refuses NUL in text).
TEXT_PATTERN = r"^[^\x00-\x1f\x7f]+$"
HdClass = Literal[HD_CLASSES]  # type: ignore[valid-type]
AnyClass = Literal[ALL_CLASSES]  # type: ignore[valid-type]


class Strict(BaseModel):
    # strict: a coordinate is a JSON number, never a string that looks like one.
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True, strict=True)


class Pose(Strict):
    lat: Finite = Field(ge=-90.0, le=90.0, description="WGS84 latitude, degrees")
    lon: Finite = Field(ge=-180.0, le=180.0, description="WGS84 longitude, degrees")
    yaw: Finite = Field(description="heading, radians, ENU: 0 = true east, counter-clockwise")
