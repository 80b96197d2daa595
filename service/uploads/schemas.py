"""Wire schemas of POST /v1/uploads."""

from __future__ import annotations

from pydantic import AwareDatetime, Field

from service.wire import Finite, HdClass, Identifier, Point2, Pose, ShortId, Strict


class UploadElement(Strict):
    cls: HdClass = Field(alias="class", description="ped_crossing | divider | boundary")
    points: list[Point2] = Field(description="ego frame [x forward, y left] metres; ped crossings as rings")
    score: Finite | None = Field(default=None, ge=0.0, le=1.0)


class UploadIn(Strict):
    upload_id: Identifier = Field(description="idempotency key; globally unique")
    vehicle_id: ShortId
    trip_id: ShortId
    timestamp: AwareDatetime = Field(description="RFC 3339 with a time zone")
    pose: Pose
    model: str = Field(min_length=1, max_length=128, description="producing model")
    elements: list[UploadElement]


class UploadOut(Strict):
    upload_id: str
    elements: int
    received_at: AwareDatetime
